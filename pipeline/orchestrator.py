"""``csa6d run``: start every stage as its own process over one Zenoh network and supervise.

The orchestrator's session listens on a loopback endpoint; each stage (spawned, never
forked) connects to it and listens on its own loopback port so peers link directly. Each
stage gets the run's secret with its spec (:mod:`pipeline.envelope`: every message carries its
authenticator). The source starts only when every stage has said, in an authenticated status
message, that it is ready. If a stage dies,
the run reports which and why, tells the sink to finalise what it has, stops the others
and returns non-zero (or restarts the stage when ``run.on_stage_failure = "restart"`` and
the stage is not the source or the sink). Ctrl-C does the same and returns 130.
"""
from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Optional

from .config import PipelineConfig, config_to_dict
from .envelope import Envelope, configured_secret, merge_rejections, new_secret, run_key
from .errors import PipelineError, StageFailure
from .runner import StageSpec, stage_main
from .stages.sink import partial_path
from .transport import Keys, open_session, open_session_on_free_port, stage_kind, stage_names

__all__ = ["RunResult", "run_pipeline"]

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    exit_code: int
    summary: dict = field(default_factory=dict)
    failed_stage: str = ""
    error: str = ""


def _frame_estimate(path: str) -> Optional[int]:
    try:
        from recordings.mcap_io import scan_file
        from recordings.streams import detect_streams
        scan = scan_file(path, with_attachments=False)
        return detect_streams(scan).color.message_count
    except Exception:
        return None


def run_pipeline(input_path: str, output_path: str, cfg: PipelineConfig, *, realtime: bool = False,
                 rate: float = 1.0, progress: bool = True, kill_after: Optional[tuple[str, int]] = None,
                 drop_once: Optional[tuple[str, int]] = None) -> RunResult:
    """Run all stages as processes; returns when the stream is done, a stage failed, or on Ctrl-C.

    Fault tests: ``kill_after = (stage, n)`` SIGKILLs that stage once n frames reached the sink;
    ``drop_once = (stage, seq)`` makes that stage lose frame ``seq`` once (as if lost on the way).
    """
    import zenoh
    # Ctrl-C is remembered as well as raised (pipeline.interrupt): a KeyboardInterrupt swallowed
    # inside a library still stops the run, the loops below check the flag
    from . import interrupt
    before = interrupt.install()
    try:
        return _run_pipeline(input_path, output_path, cfg, realtime, rate, progress, kill_after,
                             interrupt.interrupted, drop_once)
    finally:
        interrupt.restore(before)


@contextlib.contextmanager
def _thread_limits(name: str, cfg: PipelineConfig):
    """While an estimate or segment process is started (spawn copies the environment): its OpenMP / BLAS
    thread pools sized like its torch threads, so replicas do not oversubscribe the cores
    (python -m benchmarks pipeline: 2 replicas 1.56x one with the default pools, 1.78x with these)."""
    from .replicas import stage_threads
    threads = stage_threads(stage_kind(name), cfg)
    if not threads:
        yield
        return
    n = str(threads)
    keys = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    before = {k: os.environ.get(k) for k in keys}
    os.environ.update({k: n for k in keys})
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def check_replicas(n: int) -> None:
    """More estimate replicas than cores cannot run side by side: refused before anything starts."""
    from .replicas import usable_cores
    cores = usable_cores()
    if n > cores:
        raise PipelineError(f"estimate.replicas = {n}: this machine gives the run {cores} core(s); run at most "
                            f"{cores} here and start the others on other machines (csa6d stage estimate --replica K/N)")


