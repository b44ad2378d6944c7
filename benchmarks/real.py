"""Offline speed on real YCB-Video scenes with the shipped configuration, accuracy beside it:
`python -m benchmarks real [--frames 20] [--only TEXT] [--seeds N] [--set K=V ...] [--keep DIR]`.

The real videos of ../shared/data/ycbv-sample (0000 and 0001: 3-4 objects, 640x480), converted
with the textured models (label masks), each run with ``csa6d run`` (the Zenoh pipeline, one
process per stage) in the default configuration and in each named alternative. Columns:
frames/s over the stream (first to last frame written; the mean of the videos), estimate-stage
median and p95 ms per frame, the objects the network
searched / refined from their tracks, and ADD-S / ADD(S) AUC of estimates and tracks pooled over
both videos, so that no speed is bought with accuracy unseen. ``--seeds N``: each configuration
run with the network's point-sampling seeds 0 .. N-1 (``estimate.csa6d.seed``), a row per seed
and one with the mean: on these 40 frames the figures hinge on whether the mustard bottle of 0001
is found in its first frames, which the sampled points decide.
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
    ap.add_argument("--seeds", type=int, default=1, help="run each configuration with seeds 0 .. N-1 and their mean")
    a = ap.parse_args(argv)
    if not os.path.isdir(SAMPLE):
        print(f"no {SAMPLE}: nothing to run")
        return 0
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
        runs = []
        for seed in range(a.seeds):
            seeded = over + ([f"estimate.csa6d.seed={seed}"] if a.seeds > 1 else [])
            runs.append(_measure(convs, seeded + a.set))
            if a.seeds > 1:
                rows.append(_row(f"{name}, seed {seed}", [runs[-1]]))
        rows.append(_row(f"{name}, mean of {a.seeds} seeds" if a.seeds > 1 else name, runs))
    print(f"ycbv-sample 0000 + 0001, {a.frames} frames each, label masks, {os.cpu_count()} CPU cores\n")
    print_table(["configuration", "frames/s", "estimate ms median / p95", "objects searched / refined",
                 "estimates ADD-S / ADD(S)", "tracks ADD-S / ADD(S)"], rows, d if a.keep else None)
    return 0


def _measure(convs: list, over: list) -> dict:
    """One configuration over the videos: frames/s (mean), estimate ms median / p95, objects
    searched / refined, and the pooled AUCs of estimates and tracks."""
    from evaluation.summary import report
    from pipeline.evaluate import collect
    pooled, fps, est_med, est_p95, by = None, [], [], [], {"network": 0, "refined": 0}
    for conv in convs:
        out = conv.replace(".mcap", "-real-result.mcap")
        s = _run(conv, out, *[x for k in over for x in ("--set", k)])
        fps.append(s.get("stream_fps") or float("nan"))
        st = s.get("stage_time", {}).get("estimate", {})
        est_med.append(st.get("median_ms", float("nan")))
        est_p95.append(st.get("p95_ms", float("nan")))
        for k in by:
            by[k] += (s.get("estimates_by") or {}).get(k, 0)
        data = collect(conv, out, smooth=False)
        pooled = data if pooled is None else pooled.merge(data)
    r = report(pooled)["all"]
    return {"fps": statistics.mean(fps), "med": statistics.median(est_med), "p95": max(est_p95), "by": by,
            "e": (r["estimates"]["adds_auc"], r["estimates"]["add_or_adds_auc"]),
            "t": (r["tracks"]["adds_auc"], r["tracks"]["add_or_adds_auc"])}


def _row(name: str, runs: list) -> str:
    """A table row: the mean over ``runs`` (one or several seeds)."""
    def mean(f):
        return statistics.mean(f(r) for r in runs)
    net, ref = mean(lambda r: r["by"]["network"]), mean(lambda r: r["by"]["refined"])
    searched = f"{net:.0f} / {ref:.0f}" if net or ref else "all / -"
    return (f"| {name} | {mean(lambda r: r['fps']):.2f} | {mean(lambda r: r['med']):.0f} / {mean(lambda r: r['p95']):.0f} | "
            f"{searched} | {mean(lambda r: r['e'][0]):.1f} / {mean(lambda r: r['e'][1]):.1f} | "
            f"{mean(lambda r: r['t'][0]):.1f} / {mean(lambda r: r['t'][1]):.1f} |")
