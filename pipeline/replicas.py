"""Estimate replicas: how frames (or a frame's objects) are shared among N estimate processes
and put back in order.

Sharing frames (``estimate.share``, frame-independent estimation):

* Routing (segment stage): frame ``seq`` goes to replica ``seq % N + 1`` on its own key
  (``csa6d/<run>/masks/<k>``); the end-of-stream marker goes to every replica.
* Merging (track stage, also with one estimate process): results arrive per replica, each in
  increasing ``seq``. :class:`ReplicaMerge` lets them on in global ``seq`` order, strictly: the
  next frame in line (last one let on + 1) goes at once, later ones wait for it (a frame lost
  on the way is asked for again and arrives later: :attr:`ReplicaMerge.waiting`). Duplicates
  and frames already let on (sent again) are dropped and counted. A restarted track stage
  starts with the smallest frame once every replica has sent something. One end marker goes
  on when every replica has sent its own (upstream stages' drop counts, the same in every
  copy, once; each replica's own). Live runs do not wait for lost frames: a frame older than
  the newest one let on is dropped and counted. With several replicas, each says which frame it
  starts on (``taken/<k>``); a result that overtook a frame a replica started on (still being
  estimated, or its result on the way) waits for it at most ``track.live_reorder_s``, so that
  both go on, in order.

Sharing objects (refine mode, the verification's hysteresis: state from frame to frame):

* Routing: every frame goes to every replica; replica k estimates the objects it owns
  (:func:`owner`: the object's index in the recording's catalogue, modulo N), so each object's
  state (the track's refinement, the hysteresis, poor fits held) stays in one process.
* Merging (track stage): :class:`PartMerge` joins the N parts of a frame into one (estimates
  and skipped objects in catalogue order, per-stage times the slowest part's) and lets frames on
  in ``seq`` order. Live, a frame whose parts are not all in goes on with those that are once a
  later frame is complete or its first part has waited ``track.live_reorder_s`` (counted as
  ``partial``: a replica skipped it for a newer one).
"""
from __future__ import annotations

import heapq
import threading
import time
from typing import Optional

from fitting.pool import usable_cores

from .wire import Packet

__all__ = ["replica_of", "owner", "in_order", "usable_cores", "network_processes", "stage_threads", "ReplicaMerge", "PartMerge"]


def network_processes(cfg) -> int:
    """The processes of a run that run a network side by side on this machine: the estimate
    replicas with the CSA6D estimator, the segment replicas with the segmentation network."""
    return ((cfg.estimate.replicas if cfg.estimate.estimator == "csa6d" else 0)
            + (cfg.segment.replicas if cfg.segment.segmenter == "network" else 0))


