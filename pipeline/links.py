"""A stage process's ends of the wire: sealed publishers (pipeline.envelope), the input inbox
(FIFO offline, newest-only live), the output fan-out to replicas, the catalogue query, and the
refine mode's inbox of the track stage's predicted poses."""
from __future__ import annotations

import collections
import queue
import threading
import time
from typing import Optional

import orjson

from .envelope import Envelope
from .errors import PipelineError, WireFormatError
from .packets import packet_to_catalogue
from .replicas import replica_of
from .transport import Keys
from .wire import decode_packet, encode_packet

__all__ = ["BlockingPut", "SealedPublisher", "Inbox", "Output", "fetch_catalogue", "FeedbackInbox"]


class BlockingPut:
    """session.put with congestion control BLOCK: the end-of-stream marker is never dropped."""

    def __init__(self, session, key: str, envelope: Envelope):
        import zenoh
        self.session, self.key, self.cc, self.envelope = session, key, zenoh.CongestionControl.BLOCK, envelope

    def put(self, data: bytes) -> None:
        self.envelope.put(self.session, self.key, data, congestion_control=self.cc)


class SealedPublisher:
    """A declared publisher whose puts carry the run's authenticator."""

    def __init__(self, publisher, key: str, envelope: Envelope):
        self.publisher, self.key, self.envelope = publisher, key, envelope

    def put(self, data: bytes, **kw) -> None:
        self.envelope.put(self.publisher, self.key, data, **kw)

    def undeclare(self) -> None:
        self.publisher.undeclare()


class Inbox:
    """Input of a stage: FIFO (offline) or newest-only (live, counting drops). Live, an
    end-of-stream marker never displaces a frame waiting beside it (those come first) nor
    another end marker (N estimate replicas send N to the track stage). ``keep``
    (live): how many of the newest frames wait -- one per producer, so a fast stage fed by
    ``keep`` estimate replicas takes each replica's newest result instead of only the last to
    arrive while it was busy; given out oldest first."""

    def __init__(self, latest_only: bool, keep: int = 1):
        self.latest_only = latest_only
        self.q: "queue.Queue[bytes]" = queue.Queue()
        self.cv = threading.Condition()
        self.slots: "collections.deque[bytes]" = collections.deque()     # the newest frames not taken yet
        self.keep = max(1, int(keep))
        self.eos: list[bytes] = []             # end markers (one per producer: estimate replicas), given out after the slots
        self.dropped = 0

    def put(self, data: bytes) -> None:   # zenoh callback thread: never blocks long
        if not self.latest_only:
            self.q.put(data)
            return
        with self.cv:
            if b'"kind":"eos"' in data[:64]:
                self.eos.append(data)
            else:
                if len(self.slots) >= self.keep:
                    self.slots.popleft()
                    self.dropped += 1
                self.slots.append(data)
            self.cv.notify()

    def get(self, timeout: float) -> Optional[bytes]:
        if not self.latest_only:
            try:
                return self.q.get(timeout=timeout)
            except queue.Empty:
                return None
        with self.cv:
            if not self.slots and not self.eos:
                self.cv.wait(timeout)
            if self.slots:
                return self.slots.popleft()
            return self.eos.pop(0) if self.eos else None


def fetch_catalogue(session, keys: Keys, envelope: Envelope, timeout_s: float = 60.0, max_bytes: int = 1 << 28):
    """Ask the source's queryable for the object catalogue (retrying until it answers); a reply
    without the run's authenticator or that does not decode is dropped (counted)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for reply in session.get(keys.catalogue, timeout=2.0):
            if reply.ok is None:
                continue
            payload = envelope.sample_payload(reply.ok, max_bytes)
            if payload is None:
                continue
            try:
                return packet_to_catalogue(decode_packet(payload))
            except (WireFormatError, PipelineError, KeyError, TypeError, ValueError) as e:
                envelope.rejections.count(keys.catalogue, "malformed", f"{type(e).__name__}: {e}")
        time.sleep(0.2)
    raise PipelineError(f"no source answered on {keys.catalogue} within {timeout_s:.0f} s")


class Output:
    """A stage's publishers: frames to ``pubs[seq % len(pubs)]`` (one per estimate replica for
    the segment stage, one per segment replica for the source, else one) or, ``every``, to each
    of them (estimate replicas sharing the objects), the end marker to every ``eos`` publisher
    (blocking)."""

    def __init__(self, pubs: list, eos: list, every: bool = False):
        self.pubs, self.eos, self.every = pubs, eos, every

    def put(self, q) -> None:
        data = encode_packet(q)
        if q.is_eos:
            self.put_eos(data)
        else:
            self.send(q.seq, data)

    def send(self, seq: int, data: bytes) -> None:
        """Frame ``seq`` already in wire form (the source keeps its frames so)."""
        for pub in (self.pubs if self.every else [self.pubs[replica_of(seq, len(self.pubs)) - 1]]):
            pub.put(data)

    def put_eos(self, data: bytes) -> None:
        for e in self.eos:
            e.put(data)


class FeedbackInbox:
    """Refine mode, in the estimate stage: the track stage's predicted poses per frame (JSON
    ``{"seq": n, "poses": [...]}`` on ``feedback``), handed to the stage before each frame."""

    def __init__(self, realtime: bool, timeout_s: float, key: str):
        self.realtime, self.timeout_s, self.key = realtime, timeout_s, key
        self.poses: dict[int, dict] = {}
        self.cv = threading.Condition()

    def take(self, sample, payload: bytes) -> None:     # zenoh callback (through the envelope's guard)
        fb = orjson.loads(payload)
        seq = int(fb["seq"])
        with self.cv:
            self.poses[seq] = fb
            self.cv.notify_all()

    def hand(self, obj, seq: int, stopped) -> None:
        """Before the estimate stage ``obj`` takes frame ``seq``: offline, wait for the poses of
        frame ``seq - 1`` (deterministic: the same input gives the same output, also when the
        stream is replayed; PipelineError after ``timeout_s``); live: the newest that arrived,
        never waiting. Older ones are dropped and counted (``feedback_stale``). ``stopped()``:
        the run is ending (stop waiting)."""
        with self.cv:
            if self.realtime:
                if self.poses:
                    newest = max(self.poses)
                    obj.feedback(self.poses.pop(newest))
                    obj.counts["feedback_stale"] += len(self.poses)
                    self.poses.clear()
                return
            want = seq - 1
            if want < 0 or obj.last_seq < 0:      # the first frame (of this process): nothing to wait for
                return
            deadline = time.monotonic() + self.timeout_s
            while want not in self.poses:
                if stopped():
                    return
                if time.monotonic() > deadline:
                    raise PipelineError(f"estimate: no tracked poses for frame {want} from the track stage within "
                                        f"track.feedback_timeout_s = {self.timeout_s:g} s (on {self.key})")
                self.cv.wait(0.2)
            for k in [k for k in self.poses if k < want]:     # older ones: passed, dropped and counted
                del self.poses[k]
                obj.counts["feedback_stale"] += 1
            obj.feedback(self.poses.pop(want), replace=True)
