"""The same stage objects called one after another in one process, no transport.

The reference for what the Zenoh pipeline must reproduce in offline mode, and the
baseline of the throughput benchmark.
"""
from __future__ import annotations

import time

from .config import PipelineConfig
from .stages.estimate import EstimateStage
from .stages.segment import SegmentStage
from .stages.sink import SinkStage
from .stages.source import SourceStage
from .stages.track import TrackStage
from .wire import decode_packet, encode_packet

__all__ = ["run_inprocess"]


def run_inprocess(input_path: str, output_path: str, cfg: PipelineConfig, serialize: bool = False,
                  progress=None) -> dict:
    """Run source -> segment -> estimate -> track -> sink sequentially; returns the run summary.

    ``serialize``: pass every packet through the wire format between stages, as on Zenoh.
    """
    t0 = time.perf_counter()
    source = SourceStage(cfg, input_path)
    cat = source.catalogue
    stages = [SegmentStage(cfg, cat), EstimateStage(cfg, cat), TrackStage(cfg, cat)]
    sink = SinkStage(cfg, output_path, cat, estimator_label=stages[1].label)
    try:
        for p in source.packets():
            p.meta["t_source_ns"] = time.time_ns()
            packets = [p]
            for st in stages:
                nxt = []
                for q in packets:
                    if serialize:
                        q = decode_packet(encode_packet(q))
                    nxt.extend(st.step(q))
                packets = nxt
            if stages[2].feedback is not None:            # refine mode: predicted poses for the next frame
                stages[1].feedback(stages[2].feedback)
                stages[2].feedback = None
            for q in packets:
                sink.step(decode_packet(encode_packet(q)) if serialize else q)
            if progress is not None and not p.is_eos:
                progress(1)
    finally:
        try:
            for st in stages:
                st.close()            # the estimate stage's verification workers
        finally:
            summary = sink.close({"wall_s": time.perf_counter() - t0, "layout": "in-process"})
    return summary
