"""Estimate replicas: how frames are shared among N estimate processes and put back in order.

* Routing (segment stage): frame ``seq`` goes to replica ``seq % N + 1`` on its own key
  (``csa6d/<run>/masks/<k>``); the end-of-stream marker goes to every replica.
* Merging (track stage): each replica's results arrive in its own order, increasing in
  ``seq``. :class:`ReplicaMerge` releases them in global ``seq`` order: the next frame in line
  (last released + 1) at once, another (after a gap: frames lost with a stage that is being
  restarted) once every replica has something buffered, so nothing smaller can still come; duplicates and frames already released (sent again after a stage restart) are
  dropped, and one end marker, with the replicas' drop counts merged, goes out when every
  replica has sent its own (upstream stages' drop counts, the same in every copy, once; each
  replica's own). Live runs do not wait: a frame older than the newest one
  released is dropped and counted.
"""
from __future__ import annotations

import heapq
from typing import Optional

from .wire import Packet

__all__ = ["replica_of", "ReplicaMerge"]


def replica_of(seq: int, n: int) -> int:
    """The replica (1-based) that estimates frame ``seq`` of ``n`` replicas."""
    return int(seq) % int(n) + 1


class ReplicaMerge:
    """Results of ``n`` estimate replicas -> one stream in ``seq`` order (see the module doc).

    Packets name their replica in ``meta["replica"]`` (1-based)."""

    def __init__(self, n: int, live: bool = False):
        self.n = int(n)
        self.live = live
        self.heaps: dict[int, list] = {k: [] for k in range(1, self.n + 1)}
        self.seen: set[int] = set()         # buffered seqs (duplicates are dropped)
        self.eos: dict[int, Packet] = {}
        self.last = -1                      # seq released last
        self.dropped = 0                    # duplicates, already released, or (live) too late

    def push(self, p: Packet) -> list[Packet]:
        """Add one replica's packet; returns the packets now due, in order."""
        k = int(p.meta.get("replica", 1))
        if p.is_eos:
            self.eos[k] = p
        elif p.seq <= self.last or p.seq in self.seen:
            self.dropped += 1
            return []
        elif self.live:
            self.last = p.seq
            return [p]
        else:
            heapq.heappush(self.heaps.setdefault(k, []), (p.seq, id(p), p))
            self.seen.add(p.seq)
        return self._release()

    def _release(self) -> list[Packet]:
        out = []
        while True:
            best = min(self.heaps, key=lambda k: self.heaps[k][0][0] if self.heaps[k] else float("inf"))
            if not self.heaps[best]:
                break
            # the next frame in line goes at once; any other only when no replica can still send a
            # smaller one (each has something buffered or has ended)
            if self.heaps[best][0][0] != self.last + 1 and \
                    any(not h and k not in self.eos for k, h in self.heaps.items()):
                break
            seq, _, p = heapq.heappop(self.heaps[best])
            self.seen.discard(seq)
            self.last = seq
            out.append(p)
        if len(self.eos) == self.n and not any(self.heaps.values()):
            out.append(self._merged_eos())
            self.eos = {}
        return out

    def _merged_eos(self) -> Packet:
        first: Optional[Packet] = None
        drops: dict = {}
        for k in sorted(self.eos):
            p = self.eos[k]
            first = first or p
            for name, v in p.meta.get("drops", {}).items():     # upstream stages: the same in every copy
                drops[name] = max(drops.get(name, 0), int(v))
        first.meta["drops"] = drops
        first.meta.pop("replica", None)
        return first
