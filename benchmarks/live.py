"""Live replay with the shipped configuration: `python -m benchmarks live [--repeats R] [--only TEXT] [--set K=V]`.

The demo recording (120 frames at 30 Hz, 3 objects, 320x240, label masks, the demo network;
synthesised as ``make demo`` does when demo/demo.mcap is missing) replayed with ``csa6d run
--realtime`` (Zenoh, one process per stage) in the default configuration and in each named
alternative, one after the other, ``--repeats`` times each. Columns: frames the sink wrote;
frames with a pose (a track) and frames with a measurement of this frame (an estimate, from
the network or refined from the track's prediction); estimate-stage median and p95 ms;
end-to-end latency (source publish to sink receive) median and p95 ms; frames written later
than ``sink.late_ms`` after the source sent them; seconds until every
stage was ready; tracks' ADD-S AUC over all 120 frames (a frame without a pose counts as
missing), so that no speed is bought with accuracy unseen.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import tempfile

DEMO = os.path.join(os.path.dirname(__file__), "..", "demo", "demo.mcap")

ALTERNATIVES = {
    "default": [],
    "search inline (the stream waits for it)": ["estimate.live_search=inline"],
    "two ICP stages per tracked object (as offline)": ["track.live_refine_stages=2"],
    "full ICP per tracked object (500 points, 30 iterations, as offline)": [
        "track.live_refine_max_observed=0", "track.live_refine_iterations=0"],
    "default on 2 estimate replicas (sharing the objects)": ["estimate.replicas=2"],
    "network alone, 2 replicas (docs/zenoh.md)": [
        'track.mode="estimate"', "estimate.csa6d.hypotheses=1", "estimate.verify.enabled=false",
        "estimate.icp_refine.enabled=false", "estimate.replicas=2"],
}


def demo_recording(path: str = DEMO) -> str:
    """The demo recording, synthesised as scripts/demo.sh does when it is missing."""
    if not os.path.exists(path):
        from recordings.synth import SynthConfig, generate
        from recordings.writer import RecordingWriter
        os.makedirs(os.path.dirname(path), exist_ok=True)
        cat, it = generate(SynthConfig(frames=120, seed=1000, width=320, height=240, camera="handheld"))
        with RecordingWriter(path, cat) as w:
            for f in it:
                w.write_frame(f)
    return path


def frames_with(result: str, topic: str) -> int:
    """Messages of a Detection3DArray topic of a result file with at least one detection."""
    from recordings.results import read_detections
    return sum(1 for _, dets in read_detections(result, topic) if dets)


def tracks_adds(gt: str, result: str, d: str) -> float:
    from pipeline.cli import main
    out = os.path.join(d, "ev.json")
    with contextlib.redirect_stdout(io.StringIO()):
        main(["eval", gt, result, "--no-smooth", "--json", out])
    with open(out) as fh:
        return float(json.load(fh)["all"]["tracks"]["adds_auc"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks live")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--only", default="", help="only the alternatives whose name contains this")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every run")
    a = ap.parse_args(argv)
    from pipeline.config import load_config
    from pipeline.orchestrator import run_pipeline, stop_stage_server
    from recordings import topics as T
    rec = demo_recording()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for _ in range(a.repeats):
            for name, over in ALTERNATIVES.items():
                if a.only and a.only not in name:
                    continue
                cfg = load_config(overrides=over + a.set)
                out = os.path.join(d, "live.mcap")
                stop_stage_server()          # "ready s": each run starts as a fresh command does
                s = run_pipeline(rec, out, cfg, realtime=True, progress=False).summary
                est = s["stage_time"].get("estimate", {})
                lat = s.get("latency", {})
                rows.append((name, s["frames"], s.get("expected_frames") or 0, frames_with(out, T.TRACKS),
                             frames_with(out, T.ESTIMATES), est.get("median_ms", float("nan")),
                             est.get("p95_ms", float("nan")), lat.get("median_ms", float("nan")),
                             lat.get("p95_ms", float("nan")), s.get("start_s", float("nan")), tracks_adds(rec, out, d),
                             s.get("frames_late", 0), s.get("late_ms", 0.0)))
    print(f"recording: {rec} (replayed at its 30 Hz), {os.cpu_count()} CPU cores\n")
    print("| configuration | frames written | frames posed (tracks) | frames measured (estimates) | estimate ms median / p95 "
          "| latency ms median / p95 | late (written over sink.late_ms) | ready s | tracks ADD-S |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} of {r[2]} | {r[3]} | {r[4]} | {r[5]:.0f} / {r[6]:.0f} | {r[7]:.0f} / {r[8]:.0f} | "
              f"{r[11]} (over {r[12]:.0f} ms) | {r[9]:.1f} | {r[10]:.1f} |")
    return 0