def _run_pipeline(input_path, output_path, cfg, realtime, rate, progress, kill_after, interrupted,
                  drop_once=None) -> RunResult:
    import zenoh
    check_replicas(cfg.estimate.replicas)
    STAGES = stage_names(cfg.estimate.replicas, cfg.segment.replicas)
    keys = Keys(cfg.run.run_id)
    z = cfg.zenoh
    via_router = bool(z.connect) or z.mode == "client"
    connect = list(z.connect) if via_router else []
    if z.listen or via_router:
        hub = list(z.listen)
        session = open_session(z, listen=hub, connect=connect)
    else:                                       # the stages connect to the orchestrator's session
        session, endpoint = open_session_on_free_port(z, connect=connect)
        hub = [endpoint]
    try:
        secret = configured_secret(cfg.run.secret_file) or new_secret()
    except ValueError as e:
        raise PipelineError(str(e)) from None
    envelope = Envelope(run_key(secret, keys.run), owner="csa6d run")
    status_q: "queue.Queue[dict]" = queue.Queue()
    alive: set[str] = set()          # stages that said they are ready (authenticated status messages)
    alive_since: dict[str, float] = {}
    acked = [0]

    def on_status(s, payload: bytes) -> None:
        st = json.loads(payload)
        if not isinstance(st, dict) or not isinstance(st.get("stage"), str):
            raise ValueError("a status message is a JSON object with a stage name")
        if st.get("state") == "ready":
            alive.add(st["stage"])
            alive_since[st["stage"]] = time.monotonic()
        status_q.put(st)
    subs = [
        session.declare_subscriber(keys.status(), envelope.guard(on_status)),
        session.declare_subscriber(keys.ack, envelope.guard(lambda s, payload: acked.__setitem__(0, acked[0] + 1))),
    ]
    control = session.declare_publisher(keys.control, congestion_control=zenoh.CongestionControl.BLOCK)

    def send(cmd: str) -> None:
        envelope.put(control, keys.control, json.dumps({"cmd": cmd}).encode())

    estimator = "oracle" if cfg.estimate.estimator == "oracle" else f"csa6d:{cfg.estimate.csa6d.checkpoint}"
    cfg_dict = config_to_dict(cfg)
    cfg_dict.pop("base_dir", None)
    ctx = mp.get_context("spawn")
    level = logging.getLogger().getEffectiveLevel()

    def make_spec(name: str, restarted: bool = False, replayed: bool = False) -> StageSpec:
        return StageSpec(name=name, config=cfg_dict, base_dir=cfg.base_dir, run_id=keys.run, input_path=input_path,
                         output_path=output_path, listen=[], listen_free=not via_router,
                         connect=list(z.connect) if via_router else hub, realtime=realtime, rate=rate,
                         ignore_sigint=True, log_level=level, secret=secret.hex(),
                         extra={"estimator": estimator, "restarted": restarted and not replayed,
                                "replayed": replayed,
                                "drop_once": drop_once[1] if drop_once and drop_once[0] == name and not restarted
                                else None})

    procs: dict[str, mp.Process] = {}

    t_launch = time.perf_counter()
    hurry = [False, False]          # [interrupted once, interrupted twice]
    result = RunResult(0)
    restarts: dict[str, int] = {}
    resend_due: dict[str, float] = {}
    bar = None
    summary: dict = {}
    finalised = False
    try:
        for name in reversed(STAGES):      # sink first: it must be listening before anything flows
            procs[name] = ctx.Process(target=stage_main, args=(make_spec(name),), name=f"csa6d-{name}",
                                      daemon=False)
            with _thread_limits(name, cfg):
                procs[name].start()
        # --- wait for every stage ----------------------------------------------------------
        deadline = time.monotonic() + cfg.run.start_timeout_s
        failure = None
        while set(STAGES) - alive:
            if interrupted():
                raise KeyboardInterrupt
            failure = _check(procs, status_q, summary_sink=None)
            if failure or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        if failure:
            raise StageFailure(failure[1]) from None
        if set(STAGES) - alive:
            raise StageFailure(f"stages {', '.join(sorted(set(STAGES) - alive))} did not become ready within "
                               f"{cfg.run.start_timeout_s:.0f} s")
        if progress:
            from tqdm import tqdm
            bar = tqdm(total=_frame_estimate(input_path), unit="frame", desc="csa6d run", file=sys.stderr,
                       dynamic_ncols=True, mininterval=0.5)
        send("start")
        t_stream = time.perf_counter()
        summary["start_s"] = t_stream - t_launch          # launching the stage processes until all are ready
        last_progress, last_count = time.monotonic(), 0
        killed = False
        while True:
            if interrupted():
                raise KeyboardInterrupt
            st = _check(procs, status_q, summary_sink=summary)
            if summary.get("_done"):
                finalised = True
                summary["stream_s"] = time.perf_counter() - t_stream
                break
            if st:
                name, why = st
                if cfg.run.on_stage_failure == "restart" and stage_kind(name) not in ("source", "sink") \
                        and restarts.get(name, 0) < cfg.run.max_restarts:
                    restarts[name] = restarts.get(name, 0) + 1
                    log.warning("stage %s failed (%s); restarting it (%d/%d)", name, why, restarts[name],
                                cfg.run.max_restarts)
                    # a restarted track stage rebuilds its filters from the stream replayed from
                    # frame 0 (offline), so its output is the same; other stages get the
                    # unacknowledged frames again
                    replay = stage_kind(name) == "track" and not realtime
                    procs[name] = ctx.Process(target=stage_main, args=(make_spec(name, True, replay),),
                                              name=f"csa6d-{name}")
                    with _thread_limits(name, cfg):
                        procs[name].start()
                    resend_due[name] = (time.monotonic(), "replay" if replay else "resend")
                    continue
                result = RunResult(1, failed_stage=name, error=why)
                break
            for name, (t, cmd) in list(resend_due.items()):
                # once the restarted stage is alive again, the source re-sends unacknowledged frames
                if (name in alive and alive_since.get(name, 0) > t) or time.monotonic() - t > 60:
                    send(cmd)
                    del resend_due[name]
                    last_progress = time.monotonic()
            if bar is not None and acked[0] != bar.n:
                bar.update(acked[0] - bar.n)
            if acked[0] != last_count:
                last_count, last_progress = acked[0], time.monotonic()
            if kill_after and not killed and acked[0] >= kill_after[1]:
                procs[kill_after[0]].kill()
                killed = True
            if time.monotonic() - last_progress > cfg.run.stall_timeout_s:
                result = RunResult(1, error=f"no frame reached the sink for {cfg.run.stall_timeout_s:.0f} s")
                break
            time.sleep(0.02)
    except StageFailure as e:
        result = RunResult(1, error=str(e))
        result.failed_stage = str(e).split(" ", 2)[1] if str(e).startswith("stage ") else ""
    except KeyboardInterrupt:
        result = RunResult(130, error="interrupted")
        hurry[0] = True
    finally:
        # after Ctrl-C: short waits (the sink finalises what it has); a second Ctrl-C kills at once
        def second_interrupt(signum, frame):
            hurry[1] = True
            for p in procs.values():
                if p.is_alive():
                    p.kill()
        old_handler = None
        if threading.current_thread() is threading.main_thread():
            old_handler = signal.signal(signal.SIGINT, second_interrupt)
        try:
            if bar is not None:
                bar.update(acked[0] - bar.n)
                bar.close()
            if not finalised:
                send("abort")
                wait = 30.0
                if hurry[0]:                # a sink that is up finalises what it has; one still starting has nothing
                    wait = 2.0 if "sink" in alive else 0.0
                deadline = time.monotonic() + wait
                while time.monotonic() < deadline and "sink" in procs and procs["sink"].is_alive() and not summary.get("_final") \
                        and not hurry[1]:
                    _check(procs, status_q, summary_sink=summary)
                    time.sleep(0.05)
            else:
                send("stop")
            if hurry[0]:                    # all at once: SIGTERM, a moment, then SIGKILL
                for p in procs.values():
                    if p.is_alive():
                        p.terminate()
                end = time.monotonic() + 1.0
                for p in procs.values():
                    p.join(timeout=max(0.0, end - time.monotonic()))
                for p in procs.values():     # one busy in native code (a Zenoh call) may not get to its handler
                    if p.is_alive():
                        p.kill()
            for name, p in procs.items():
                p.join(timeout=10)
                if p.is_alive():
                    p.terminate()
                    p.join(timeout=5)
                if p.is_alive():
                    p.kill()
                    p.join()
        finally:
            if old_handler is not None:
                signal.signal(signal.SIGINT, old_handler)
        part = partial_path(output_path)
        if os.path.exists(part):        # the sink died before finalising: no half file is left behind
            log.warning("output %s was not finalised (the sink stopped early); nothing was written", output_path)
            os.remove(part)
        for s in subs:
            s.undeclare()
        control.undeclare()
        session.close()
    result.summary = {k: v for k, v in summary.items() if not k.startswith("_")}
    result.summary["rejected"] = merge_rejections([summary.get("rejected"), envelope.rejections.summary()])
    result.summary["wall_s"] = time.perf_counter() - t_launch
    result.summary["layout"] = "zenoh, one process per stage"
    if result.exit_code == 0 and not finalised:
        result.exit_code = 1
    return result


def _check(procs: dict, status_q: "queue.Queue[dict]", summary_sink: Optional[dict]):
    """Drain status messages; return (stage, reason) of a failure, else None."""
    failure = None
    while True:
        try:
            st = status_q.get_nowait()
        except queue.Empty:
            break
        if st.get("state") == "failed" and failure is None:
            failure = (st["stage"], f"stage {st['stage']} failed: {st.get('error', 'unknown error')}")
        if st.get("stage") == "sink" and st.get("state") in ("done", "finalised") and summary_sink is not None:
            summary_sink.update(st.get("summary", {}))
            summary_sink["_final"] = True
            if st["state"] == "done":
                summary_sink["_done"] = True
    if failure:
        return failure
    for name, p in procs.items():
        if p.exitcode is not None and not (p.exitcode == 0 and name == "sink"):
            how = f"exit code {p.exitcode}" if p.exitcode >= 0 else f"killed by signal {-p.exitcode}"
            return name, f"stage {name} died ({how})"
    return None
