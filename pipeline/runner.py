"""A stage process: one Zenoh session around one stage object.

The loop subscribes to the stage's input key, calls ``step`` and publishes the result on
its output key. Offline mode is lossless: publishers block under congestion (bounded by
the source's credits) and the input queue keeps every packet in order. Live mode keeps
only the newest input (older ones are counted as dropped) and publishers drop instead of
blocking. Every stage declares a liveliness token once ready and reports its state on
``status/<stage>``; errors are reported there before the process exits non-zero. The ends
of the wire are :mod:`pipeline.links`; the source's send loop :mod:`pipeline.source_loop`.

Every message put carries the run's authenticator and every message received is opened
(:mod:`pipeline.envelope`): one that is oversized, unsigned, forged, replayed or does not
decode is dropped and counted, never raised; the counts travel with the end-of-stream marker
to the sink's summary.
"""
from __future__ import annotations

import collections
import json
import logging
import os
import queue
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Optional

from .config import PipelineConfig
from .envelope import Envelope, configured_secret, run_key
from .errors import PipelineError, WireFormatError
from .links import BlockingPut, FeedbackInbox, Inbox, Output, SealedPublisher, fetch_catalogue
from .packets import catalogue_to_packet
from .source_loop import SourceLoop
from .transport import STAGE_INPUT, STAGE_OUTPUT, STAGES, Keys, open_session, stage_kind, stage_names
from .wire import decode_packet, encode_packet, json_bytes

__all__ = ["StageSpec", "StageRunner", "stage_main"]

log = logging.getLogger(__name__)

FEEDBACK_KEPT = 64      # refine mode: the track stage's latest feedback messages, put again for a restarted estimate process


@dataclass
class StageSpec:
    """Everything a stage process needs, as plain data (it crosses a spawn boundary)."""
    name: str
    config: dict
    base_dir: str
    run_id: str
    input_path: str = ""
    output_path: str = ""
    listen: Optional[list] = None
    listen_free: bool = False        # listen on a free loopback port (chosen again if taken first)
    connect: Optional[list] = None
    realtime: bool = False
    rate: float = 1.0
    ignore_sigint: bool = False
    log_level: int = logging.WARNING
    secret: str = ""                 # the run's secret (hex), from the orchestrator; "" = configured_secret() or none
    environ: Optional[dict] = None   # the process's environment, set first (a forkserver's child has the server's)
    extra: dict = field(default_factory=dict)


