"""What the Foxglove output costs: the sink's time per frame with and without the scene and
annotation topics, and the live server's time per frame (``csa6d run --foxglove``), over a
YCB-Video recording with the oracle (so the numbers are the sink's, not the network's).

    python -m benchmarks viewer [--frames 40] [--width 640 --height 480]

Targets (issue 13): the Foxglove topics <= 10 % of the sink's time per frame; the live server
<= 5 ms per frame at 640x480. Measured in one process (the sink's writing alone) and in the
Zenoh pipeline (there also the stage's whole work per packet: decoding it, ordering, writing,
acknowledging).
"""
from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks viewer")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    a = ap.parse_args(argv)
    from pipeline.config import load_config
    from pipeline.inprocess import run_inprocess
    from recordings.synth import SynthConfig
    models = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "ycbv-sample", "models")
    with tempfile.TemporaryDirectory() as d:
        rec = os.path.join(d, "in.mcap")
        from recordings.synth import generate
        from recordings.writer import RecordingWriter
        kw = {"models": models} if os.path.isdir(models) else {}
        cat, it = generate(SynthConfig(frames=a.frames, seed=20005, width=a.width, height=a.height, **kw))
        with RecordingWriter(rec, cat) as w:
            for f in it:
                w.write_frame(f)
        rows = []
        for label, sets in (("no Foxglove topics", ["sink.foxglove=false"]),
                            ("scene + annotations (default)", []),
                            ("+ live server", [f'sink.live_view="127.0.0.1:{_free_port()}"'])):
            cfg = load_config(overrides=["estimate.estimator=oracle"] + sets)
            t = time.perf_counter()
            s = run_inprocess(rec, os.path.join(d, "out.mcap"), cfg)
            rows.append((label, s["sink_write_ms"]["median_ms"], (s.get("foxglove_ms") or {}).get("median_ms"),
                         (s.get("live_view") or {}).get("median_ms"), time.perf_counter() - t, s.get("tracks"),
                         (s.get("foxglove_ms") or {}).get("median_ms", 0.0) / s["sink_write_ms"]["median_ms"]))
        from pipeline.orchestrator import run_pipeline        # the default layout: a process per stage
        z = run_pipeline(rec, os.path.join(d, "z.mcap"), load_config(overrides=["estimate.estimator=oracle"]),
                         progress=False).summary
    print(f"{a.frames} frames {a.width}x{a.height}, {len(cat.names)} catalogued objects, oracle estimates, one process\n")
    print("| output | sink ms/frame (median) | Foxglove topics ms | live server ms | run s |")
    print("|---|---|---|---|---|")
    for label, sink, fox, live, wall, *_ in rows:
        f = lambda v: f"{v:.2f}" if v is not None else "-"
        print(f"| {label} | {f(sink)} | {f(fox)} | {f(live)} | {wall:.1f} |")
    zf, zw, zp = (z.get(k, {}).get("median_ms", float("nan")) for k in ("foxglove_ms", "sink_write_ms", "sink_packet_ms"))
    print(f"| Zenoh pipeline, scene + annotations: the sink stage per packet {zp:.2f} ms (decode, order, write, "
          f"acknowledge), of it writing {zw:.2f} | {zf:.2f} | - | - |")
    base, fox = rows[0][1], rows[1][1]
    print("\nFoxglove topics (target <= 10 % of the sink's time per frame; the meshes, sent once, are in neither figure):")
    print(f"- one process: {100 * rows[1][6]:.0f} % of the sink's writing (the medians of their own time and the "
          f"sink's in the same run); the runs' medians differ by {fox - base:+.2f} ms (machine load moves that "
          f"figure between runs)")
    print(f"- the Zenoh pipeline (the default layout): {100 * zf / zp:.0f} % of the sink stage's whole work per "
          f"packet, {100 * zf / zw:.0f} % of its writing")
    return 0
