"""``csa6d run``: start every stage as its own process over one Zenoh network and supervise.

The orchestrator's session listens on a loopback endpoint; each stage connects to it and listens
on its own loopback port so peers link directly. A stage process is never a fork of the
orchestrator (which holds a Zenoh session's threads): it comes from a ``forkserver``, a fresh
process that imported the stages' modules once (:data:`STAGE_PRELOAD`), or is spawned
(``run.start_method``; stages whose thread pools are limited are always spawned, with the limits
in their environment). Each
stage gets the run's secret with its spec (:mod:`pipeline.envelope`: every message carries its
authenticator). The source starts only when every stage has said, in an authenticated status
message, that it is ready. If a stage dies,
the run reports which and why, tells the sink to finalise what it has, stops the others
and returns non-zero (or restarts the stage when ``run.on_stage_failure = "restart"`` and
the stage is not the source or the sink). Ctrl-C does the same and returns 130; SIGTERM to the
run's process as well, and returns 143.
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

__all__ = ["RunResult", "Faults", "Supervisor", "run_pipeline", "STAGE_PRELOAD", "start_stage_server",
           "stop_stage_server"]

log = logging.getLogger(__name__)

# What every stage process imports before it is ready, imported once by the forkserver that the
# stages are forked from: 0.3-0.8 s of CPU per process otherwise, five processes on two cores
# (csa6d run demo/demo.mcap: ready 2.4-2.5 s after the launch against 3.2-3.4 s spawned). Not torch: only
# the estimate process (and a network segmenter's) needs it, and it imports it in a thread while
# it opens its session; in the server it would hold up every stage by its 1.3 s.
STAGE_PRELOAD = ("pipeline.runner", "pipeline.stages.source", "pipeline.stages.segment", "pipeline.stages.estimate",
                 "pipeline.stages.track", "pipeline.stages.sink", "pipeline.foxglove_scene", "recordings.reader",
                 "recordings.writer", "tracking.tracker", "fitting.refine", "fitting.pool", "scipy.spatial",
                 "scipy.optimize", "cv2")


def _forkserver_context(cfg: PipelineConfig):
    """The forkserver context the stages start from, or None to spawn them (``run.start_method``)."""
    method = cfg.run.start_method
    if method == "spawn" or "forkserver" not in mp.get_all_start_methods():
        if method == "forkserver":
            raise PipelineError("run.start_method = \"forkserver\": this OS has no forkserver start method "
                                "(use \"auto\" or \"spawn\")")
        return None
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(STAGE_PRELOAD))     # no effect once this process's forkserver runs
    return ctx


def start_stage_server(cfg: PipelineConfig) -> None:
    """Start the forkserver now, so that it imports the stages' modules while the command does
    its own checks (csa6d run: the recording's preflight); a no-op with ``run.start_method = "spawn"``.
    The server, and every stage forked from it, starts with SIGINT ignored: a Ctrl-C during its
    imports is the orchestrator's to handle, not a KeyboardInterrupt that ends the server."""
    if _forkserver_context(cfg) is None:
        return
    from multiprocessing import forkserver
    main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        forkserver.ensure_running()         # started again if it died
    finally:
        if main:
            signal.signal(signal.SIGINT, before)


def stop_stage_server() -> None:
    """End this process's forkserver (the next run starts a fresh one): the benchmarks time each
    run's start as a fresh command's. A server outlives runs otherwise (a later run in the same
    process starts its stages in about 0.7 s less)."""
    from multiprocessing import forkserver
    stop = getattr(forkserver._forkserver, "_stop", None)     # CPython's own (its tests use it)
    if stop is not None:
        stop()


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


@dataclass
class Faults:
    """Fault injection, for the tests and ``python -m benchmarks faults`` only (no command sets it):
    ``kill_after = (stage, n)`` SIGKILLs that stage once n frames reached the sink;
    ``drop_once = (stage, seq)`` makes that stage lose frame ``seq`` once (as if lost on the way)."""
    kill_after: Optional[tuple[str, int]] = None
    drop_once: Optional[tuple[str, int]] = None


def run_pipeline(input_path: str, output_path: str, cfg: PipelineConfig, *, realtime: bool = False,
                 rate: float = 1.0, progress: bool = True, faults: Optional[Faults] = None) -> RunResult:
    """Run all stages as processes; returns when the stream is done, a stage failed, or on Ctrl-C."""
    import zenoh  # noqa: F401 -- fails here, before any process starts, when Zenoh is not installed
    # Ctrl-C is remembered as well as raised (pipeline.interrupt): a KeyboardInterrupt swallowed
    # inside a library still stops the run, the loops below check the flag
    from . import interrupt
    before = interrupt.install()
    term_before = interrupt.install_terminate()
    try:
        return Supervisor(input_path, output_path, cfg, realtime, rate, progress, faults or Faults(),
                          interrupt.interrupted).run()
    finally:
        interrupt.restore(before)
        interrupt.restore_terminate(term_before)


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
    from fitting.pool import thread_limits
    with thread_limits(threads):
        yield


def check_replicas(n: int) -> None:
    """More estimate replicas than cores cannot run side by side: refused before anything starts."""
    from .replicas import usable_cores
    cores = usable_cores()
    if n > cores:
        raise PipelineError(f"estimate.replicas = {n}: this machine gives the run {cores} core(s); run at most "
                            f"{cores} here and start the others on other machines (csa6d stage estimate --replica K/N)")


class Supervisor:
    """One run's stage processes: :meth:`launch` them, :meth:`await_ready`, :meth:`supervise`
    the stream (restarts, stalls, progress), :meth:`shut_down` (the sink finalises, every process
    ends). :meth:`run` does the four and returns the :class:`RunResult`."""

    def __init__(self, input_path: str, output_path: str, cfg: PipelineConfig, realtime: bool, rate: float,
                 progress: bool, faults: Faults, interrupted):
        import zenoh
        check_replicas(cfg.estimate.replicas)
        self.input_path, self.output_path, self.cfg = input_path, output_path, cfg
        self.realtime, self.rate, self.progress, self.faults, self.interrupted = realtime, rate, progress, faults, interrupted
        self.stages = stage_names(cfg.estimate.replicas, cfg.segment.replicas)
        self.keys = keys = Keys(cfg.run.run_id)
        z = cfg.zenoh
        self.via_router = bool(z.connect) or z.mode == "client"
        connect = list(z.connect) if self.via_router else []
        if z.listen or self.via_router:
            self.hub = list(z.listen)
            self.session = open_session(z, listen=self.hub, connect=connect)
        else:                                       # the stages connect to the orchestrator's session
            self.session, endpoint = open_session_on_free_port(z, connect=connect)
            self.hub = [endpoint]
        try:
            self.secret = configured_secret(cfg.run.secret_file) or new_secret()
        except ValueError as e:
            self.session.close()
            raise PipelineError(str(e)) from None
        self.envelope = Envelope(run_key(self.secret, keys.run), owner="csa6d run")
        self.status_q: "queue.Queue[dict]" = queue.Queue()
        self.alive: set[str] = set()          # stages that said they are ready (authenticated status messages)
        self.alive_since: dict[str, float] = {}
        self.acked = [0]
        self.subs = [
            self.session.declare_subscriber(keys.status(), self.envelope.guard(self._on_status)),
            self.session.declare_subscriber(keys.ack, self.envelope.guard(
                lambda s, payload: self.acked.__setitem__(0, self.acked[0] + 1))),
        ]
        self.control = self.session.declare_publisher(keys.control, congestion_control=zenoh.CongestionControl.BLOCK)
        self.estimator = "oracle" if cfg.estimate.estimator == "oracle" else f"csa6d:{cfg.estimate.csa6d.checkpoint}"
        self.cfg_dict = config_to_dict(cfg)
        self.cfg_dict.pop("base_dir", None)
        self.ctx = mp.get_context("spawn")
        self.fork_ctx = _forkserver_context(cfg)
        self.level = logging.getLogger().getEffectiveLevel()
        self.procs: dict[str, mp.Process] = {}
        self.t_launch = time.perf_counter()
        self.hurry = [False, False]          # [interrupted once, interrupted twice]
        self.feed_ended = False              # a live feed's stream was ended by Ctrl-C (_end_live_feed)
        self.restarts: dict[str, int] = {}
        self.resend_due: dict[str, tuple[float, str]] = {}
        self.bar = None
        self.summary: dict = {}
        self.finalised = False

    def _on_status(self, s, payload: bytes) -> None:
        st = json.loads(payload)
        if not isinstance(st, dict) or not isinstance(st.get("stage"), str):
            raise ValueError("a status message is a JSON object with a stage name")
        if st.get("state") == "ready":
            self.alive.add(st["stage"])
            self.alive_since[st["stage"]] = time.monotonic()
        self.status_q.put(st)

    def send(self, cmd: str) -> None:
        self.envelope.put(self.control, self.keys.control, json.dumps({"cmd": cmd}).encode())

    def _spec(self, name: str, restarted: bool = False, replayed: bool = False) -> StageSpec:
        z, drop = self.cfg.zenoh, self.faults.drop_once
        return StageSpec(name=name, config=self.cfg_dict, base_dir=self.cfg.base_dir, run_id=self.keys.run,
                         input_path=self.input_path, output_path=self.output_path, listen=[],
                         listen_free=not self.via_router, connect=list(z.connect) if self.via_router else self.hub,
                         realtime=self.realtime, rate=self.rate, ignore_sigint=True, log_level=self.level,
                         secret=self.secret.hex(),
                         extra={"estimator": self.estimator, "restarted": restarted and not replayed,
                                "replayed": replayed,
                                "drop_once": drop[1] if drop and drop[0] == name and not restarted else None})

    def _start(self, name: str, restarted: bool = False, replayed: bool = False) -> None:
        from .replicas import stage_threads
        spec = self._spec(name, restarted, replayed)
        ctx = self.ctx
        if self.fork_ctx is not None and not stage_threads(stage_kind(name), self.cfg):
            ctx = self.fork_ctx                 # the server's environment is its start's: this one's now goes along
            spec.environ = dict(os.environ)
        proc = ctx.Process(target=stage_main, args=(spec,), name=f"csa6d-{name}", daemon=False)
        if ctx is self.fork_ctx:
            start_stage_server(self.cfg)
        try:
            with _thread_limits(name, self.cfg):
                proc.start()
        except (OSError, EOFError) as e:    # the forkserver died (e.g. killed) or no process could be made
            raise StageFailure(f"stage {name} could not be started: {type(e).__name__}: {e}") from None
        self.procs[name] = proc

    # --- the four phases ---------------------------------------------------------------------------
    def launch(self) -> None:
        # the estimate processes first (the longest start: torch, the checkpoint, warm-ups), then from the
        # sink up; nothing flows before every stage is ready
        from . import interrupt
        first = [n for n in self.stages if stage_kind(n) == "estimate"]
        with interrupt.deferred():          # a Ctrl-C between a process's start and its record leaves no orphan
            for name in first + [n for n in reversed(self.stages) if n not in first]:
                self._start(name)
                if self.interrupted():
                    raise KeyboardInterrupt

    def await_ready(self) -> None:
        """Until every stage said it is ready; StageFailure when one failed or the time ran out."""
        deadline = time.monotonic() + self.cfg.run.start_timeout_s
        failure = None
        while set(self.stages) - self.alive:
            if self.interrupted():
                raise KeyboardInterrupt
            failure = _check(self.procs, self.status_q, summary_sink=None)
            if failure or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        if failure:
            raise StageFailure(failure[1]) from None
        if set(self.stages) - self.alive:
            raise StageFailure(f"stages {', '.join(sorted(set(self.stages) - self.alive))} did not become ready within "
                               f"{self.cfg.run.start_timeout_s:.0f} s")

    def supervise(self) -> RunResult:
        """Start the stream and watch it until the sink is done, a stage fails (restarted where
        ``run.on_stage_failure = "restart"`` allows) or no frame arrives for ``run.stall_timeout_s``."""
        cfg, summary, acked = self.cfg, self.summary, self.acked
        if self.progress:
            from tqdm import tqdm
            self.bar = tqdm(total=_frame_estimate(self.input_path), unit="frame", desc="csa6d run", file=sys.stderr,
                            dynamic_ncols=True, mininterval=0.5)
        self.send("start")
        t_stream = time.perf_counter()
        summary["start_s"] = t_stream - self.t_launch          # launching the stage processes until all are ready
        last_progress, last_count = time.monotonic(), 0
        killed = False
        kill_after = self.faults.kill_after
        from . import interrupt
        from .ros2.camera import ROS2_INPUT
        # a live feed's Ctrl-C is taken between two turns of the loop (a KeyboardInterrupt in the
        # middle of one, outside its sleep, would abort the run instead of ending the stream)
        with interrupt.deferred() if self.input_path == ROS2_INPUT else contextlib.nullcontext():
            while True:
                if self.interrupted() and not self._end_live_feed():
                    raise KeyboardInterrupt
                st = _check(self.procs, self.status_q, summary_sink=summary)
                if summary.get("_done"):
                    self.finalised = True
                    summary["stream_s"] = time.perf_counter() - t_stream
                    return RunResult(0)
                if st:
                    name, why = st
                    if cfg.run.on_stage_failure == "restart" and stage_kind(name) not in ("source", "sink") \
                            and self.restarts.get(name, 0) < cfg.run.max_restarts:
                        self.restarts[name] = self.restarts.get(name, 0) + 1
                        log.warning("stage %s failed (%s); restarting it (%d/%d)", name, why, self.restarts[name],
                                    cfg.run.max_restarts)
                        # a restarted track stage rebuilds its filters from the stream replayed from
                        # frame 0 (offline), so its output is the same; other stages get the
                        # unacknowledged frames again
                        replay = stage_kind(name) == "track" and not self.realtime
                        self._start(name, True, replay)
                        self.resend_due[name] = (time.monotonic(), "replay" if replay else "resend")
                        continue
                    return RunResult(1, failed_stage=name, error=why)
                for name, (t, cmd) in list(self.resend_due.items()):
                    # once the restarted stage is alive again, the source re-sends unacknowledged frames
                    if (name in self.alive and self.alive_since.get(name, 0) > t) or time.monotonic() - t > 60:
                        self.send(cmd)
                        del self.resend_due[name]
                        last_progress = time.monotonic()
                if self.bar is not None and acked[0] != self.bar.n:
                    self.bar.update(acked[0] - self.bar.n)
                if acked[0] != last_count:
                    last_count, last_progress = acked[0], time.monotonic()
                if kill_after and not killed and acked[0] >= kill_after[1]:
                    self.procs[kill_after[0]].kill()
                    killed = True
                if time.monotonic() - last_progress > cfg.run.stall_timeout_s:
                    return RunResult(1, error=f"no frame reached the sink for {cfg.run.stall_timeout_s:.0f} s")
                time.sleep(0.02)

    def _end_live_feed(self) -> bool:
        """A live feed (``csa6d run ros2``) ends its stream at the first Ctrl-C: the source sends
        the end marker and the run finishes what it has (True). Anything else: False (abort)."""
        from . import interrupt
        from .ros2.camera import ROS2_INPUT
        if self.input_path != ROS2_INPUT or self.feed_ended:
            return False
        self.feed_ended = True
        interrupt.clear()
        log.warning("Ctrl-C: the live stream ends here; the run finishes the frames it has (Ctrl-C again: stop at once)")
        self.send("end")
        return True

    def shut_down(self) -> None:
        """Stop every stage: after the stream, ``stop``; otherwise ``abort`` and a wait for the sink
        to finalise what it has (short after Ctrl-C; a second Ctrl-C kills at once); then every
        process is joined, terminated or killed, and a half-written output removed."""
        procs, summary, hurry = self.procs, self.summary, self.hurry

        def second_interrupt(signum, frame):
            hurry[1] = True
            for p in procs.values():
                if p.is_alive():
                    p.kill()
        old_handler = None
        if threading.current_thread() is threading.main_thread():
            old_handler = signal.signal(signal.SIGINT, second_interrupt)
        try:
            if self.bar is not None:
                self.bar.update(self.acked[0] - self.bar.n)
                self.bar.close()
            if not self.finalised:
                self.send("abort")
                wait = 30.0
                if hurry[0]:                # a sink that is up finalises what it has; one still starting has nothing
                    wait = 2.0 if "sink" in self.alive else 0.0
                deadline = time.monotonic() + wait
                while time.monotonic() < deadline and "sink" in procs and procs["sink"].is_alive() \
                        and not summary.get("_final") and not hurry[1]:
                    _check(procs, self.status_q, summary_sink=summary)
                    time.sleep(0.05)
            else:
                self.send("stop")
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
        part = partial_path(self.output_path)
        if os.path.exists(part):        # the sink died before finalising: no half file is left behind
            log.warning("output %s was not finalised (the sink stopped early); nothing was written", self.output_path)
            os.remove(part)
        for s in self.subs:
            s.undeclare()
        self.control.undeclare()
        self.session.close()

    def run(self) -> RunResult:
        result = RunResult(0)
        try:
            self.launch()
            self.await_ready()
            result = self.supervise()
        except StageFailure as e:
            result = RunResult(1, error=str(e))
            result.failed_stage = str(e).split(" ", 2)[1] if str(e).startswith("stage ") else ""
        except KeyboardInterrupt:
            from .interrupt import terminated
            result = RunResult(143, error="terminated (SIGTERM)") if terminated() else RunResult(130, error="interrupted")
            self.hurry[0] = True
        finally:
            self.shut_down()
        result.summary = {k: v for k, v in self.summary.items() if not k.startswith("_")}
        result.summary["rejected"] = merge_rejections([self.summary.get("rejected"), self.envelope.rejections.summary()])
        result.summary["wall_s"] = time.perf_counter() - self.t_launch
        result.summary["layout"] = "zenoh, one process per stage"
        if result.exit_code == 0 and not self.finalised:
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