class StageRunner:
    def __init__(self, spec: StageSpec):
        self.spec = spec
        self.name = spec.name                   # process name: "estimate-2" for replica 2
        self.kind = stage_kind(spec.name)       # the stage it runs
        if self.kind not in STAGES:
            raise PipelineError(f"unknown stage {spec.name!r}; stages: {', '.join(STAGES)}")
        self.cfg = PipelineConfig.from_dict({**spec.config, "base_dir": spec.base_dir})
        self.replicas = self.cfg.estimate.replicas
        self.seg_replicas = self.cfg.segment.replicas
        names = stage_names(self.replicas, self.seg_replicas)
        if spec.name not in names:
            raise PipelineError(f"stage {spec.name!r} with estimate.replicas = {self.replicas}, segment.replicas = "
                                f"{self.seg_replicas}: the {self.kind} processes are "
                                f"{', '.join(n for n in names if stage_kind(n) == self.kind)} (use the same estimate.replicas "
                                f"and segment.replicas on every stage)")
        self.replica = int(spec.name.split("-")[1]) if "-" in spec.name else 1
        self.share = self.cfg.replica_share      # what estimate replicas share: "frames", "objects" or ""
        self.catalogue = None
        self.keys = Keys(spec.run_id)
        self.control: "queue.Queue[dict]" = queue.Queue()
        self.acked = -1
        self.ack_cv = threading.Condition()
        self.started = threading.Event()
        self.abort = threading.Event()
        self.stop = threading.Event()
        self.resend = threading.Event()
        self.replay = threading.Event()     # source: send the stream again from its first frame
        self.end_stream = threading.Event()  # source of a live feed: end the stream (EOS) and let the run finish
        self.dup_acked = -1                 # source: frames the sink received again (replay credits)
        self.feedback_pub = None
        self.feedback_sent: "collections.deque[bytes]" = collections.deque(maxlen=FEEDBACK_KEPT)
        self.resend_requests = 0            # lost frames asked for again (sink, track)
        try:
            secret = bytes.fromhex(spec.secret) if spec.secret else configured_secret(self.cfg.run.secret_file)
        except ValueError as e:
            raise PipelineError(str(e)) from None
        if secret is None and spec.extra.get("standalone"):
            log.warning("%s: no run secret (%s or run.secret_file): any peer that reaches this run's endpoints and "
                        "knows its run id %r can send it messages (docs/zenoh.md)", self.name,
                        "CSA6D_RUN_SECRET", spec.run_id)
        self.envelope = Envelope(run_key(secret, spec.run_id), owner=f"stage {self.name}")
        self.max_data_bytes = int(self.cfg.run.max_message_mb * (1 << 20))
        self.got_input = threading.Event()  # standalone: the first input arrived (stop announcing "ready")

    # --- control -----------------------------------------------------------------------------
    def _on_control(self, sample, payload: bytes) -> None:
        cmd = json.loads(payload).get("cmd")
        if cmd == "start":
            self.started.set()
        elif cmd == "abort":
            self.abort.set()
            self.started.set()
        elif cmd == "stop":
            self.stop.set()
            self.started.set()
        elif cmd == "end":             # a live feed's stream ends here (csa6d run ros2: Ctrl-C)
            self.end_stream.set()
        elif cmd == "resend":
            self.resend.set()
        elif cmd == "replay":
            self.replay.set()
        with self.ack_cv:
            self.ack_cv.notify_all()

    def _on_ack(self, sample, payload: bytes) -> None:
        msg = json.loads(payload)
        seq, dup = int(msg.get("seq", -1)), int(msg.get("dup", -1))
        with self.ack_cv:
            self.acked = max(self.acked, seq)
            self.dup_acked = max(self.dup_acked, dup)
            self.ack_cv.notify_all()

    def _status(self, state: str, **kw) -> None:
        self.status_pub.put(json.dumps({"stage": self.name, "state": state, **kw}).encode())

    def _put(self, key: str, data: bytes) -> None:
        self.envelope.put(self.session, key, data)

    def _announce_ready(self) -> None:
        """"ready" again each second until the run starts or input flows: a status message put
        before the orchestrator's (or a standalone source's) subscription reached this process
        is not lost for good."""
        while not (self.got_input.wait(1.0) or self.started.is_set() or self.stop.is_set() or self.abort.is_set()):
            try:
                self._status("ready")
            except Exception:       # noqa: BLE001 -- the session is closing
                return

    def _on_input(self, inbox: "Inbox"):
        def take(sample, payload: bytes) -> None:
            self.got_input.set()
            inbox.put(payload)
        return take

    def _rejected_text(self) -> str:
        r = self.envelope.rejections.summary()
        return f"foreign/malformed messages dropped: {r['dropped']} on {r['keys']} keys"

    # --- main ----------------------------------------------------------------------------------
    def run(self) -> int:
        if (self.kind == "estimate" and self.cfg.estimate.estimator == "csa6d") or \
                (self.kind == "segment" and self.cfg.segment.segmenter == "network"):
            # torch (about 1.3 s) imported while this process opens its session and waits for the
            # source's catalogue, instead of after it; the stage's own import waits for this one
            threading.Thread(target=_preload, args=("torch",), name="preload", daemon=True).start()
        import zenoh
        spec = self.spec
        self.session = open_session(self.cfg.zenoh, spec.listen, spec.connect, listen_free=spec.listen_free)
        s = self.session
        obj = None
        token = None
        subs = []
        env = self.envelope
        self.status_pub = SealedPublisher(s.declare_publisher(self.keys.status(self.name),
                                                               congestion_control=zenoh.CongestionControl.BLOCK),
                                           self.keys.status(self.name), env)
        try:
            subs.append(s.declare_subscriber(self.keys.control, env.guard(self._on_control)))
            live = spec.realtime
            cc = zenoh.CongestionControl.DROP if live else zenoh.CongestionControl.BLOCK
            if self.kind == "source":
                from .stages.source import SourceStage
                obj = SourceStage(self.cfg, spec.input_path, end=self.end_stream)
                cat_payload = encode_packet(catalogue_to_packet(obj.catalogue))
                subs.append(s.declare_queryable(self.keys.catalogue, lambda q: q.reply(
                    self.keys.catalogue, cat_payload, attachment=env.seal(self.keys.catalogue, cat_payload))))
                subs.append(s.declare_subscriber(self.keys.ack, env.guard(self._on_ack)))
            else:
                catalogue = self.catalogue = fetch_catalogue(s, self.keys, env, self.cfg.run.start_timeout_s,
                                                             self.max_data_bytes)
                from .replicas import stage_threads
                threads = stage_threads(self.kind, self.cfg, bool(spec.extra.get("standalone")))
                if threads:
                    import torch        # replicas on one machine share its cores
                    torch.set_num_threads(threads)
                obj = self._build(catalogue)
                if self.kind == "sink":
                    obj.own_rejections = env.rejections.summary
            out_pub = eos_pub = None
            if self.kind in STAGE_OUTPUT:
                if self.kind == "segment" and self.seg_replicas > 1:     # replica k feeds estimate replica k
                    keys = [self.keys.masks(self.replica, self.replicas)]
                elif self.kind == "segment":
                    keys = [self.keys.masks(k, self.replicas) for k in range(1, self.replicas + 1)]
                elif self.kind == "source":
                    keys = [self.keys.frames(k, self.seg_replicas) for k in range(1, self.seg_replicas + 1)]
                else:
                    keys = [self.keys.data(STAGE_OUTPUT[self.kind])]
                pubs = [SealedPublisher(s.declare_publisher(k, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE),
                                         k, env) for k in keys]
                eos = pubs if not live else [BlockingPut(s, k, env) for k in keys]
                # the source sends its frames as raw bytes (kept to send again); replicas sharing the objects take every frame
                out_pub = eos_pub = Output(pubs, eos, every=self.kind == "segment" and self.share == "objects")
            inbox = None
            if self.kind in STAGE_INPUT:
                inbox = Inbox(latest_only=live and self.kind != "sink",
                               keep=self.replicas if self.kind == "track" else 1)   # one per estimate replica
                key = self.keys.masks(self.replica, self.replicas) if self.kind == "estimate" \
                    else self.keys.frames(self.replica, self.seg_replicas) if self.kind == "segment" \
                    else self.keys.data(STAGE_INPUT[self.kind])
                subs.append(s.declare_subscriber(key, env.guard(self._on_input(inbox), self.max_data_bytes)))
            ack_pub = SealedPublisher(s.declare_publisher(self.keys.ack, congestion_control=zenoh.CongestionControl.BLOCK),
                                       self.keys.ack, env) if self.kind == "sink" else None
            self.feedback_pub = None
            if self.cfg.refine_tracking and self.kind == "track":
                self.feedback_pub = SealedPublisher(s.declare_publisher(
                    self.keys.feedback, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE), self.keys.feedback, env)
            if self.cfg.refine_tracking and self.kind == "estimate":
                self.feedback_in = FeedbackInbox(spec.realtime, self.cfg.track.feedback_timeout_s, self.keys.feedback)
                subs.append(s.declare_subscriber(self.keys.feedback, env.guard(self.feedback_in.take)))
            if spec.extra.get("standalone"):
                subs += self._standalone_watch()
            token = s.liveliness().declare_token(self.keys.alive(self.name))
            self._status("ready")
            threading.Thread(target=self._announce_ready, name=f"{self.name}-ready", daemon=True).start()
            if self.kind == "source":
                SourceLoop(self, obj, out_pub, eos_pub).run()
            else:
                self._run_stage(obj, inbox, out_pub, eos_pub, ack_pub)
            return 0
        except Exception as e:  # report, then exit non-zero
            if isinstance(e, PipelineError) and env.rejections.total:
                e = PipelineError(f"{e} ({self._rejected_text()})")
            msg = f"{type(e).__name__}: {e}"
            log.error("stage %s failed: %s", self.name, msg)
            log.debug("%s", traceback.format_exc())
            try:
                self._status("failed", error=msg)
                time.sleep(0.2)
            except Exception:
                pass
            return 1
        finally:
            if obj is not None and self.kind not in ("sink", "source"):
                try:
                    obj.close()             # the estimate stage's verification workers
                except Exception as e:
                    log.error("%s: close failed: %s", self.name, e)
            if obj is not None and self.kind == "sink" and not obj.closed:
                try:
                    summ = obj.close({"aborted": True})
                    self._status("finalised", summary=summ)
                except Exception as e:
                    log.error("sink: could not finalise %s: %s", spec.output_path, e)
            if token is not None:
                token.undeclare()
            for sub in subs:
                try:
                    sub.undeclare()
                except Exception:
                    pass
            time.sleep(0.05)
            s.close()

    def _standalone_watch(self) -> list:
        """Without an orchestrator: the source starts once every other stage has said it is
        ready (authenticated status messages, not liveliness tokens, which anyone can declare),
        and every stage stops when the sink reports that it is done."""
        alive: set[str] = set()
        others = set(stage_names(self.replicas, self.seg_replicas)) - {"source"}

        def on_status(smp, payload: bytes):
            st = json.loads(payload)
            if st.get("state") == "ready" and self.kind == "source":
                alive.add(st.get("stage"))
                if others <= alive:
                    self.started.set()
            if st.get("stage") == "sink" and st.get("state") in ("done", "finalised"):
                self.stop.set()
                self.started.set()
            if st.get("state") == "failed":
                log.error("stage %s failed: %s", st.get("stage"), st.get("error"))

        return [self.session.declare_subscriber(self.keys.status(), self.envelope.guard(on_status))]

    def _build(self, catalogue):
        spec, cfg = self.spec, self.cfg
        if self.kind == "segment":
            from .stages.segment import SegmentStage
            return SegmentStage(cfg, catalogue)
        if self.kind == "estimate":
            from .stages.estimate import EstimateStage
            return EstimateStage(cfg, catalogue, realtime=self.spec.realtime,
                                 standalone=bool(self.spec.extra.get("standalone")),
                                 part=(self.replica, self.replicas) if self.share == "objects" else None)
        if self.kind == "track":
            from .stages.track import TrackStage
            return TrackStage(cfg, catalogue, realtime=self.spec.realtime,
                              restarted=bool(self.spec.extra.get("restarted")))
        from .stages.sink import SinkStage
        from .model_choice import estimator_label
        return SinkStage(cfg, spec.output_path, catalogue,
                         estimator_label=estimator_label(spec.extra.get("estimator", ""), cfg, catalogue),
                         realtime=spec.realtime)

    def _run_stage(self, obj, inbox, out: Optional[Output], _eos, ack_pub) -> None:
        is_sink = self.kind == "sink"
        finished = False
        missing_since = None                # sink: since when frame obj.next_seq has been lost
        drop_once = self.spec.extra.get("drop_once")     # fault tests: lose this frame once here
        skip_upto = -1                      # estimate replicas sharing the objects: frames of theirs already passed
        merge = None
        if self.kind == "track" and self.share == "objects":     # every frame's parts from the replicas, joined
            from .replicas import PartMerge
            merge = PartMerge(self.replicas, self.catalogue.names if self.catalogue is not None else (),
                              live=self.spec.realtime, resume=bool(self.spec.extra.get("restarted")),
                              hold_s=self.cfg.track.live_reorder_s)
        elif self.kind == "track":          # the estimates in frame order, from any number of replicas
            from .replicas import ReplicaMerge
            merge = ReplicaMerge(self.replicas, live=self.spec.realtime, resume=bool(self.spec.extra.get("restarted")),
                                 hold_s=self.cfg.track.live_reorder_s)
            if merge.hold_s > 0:             # live: which frame each estimate replica is on
                def on_taken(smp, payload, merge=merge):
                    merge.taking(int(str(smp.key_expr).rsplit("/", 1)[1]), int(payload))
                self._taken_sub = self.session.declare_subscriber(self.keys.taken(), self.envelope.guard(on_taken))
        while not (self.stop.is_set() or self.abort.is_set()):
            if self.feedback_pub is not None and self.resend.is_set():
                # frames are sent again for a restarted estimate process: it needs the poses this
                # stage predicted for the frames it has passed already
                self.resend.clear()
                for fb in list(self.feedback_sent):
                    self.feedback_pub.put(fb)
            data = inbox.get(timeout=0.01 if merge is not None and merge.held else 0.2)
            if merge is not None and merge.held:          # live: held frames whose wait is over
                for r in merge.due():
                    self._step(obj, r, out)
            if is_sink and not finished:
                missing_since = self._ask_again(obj.missing, missing_since, obj)
            elif merge is not None and not self.spec.realtime:
                missing_since = self._ask_again(merge.waiting, missing_since)
            if data is None:
                continue
            t_packet = time.perf_counter()
            try:
                p = decode_packet(data)
            except WireFormatError as e:     # authentic but undecodable: this message only
                self.envelope.rejections.count(f"{self.name} input", "malformed", str(e))
                continue
            if drop_once is not None and p.seq == drop_once and not p.is_eos:
                drop_once = None
                log.warning("%s: frame %d dropped (fault test)", self.name, p.seq)
                continue
            if is_sink:
                dups = obj.duplicates
                for seq in obj.step(p):
                    ack_pub.put(json.dumps({"seq": seq}).encode())
                if obj.duplicates > dups:       # a frame it had (a replay): credit for the source
                    ack_pub.put(json.dumps({"dup": p.seq}).encode())
                if not p.is_eos:
                    obj.packet_ms.append((time.perf_counter() - t_packet) * 1e3)
                if obj.done and not finished:
                    finished = True
                    summ = obj.close()
                    self._status("done", summary=summ)
                    if self.spec.extra.get("standalone"):
                        self.stop.set()
                continue
            if self.kind == "estimate" and self.share == "objects" and not p.is_eos:
                # frames sent again for a restarted replica: this one's parts of them have gone on;
                # the stream replayed from its start for a restarted track stage: all of it again
                if self.replay.is_set():
                    self.replay.clear()
                    skip_upto = -1
                if self.resend.is_set():
                    self.resend.clear()
                    skip_upto = obj.last_seq
                if p.seq <= skip_upto:
                    continue
            if self.kind == "estimate" and self.replicas > 1:
                p.meta["replica"] = self.replica
            for r in (merge.push(p) if merge is not None else [p]):
                if r.is_eos:
                    self._report_rejections(r)
                    late = merge.dropped if merge is not None and self.spec.realtime else 0
                    r.meta.setdefault("drops", {})[self.name] = inbox.dropped + late
                    if self.resend_requests:
                        r.meta.setdefault("resend_requests", {})[self.name] = self.resend_requests
                self._step(obj, r, out)

    def _report_rejections(self, eos) -> None:
        """The messages this stage dropped so far, on the end-of-stream marker (for the sink's summary)."""
        r = self.envelope.rejections.summary()
        if r["dropped"]:
            eos.meta.setdefault("rejected", {})[self.name] = r
            log.warning("%s: %s", self.name, self._rejected_text())

    def _ask_again(self, missing: bool, since: Optional[float], sink=None) -> Optional[float]:
        """Offline sink or track stage: a frame lost on the way (a later one is here) is asked for
        again after ``run.resend_after_s``, and again every that long: the source sends every
        unacknowledged frame once more; the track stage and the sink drop what they already passed."""
        if not missing:
            return None
        now = time.monotonic()
        if since is None:
            return now
        if now - since < self.cfg.run.resend_after_s:
            return since
        self.resend_requests += 1
        if sink is not None:
            sink.resend_requests = self.resend_requests
        log.warning("%s: a frame has not arrived while later ones did; asking for it again (%d)", self.name,
                    self.resend_requests)
        self._put(self.keys.control, json.dumps({"cmd": "resend", "from": self.name}).encode())
        return now

    def _step(self, obj, p, out: Output) -> None:
        """One input packet through the stage object; its outputs published."""
        if p.is_eos:
            for q in obj.step(p):           # frames a stage held back come out before the end marker
                out.put(q)
                if not q.is_eos and self.kind == "track" and self.cfg.track.publish_poses:
                    self._publish_poses(q)
            return
        if self.kind == "estimate" and self.cfg.refine_tracking:
            self.feedback_in.hand(obj, p.seq, lambda: self.stop.is_set() or self.abort.is_set())
        if self.kind == "estimate" and self.spec.realtime and self.share == "frames" and self.cfg.track.live_reorder_s > 0:
            self._put(self.keys.taken(self.replica), str(p.seq).encode())   # the track stage may wait for it
        for q in obj.step(p):
            out.put(q)
            if self.kind == "track" and self.cfg.track.publish_poses:
                self._publish_poses(q)
        if self.feedback_pub is not None and obj.feedback is not None:
            fb = json_bytes(obj.feedback)
            self.feedback_pub.put(fb)
            self.feedback_sent.append(fb)
            obj.feedback = None

    def _publish_poses(self, p) -> None:
        from .stages.track import pose_messages
        for obj_name, msg in pose_messages(p, self.keys.run):
            self.session.put(self.keys.poses(obj_name), json_bytes(msg), encoding="application/json")


def _preload(*modules: str) -> None:
    """Import ``modules`` (a thread's work at a stage's start); a failure is the later import's to report."""
    import importlib
    for m in modules:
        try:
            importlib.import_module(m)
        except Exception:       # noqa: BLE001 -- raised again where the stage imports it
            return


def _exit_on_sigterm(signum, frame) -> None:
    raise SystemExit(143)   # unwinds through finally blocks: the sink finalises its file


def stage_main(spec: StageSpec) -> None:
    """Entry point of a stage process (spawned, or forked from csa6d run's forkserver)."""
    if spec.environ is not None:
        os.environ.clear()
        os.environ.update(spec.environ)
    logging.basicConfig(level=spec.log_level, format=f"%(levelname)s [{spec.name}] %(name)s: %(message)s")
    if spec.ignore_sigint:
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # the orchestrator coordinates Ctrl-C
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    try:
        code = StageRunner(spec).run()
    except PipelineError as e:
        print(f"csa6d stage {spec.name}: error: {e}", file=sys.stderr)
        code = 2
    sys.exit(code)
