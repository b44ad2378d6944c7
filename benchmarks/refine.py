"""Tracking by refinement against per-frame estimation: ``track.mode = "refine"`` vs
``"estimate"``, in one process, on a synthetic moving-object sequence (the demo network) and,
where ../shared/data/ycbv-sample is present, its real videos 0000-0001 (the YCB model).

    python -m benchmarks refine [--frames 40] [--no-ycbv]

Columns: the estimate stage's median ms per frame, frames/s of the whole in-process run,
network / refined object estimates, ADD-S and ADD(S) AUC of estimates and tracks, jitter
(RMS, translation mm / rotation deg) of estimates and tracks.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "ycbv-sample")


def _eval(gt: str, result: str, d: str) -> dict:
    from pipeline.cli import main
    out = os.path.join(d, "ev.json")
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()):
        main(["eval", gt, result, "--no-smooth", "--json", out])
    with open(out) as fh:
        return json.load(fh)["all"]


def _row(name: str, mode: str, summary: dict, ev: dict, wall: float, frames: int) -> str:
    e, t = ev["estimates"], ev["tracks"]
    by = summary.get("estimates_by") or {}
    est_ms = summary["stage_time"]["estimate"]["median_ms"]
    return (f"| {name} | {mode} | {est_ms:.0f} | {frames / wall:.2f} | {by.get('network', '-')} / {by.get('refined', '-')} | "
            f"{e['adds_auc']:.1f} / {e['add_or_adds_auc']:.1f} | {t['adds_auc']:.1f} / {t['add_or_adds_auc']:.1f} | "
            f"{e['jitter_t_rms_mm']:.2f} / {e['jitter_r_rms_deg']:.2f} | {t['jitter_t_rms_mm']:.2f} / {t['jitter_r_rms_deg']:.2f} |")


def main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks refine")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--no-ycbv", action="store_true")
    a = ap.parse_args(argv)
    from pipeline.config import load_config
    from pipeline.inprocess import run_inprocess
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    rows = []
    with tempfile.TemporaryDirectory() as d:
        recs = []
        moving = os.path.join(d, "moving.mcap")
        cat, it = generate(SynthConfig(frames=a.frames, seed=5, width=320, height=240, motion="moving", camera="static"))
        with RecordingWriter(moving, cat) as w:
            for f in it:
                w.write_frame(f)
        recs.append(("synthetic moving (demo net)", moving, a.frames))
        if not a.no_ycbv and os.path.isdir(SAMPLE):
            from recordings.convert_ycbv import convert_ycbv
            for v in ("0000", "0001"):
                out = os.path.join(d, f"ycbv-{v}.mcap")
                recs.append((f"ycbv-sample {v} (YCB model)", out, convert_ycbv(os.path.join(SAMPLE, "data", v), out)))
        for name, rec, n in recs:
            for mode in ("estimate", "refine"):
                cfg = load_config(overrides=[f"track.mode={mode}"])
                out = os.path.join(d, f"out-{mode}.mcap")
                t = time.perf_counter()
                s = run_inprocess(rec, out, cfg)
                wall = time.perf_counter() - t
                rows.append(_row(name, mode, s, _eval(rec, out, d), wall, n))
    print("| sequence | track.mode | estimate ms/frame | frames/s | objects: network / refined | estimates ADD-S / ADD(S) "
          "| tracks ADD-S / ADD(S) | estimates jitter t mm / R deg | tracks jitter t mm / R deg |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(r)
    return 0
