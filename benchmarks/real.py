"""Offline speed on real YCB-Video scenes with the shipped configuration, accuracy beside it:
`python -m benchmarks real [--frames 20] [--only TEXT] [--set K=V ...] [--keep DIR]`.

The real videos of ../shared/data/ycbv-sample (0000 and 0001: 3-4 objects, 640x480), converted
with the textured models (label masks), each run with ``csa6d run`` (the Zenoh pipeline, one
process per stage) in the default configuration and in each named alternative. Columns:
frames/s over the stream (first to last frame written; the mean of the videos), estimate-stage
median and p95 ms per frame, the objects the network
searched / refined from their tracks, and ADD-S / ADD(S) AUC of estimates and tracks pooled over
both videos, so that no speed is bought with accuracy unseen.
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile

from .plain import SAMPLE, _csa6d, _run, print_table

ALTERNATIVES = {
    "default": [],
    "refine mode's ICP by hidden-point removal": ["track.refine_visibility=hpr"],
    "one ICP stage per tracked object": ["track.refine_stages=1"],
    "every frame searched (track.mode = estimate)": ['track.mode="estimate"'],
    "2 estimate replicas (sharing the objects)": ["estimate.replicas=2"],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks real")
    ap.add_argument("--frames", type=int, default=20, help="frames per video")
    ap.add_argument("--only", default="", help="only the alternatives whose name contains this")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every run")
    ap.add_argument("--keep", default=None, help="keep the recordings and results in this folder")
    a = ap.parse_args(argv)
    if not os.path.isdir(SAMPLE):
        print(f"no {SAMPLE}: nothing to run")
        return 0
    from evaluation.summary import report
    from pipeline.evaluate import collect
    d = a.keep or tempfile.mkdtemp(prefix="bench-real-")
    os.makedirs(d, exist_ok=True)
    convs = []
    for v in ("0000", "0001"):
        conv = os.path.join(d, f"ycbv-{v}.mcap")
        if not os.path.exists(conv):
            _csa6d("convert", "ycbv", os.path.join(SAMPLE, "data", v), conv, "--models",
                   os.path.join(SAMPLE, "models"), "--frames", f"1:{a.frames}")
        convs.append(conv)
    rows = []
    for name, over in ALTERNATIVES.items():
        if a.only and a.only not in name:
            continue
        pooled, fps, est_med, est_p95, by = None, [], [], [], {"network": 0, "refined": 0}
        for conv in convs:
            out = conv.replace(".mcap", "-real-result.mcap")
            s = _run(conv, out, *[x for k in over + a.set for x in ("--set", k)])
            fps.append(s.get("stream_fps") or float("nan"))
            st = s.get("stage_time", {}).get("estimate", {})
            est_med.append(st.get("median_ms", float("nan")))
            est_p95.append(st.get("p95_ms", float("nan")))
            for k in by:
                by[k] += (s.get("estimates_by") or {}).get(k, 0)
            data = collect(conv, out, smooth=False)
            pooled = data if pooled is None else pooled.merge(data)
        r = report(pooled)["all"]
        e, t = r["estimates"], r["tracks"]
        searched = f"{by['network']} / {by['refined']}" if by["network"] or by["refined"] else "all / -"
        rows.append(f"| {name} | {statistics.mean(fps):.2f} | {statistics.median(est_med):.0f} / "
                    f"{max(est_p95):.0f} | {searched} | "
                    f"{e['adds_auc']:.1f} / {e['add_or_adds_auc']:.1f} | {t['adds_auc']:.1f} / {t['add_or_adds_auc']:.1f} |")
    print(f"ycbv-sample 0000 + 0001, {a.frames} frames each, label masks, {os.cpu_count()} CPU cores\n")
    print_table(["configuration", "frames/s", "estimate ms median / p95", "objects searched / refined",
                 "estimates ADD-S / ADD(S)", "tracks ADD-S / ADD(S)"], rows, d if a.keep else None)
    return 0
