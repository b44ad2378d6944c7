"""The source stage's send loop (in its stage process, :class:`pipeline.runner.StageRunner`).

Offline it keeps at most ``source.max_in_flight`` (x estimate replicas) frames unacknowledged by
the sink (credits, ``ack``), keeps them to send again on ``resend`` and sends the stream from
frame 0 again on ``replay`` (a restarted track stage rebuilds its filters from it). Live it
paces the frames by their stamps (``rate``) and keeps nothing.
"""
from __future__ import annotations

import logging
import time

from .wire import encode_packet

__all__ = ["SourceLoop"]

log = logging.getLogger(__name__)


class SourceLoop:
    """The frames of ``src`` (a :class:`pipeline.stages.source.SourceStage`) sent through ``pub``
    (``eos_pub``: the end marker to every segment process), with the runner ``r``'s control
    events (start, stop, abort, resend, replay) and credits (``acked``, ``dup_acked``)."""

    def __init__(self, runner, src, pub, eos_pub):
        self.r, self.src, self.pub, self.eos_pub = runner, src, pub, eos_pub

    def _replay(self, last_sent: int, unacked: dict, max_in_flight: int) -> None:
        """Send frames 0 .. ``last_sent`` again from the file (a restarted track stage rebuilds
        its filters from them), paced by the sink's receipts of frames it already had, then the
        end marker if it was sent."""
        from .stages.source import SourceStage
        r, pub, eos_pub = self.r, self.pub, self.eos_pub
        log.warning("source: sending frames 0-%d again for the restarted track stage", last_sent)
        again = SourceStage(r.cfg, r.spec.input_path)
        for q in again.packets():
            if q.is_eos or q.seq > last_sent or r.abort.is_set() or r.stop.is_set():
                break
            with r.ack_cv:
                while q.seq - max(r.acked, r.dup_acked) > max_in_flight and not r.abort.is_set():
                    r.ack_cv.wait(0.2)
            q.meta["t_source_ns"] = time.time_ns()
            pub.send(q.seq, unacked.get(q.seq) or encode_packet(q))
        eos = [d for s, d in unacked.items() if s > last_sent]
        for d in eos:
            eos_pub.put_eos(d)

    def run(self) -> None:
        """Offline: at most ``max_in_flight`` unacknowledged frames; they are kept and sent
        again on a ``resend`` command (after a stage restart or a lost frame), and the whole
        stream so far on ``replay`` (a restarted track stage). Live: paced by the stamps."""
        r, pub, eos_pub, src = self.r, self.pub, self.eos_pub, self.src
        spec = r.spec
        r.started.wait()
        if r.abort.is_set() or r.stop.is_set():
            return
        # credits for every replica that takes its own frames
        max_in_flight = r.cfg.source.max_in_flight * (r.replicas if r.share == "frames" else 1)
        unacked: dict[int, bytes] = {}
        t0_wall = stamp0 = None
        last_sent = [-1]

        def service_resend():
            if r.replay.is_set():
                r.replay.clear()
                r.resend.clear()
                self._replay(last_sent[0], unacked, max_in_flight)
                return
            if r.resend.is_set():
                r.resend.clear()
                with r.ack_cv:
                    acked = r.acked
                for seq in sorted(unacked):
                    if seq > acked and seq > last_sent[0]:     # the end marker: to every segment process
                        pub.put_eos(unacked[seq])
                    elif seq > acked:
                        pub.send(seq, unacked[seq])

        for p in src.packets():
            if r.abort.is_set() or r.stop.is_set():
                return
            if p.is_eos:
                p.meta["t_source_ns"] = time.time_ns()
                r._report_rejections(p)
                data = encode_packet(p)
                unacked[p.seq] = data
                eos_pub.put_eos(data)
                break
            if spec.realtime:
                if stamp0 is None:
                    t0_wall, stamp0 = time.monotonic(), p.stamp_ns
                delay = t0_wall + (p.stamp_ns - stamp0) / 1e9 / spec.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            else:
                with r.ack_cv:
                    while p.seq - r.acked > max_in_flight and not r.abort.is_set():
                        r.ack_cv.wait(0.2)
                        if r.resend.is_set() or r.replay.is_set():
                            break
                service_resend()
                with r.ack_cv:
                    for seq in [k for k in unacked if k <= r.acked]:
                        del unacked[seq]
            p.meta["t_source_ns"] = time.time_ns()
            data = encode_packet(p)
            if not spec.realtime:
                unacked[p.seq] = data
            pub.send(p.seq, data)
            last_sent[0] = p.seq
        r._status("sent", frames=src.count)
        while not (r.stop.is_set() or r.abort.is_set()):
            r.stop.wait(0.2)
            if not spec.realtime:
                with r.ack_cv:
                    for seq in [k for k in unacked if k <= r.acked]:
                        del unacked[seq]
                service_resend()
