"""Verification scores of every estimate on plain bags against the ground truth of the same frames.

    python scripts/fit_scores.py PLAIN.mcap CONVERTED.mcap [PLAIN2.mcap CONVERTED2.mcap ...] --json OUT.json

Runs the segment and estimate stages in this process with the default configuration,
``--objects ycbv`` and ``track.mode = "estimate"`` (network and verification on every frame,
the fit gate off), and writes per estimate: recording, frame, object, whether the object is in
the frame, ADD-S (m) to its ground truth, the verification score, the network confidence and
the mask's pixels (docs/experiments/plain-recordings.md, "The fit gate").
"""
import argparse
import json

import numpy as np

from evaluation.metrics import adds
from pipeline.config import load_config
from pipeline.preflight import preflight
from pipeline.stages.estimate import EstimateStage
from pipeline.stages.segment import SegmentStage
from pipeline.stages.source import SourceStage
from recordings.reader import open_recording


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("pairs", nargs="+", help="PLAIN CONVERTED pairs")
    ap.add_argument("--json", required=True)
    ap.add_argument("--objects", default="ycbv")
    a = ap.parse_args()
    rows = []
    for plain, conv in zip(a.pairs[::2], a.pairs[1::2]):
        cfg = load_config(None, [f'source.objects="{a.objects}"', 'track.mode="estimate"', "estimate.verify.min_score=0"])
        cfg = preflight(plain, cfg).cfg
        src = SourceStage(cfg, plain)
        seg, est = SegmentStage(cfg, src.catalogue), EstimateStage(cfg, src.catalogue)
        gt = {f.stamp_ns: f.gt for f in open_recording(conv).frames()}
        for p in src.packets():
            if p.is_eos:
                break
            q = est.step(seg.step(p)[0])[0]
            truth = {o.name: o.T_cam_obj for o in gt[q.stamp_ns].objects}
            for e in q.meta["estimates"]:
                T = np.asarray(e["T"]).reshape(4, 4)
                err = adds(T, truth[e["name"]], src.catalogue.by_name(e["name"]).points) if e["name"] in truth else None
                rows.append({"rec": plain, "seq": q.seq, "name": e["name"], "present": e["name"] in truth,
                             "adds": err, "score": (e.get("verify") or {}).get("score"), "conf": e["confidence"],
                             "pixels": next((m["pixels"] for m in q.meta["masks"] if m["name"] == e["name"]), 0)})
        est.close()
    with open(a.json, "w") as f:
        json.dump(rows, f, indent=0)


if __name__ == "__main__":
    main()