def stage_threads(kind: str, cfg, standalone: bool = False) -> Optional[int]:
    """Threads (torch, OpenMP, BLAS) of one process of stage ``kind``: for the estimate stage
    ``estimate.csa6d.threads`` when set; for a network process that shares this machine with
    others (:func:`network_processes`: estimate replicas, the segmentation network beside the
    estimator; not ``standalone`` on a machine of its own) its share of the cores, at least 1;
    None: the libraries' defaults (one network process, or a stage without one). Each process's
    OpenMP threads wait for one another at every parallel region, spinning: more of them than
    cores starve the processes beside them (the demo live with the segmentation network and two
    estimate replicas on 2 cores: 6-8 frames/s with the defaults, 10-12 with a thread each)."""
    if kind == "estimate" and cfg.estimate.csa6d.threads:
        return cfg.estimate.csa6d.threads
    runs_network = (kind == "estimate" and cfg.estimate.estimator == "csa6d") or \
        (kind == "segment" and cfg.segment.segmenter == "network")
    n = network_processes(cfg)
    return max(1, usable_cores() // n) if runs_network and n > 1 and not standalone else None


def replica_of(seq: int, n: int) -> int:
    """The replica (1-based) that estimates frame ``seq`` of ``n`` replicas."""
    return int(seq) % int(n) + 1


def owner(name: str, names, n: int) -> int:
    """The replica (1-based) of ``n`` that estimates object ``name`` when replicas share the
    objects: its index in ``names`` (the catalogue's order) modulo ``n``; an object not in it by
    its name's CRC-32 (the same in every process)."""
    import zlib
    names = list(names)
    i = names.index(name) if name in names else zlib.crc32(name.encode())
    return i % int(n) + 1


def in_order(entries, rank: dict) -> list:
    """Estimate (or skipped-object) entries sorted by their object's ``rank`` (name -> index in
    the catalogue; others after, by name): the estimate stage's output order, so that a frame
    joined from replicas' parts reads as one replica's."""
    return sorted(entries, key=lambda e: (rank.get(e.get("name"), len(rank)), str(e.get("name"))))


def _drops_of(eos: dict) -> dict:
    """Upstream stages' drop counts over end markers (the same in every copy: the largest)."""
    drops: dict = {}
    for k in sorted(eos):
        for name, v in eos[k].meta.get("drops", {}).items():
            drops[name] = max(drops.get(name, 0), int(v))
    return drops


class ReplicaMerge:
    """Results of ``n`` estimate replicas -> one stream in ``seq`` order (see the module doc).

    Packets name their replica in ``meta["replica"]`` (1-based)."""

    def __init__(self, n: int, live: bool = False, resume: bool = False, hold_s: float = 0.0, clock=None):
        self.n = int(n)
        self.live = live
        self.resume = resume                # a restarted stage: the stream starts where it finds it
        self.heaps: dict[int, list] = {k: [] for k in range(1, self.n + 1)}
        self.seen: set[int] = set()         # buffered seqs (duplicates are dropped)
        self.eos: dict[int, Packet] = {}
        self.last = -1                      # seq let on last
        self.dropped = 0                    # duplicates, already let on, or (live) too late
        # live, several replicas: a frame that overtook an earlier one still being estimated
        # waits for it at most hold_s (seconds) instead of making it late
        self.hold_s = float(hold_s) if live and self.n > 1 else 0.0
        self.clock = clock or time.monotonic
        self.held: list = []                # (seq, arrival time, came late, id, packet)
        self.started: set[int] = set()      # live: seqs a replica started on whose result has not come
        self._lock = threading.Lock()       # ``taking`` runs on a Zenoh callback thread
        self.reordered = 0                  # live: frames that came after a later one and still went on
        self.arrived = -1                   # live: the newest seq that arrived

    @property
    def waiting(self) -> bool:
        """Offline: frames (or the end marker) wait for an earlier one that has not come (lost on the way)."""
        return not self.live and (any(self.heaps.values()) or
                                  (len(self.eos) == self.n and not self._eos_due(False)))

    def _eos_due(self, live: bool) -> bool:
        """Every replica has ended and (offline) every frame before the end marker has gone on."""
        if len(self.eos) < self.n or any(self.heaps.values()):
            return False
        return live or self.last + 1 >= min(p.seq for p in self.eos.values())

    def push(self, p: Packet) -> list[Packet]:
        """Add one replica's packet; returns the packets now due, in order."""
        k = int(p.meta.get("replica", 1))
        if p.is_eos:
            self.eos[k] = p
            if self.held and len(self.eos) == self.n:      # live: the held frames go on before the end
                return self.due(flush=True) + self._release()
        elif p.seq <= self.last or p.seq in self.seen:
            self.dropped += 1
            return []
        elif self.live:
            if self.hold_s <= 0:
                self.last = p.seq
                return [p]
            with self._lock:
                self.started.discard(p.seq)
            late = p.seq < self.arrived            # it would have been too late without the wait
            self.arrived = max(self.arrived, p.seq)
            heapq.heappush(self.held, (p.seq, self.clock(), late, id(p), p))
            self.seen.add(p.seq)
            return self.due()
        else:
            heapq.heappush(self.heaps.setdefault(k, []), (p.seq, id(p), p))
            self.seen.add(p.seq)
        return self._release()

    def taking(self, replica: int, seq: int) -> None:
        """Live: estimate replica ``replica`` has started on frame ``seq`` (from any thread)."""
        with self._lock:
            if int(seq) > self.last:
                self.started.add(int(seq))
            if len(self.started) > 8 * self.n:          # results that never came (a replica that died)
                self.started = {s for s in self.started if s > self.last}

    def _may_come_before(self, seq: int) -> bool:
        """Live: a frame between the last one let on and ``seq`` is on its way: a replica said it
        started on it and its result has not come yet (it may be estimated still, or be in flight
        while that replica already started its next frame). A replica takes its newest frame, so
        one it did not take never comes in time."""
        with self._lock:
            return not self.started.isdisjoint(range(self.last + 1, seq))

    def due(self, flush: bool = False) -> list[Packet]:
        """Live with ``hold_s``: the held frames that may go on now, in seq order: the next in
        line, one that no earlier frame can still precede, or one held ``hold_s`` (``flush``:
        all of them); call it also when nothing arrives, so that held frames' time runs out."""
        out = []
        now = self.clock()
        while self.held:
            seq, t, late, _, p = self.held[0]
            if not flush and now - t < self.hold_s and self._may_come_before(seq):
                break
            heapq.heappop(self.held)
            self.seen.discard(seq)
            self.reordered += late
            self.last = seq
            out.append(p)
        return out

    def _release(self) -> list[Packet]:
        out = []
        while True:
            best = min(self.heaps, key=lambda k: self.heaps[k][0][0] if self.heaps[k] else float("inf"))
            if not self.heaps[best]:
                break
            seq = self.heaps[best][0][0]
            start = self.resume and self.last < 0 and all(h or k in self.eos for k, h in self.heaps.items())
            if seq != self.last + 1 and not start:
                break
            _, _, p = heapq.heappop(self.heaps[best])
            self.seen.discard(seq)
            self.last = seq
            out.append(p)
        if self._eos_due(self.live):
            out.append(self._merged_eos())
            self.eos = {}
        return out

    def _merged_eos(self) -> Packet:
        first = self.eos[min(self.eos)]
        first.meta["drops"] = _drops_of(self.eos)
        first.meta.pop("replica", None)
        return first


class PartMerge:
    """The parts of ``n`` estimate replicas that share the objects -> one packet per frame, in
    ``seq`` order (see the module doc). Packets name their replica in ``meta["replica"]``;
    ``order``: the catalogue's object names (the merged lists follow it)."""

    def __init__(self, n: int, order=(), live: bool = False, resume: bool = False, hold_s: float = 0.0, clock=None):
        self.n = int(n)
        self.rank = {name: i for i, name in enumerate(order)}
        self.live, self.resume = live, resume
        self.hold_s = float(hold_s)
        self.clock = clock or time.monotonic
        self.parts: dict[int, dict[int, Packet]] = {}    # seq -> replica -> its part
        self.first_at: dict[int, float] = {}            # seq -> when its first part came (live)
        self.eos: dict[int, Packet] = {}
        self.latest: dict[int, int] = {}               # replica -> the newest seq it sent (a part or its end)
        self.last = -1
        self.dropped = 0        # parts sent again or (live) later than their frame
        self.partial = 0        # live: frames that went on without every replica's part

    @property
    def held(self) -> bool:
        """Live: parts wait for the others of their frame (call :meth:`due` while nothing arrives)."""
        return self.live and bool(self.parts)

    @property
    def waiting(self) -> bool:
        """Offline: a part or a whole frame was lost on the way -- a replica has sent a later frame
        (or its end marker) than one it has not sent. A part that waits for a slower replica still
        at work is not lost."""
        if self.live:
            return False
        ks = range(1, self.n + 1)
        if any(self.latest.get(k, -1) > seq for seq, parts in self.parts.items() for k in ks if k not in parts):
            return True
        nxt = self.last + 1
        return nxt not in self.parts and all(self.latest.get(k, -1) > nxt for k in ks) and not self._eos_due()

    def push(self, p: Packet) -> list[Packet]:
        """Add one replica's part; returns the frames now due, in order."""
        k = int(p.meta.get("replica", 1))
        self.latest[k] = max(self.latest.get(k, -1), p.seq)
        if p.is_eos:
            self.eos[k] = p
            return self.due(flush=self.live and len(self.eos) == self.n)
        parts = self.parts.setdefault(p.seq, {}) if p.seq > self.last else None
        if parts is None or k in parts:
            self.dropped += 1
            return []
        parts[k] = p
        self.first_at.setdefault(p.seq, self.clock())
        return self.due()

    def due(self, flush: bool = False) -> list[Packet]:
        out = []
        while self.parts:
            seq = min(self.parts)
            complete = len(self.parts[seq]) == self.n
            if not complete and not flush:
                if not self.live:
                    break
                newer_done = any(len(v) == self.n for s, v in self.parts.items() if s > seq)
                if not newer_done and self.clock() - self.first_at[seq] < self.hold_s:
                    break
            start = self.resume and self.last < 0
            if not self.live and seq != self.last + 1 and not start:
                break               # offline: a frame lost on the way comes again
            parts = self.parts.pop(seq)
            self.first_at.pop(seq, None)
            self.partial += not complete
            self.last = seq
            out.append(self._joined(parts))
        if self._eos_due():
            out.append(self._merged_eos())
            self.eos = {}
        return out

    def _eos_due(self) -> bool:
        if len(self.eos) < self.n or self.parts:
            return False
        return self.live or self.last + 1 >= min(p.seq for p in self.eos.values())

    def _joined(self, parts: dict) -> Packet:
        """One frame from its parts: the first part's packet with every part's estimates and
        skipped objects (catalogue order), poor fits, and the slowest part's stage times."""
        ks = sorted(parts)
        p = parts[ks[0]]
        for key in ("estimates", "skipped"):
            p.meta[key] = in_order([e for k in ks for e in parts[k].meta.get(key, [])], self.rank)
        poor = sorted({n for k in ks for n in parts[k].meta.get("poor_fit", [])})
        if poor or "poor_fit" in p.meta:
            p.meta["poor_fit"] = poor
        for k in ks[1:]:
            for name, ms in parts[k].meta.get("stage_ms", {}).items():
                p.meta.setdefault("stage_ms", {})[name] = max(float(ms), float(p.meta["stage_ms"].get(name, 0.0)))
            for name, a in parts[k].arrays.items():     # odometry's depth and masks, the sink's colour
                p.arrays.setdefault(name, a)
        if len(ks) < self.n:
            p.meta["parts_missing"] = [k for k in range(1, self.n + 1) if k not in parts]
        p.meta.pop("replica", None)
        return p

    def _merged_eos(self) -> Packet:
        first = self.eos[min(self.eos)]
        first.meta["drops"] = _drops_of(self.eos)
        counts: dict = {}
        for q in self.eos.values():
            for name, v in (q.meta.get("estimate_counts") or {}).items():
                counts[name] = counts.get(name, 0) + int(v)
        if counts:
            first.meta["estimate_counts"] = counts
        if self.partial:
            first.meta["partial_frames"] = self.partial
        first.meta.pop("replica", None)
        return first
