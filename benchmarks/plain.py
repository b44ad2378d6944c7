"""Plain bags: the same frames as a converted recording (catalogue, label masks, ground truth) and
as a camera driver records them (colour, depth, camera_info only), each run the way a user runs
it, with ``csa6d run`` (the Zenoh pipeline, default configuration):

    converted:  csa6d run CONVERTED -o A.mcap                    (segmenter auto -> the label masks)
    plain:      csa6d run PLAIN -o B.mcap --objects ycbv         (segmenter auto -> the network)

both evaluated against the converted recording's ground truth (the stamps match). Recordings: the
real videos of ../shared/data/ycbv-sample (0000, 0001; RealSense topic names, 16UC1 depth) and a
synthetic scene of the YCB-Video meshes (seed 20001, 5 objects, a Kinect-named plain bag).

    python -m benchmarks plain [--frames 20] [--no-real] [--no-synthetic] [--driver realsense] [--set K=V ...]

Columns: ADD-S / ADD(S) AUC of estimates and tracks (pooled per frame), objects missed
(ground-truth instances without a result), false objects (results of a class not in the frame,
or beyond its instances; of all reported), frames/s over the stream.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

SAMPLE = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "ycbv-sample")


def _csa6d(*args: str) -> None:
    r = subprocess.run([sys.executable, "-m", "pipeline", *args], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"csa6d {' '.join(args)} failed ({r.returncode}):\n{r.stderr[-3000:]}")


def _summary(path: str) -> dict:
    from recordings.results import read_metadata
    md = read_metadata(path, "csa6d.run")
    return json.loads(md["summary_json"]) if md else {}


def _run(rec: str, out: str, *extra: str) -> dict:
    """The run summary of ``csa6d run REC -o OUT``."""
    _csa6d("run", rec, "-o", out, "--no-progress", *extra)
    return _summary(out)


def _cells(r: dict, src: str) -> tuple:
    m = r["all"][src]
    rep = m.get("reported", 0)
    share = 100.0 * m.get("false", 0) / rep if rep else 0.0
    return (f"{m['adds_auc']:.1f} / {m['add_or_adds_auc']:.1f}", f"{m['missed']} of {m['instances']}",
            f"{m.get('false', 0)} of {rep} ({share:.1f} %)")


def main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks plain")
    ap.add_argument("--frames", type=int, default=20, help="frames per recording")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-synthetic", action="store_true")
    ap.add_argument("--driver", default="realsense", help="the real videos' plain bags (recordings.plain.DRIVERS)")
    ap.add_argument("--keep", default=None, help="keep the recordings and results in this folder")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override for every run")
    a = ap.parse_args(argv)
    from evaluation.summary import report
    from pipeline.evaluate import collect
    from recordings.plain import write_plain
    d = a.keep or tempfile.mkdtemp(prefix="bench-plain-")
    os.makedirs(d, exist_ok=True)
    sets: list[tuple[str, list[str], str]] = []      # (label, converted recordings, driver)
    models = os.path.join(SAMPLE, "models")
    if not a.no_real and os.path.isdir(SAMPLE):
        convs = []
        for v in ("0000", "0001"):
            conv = os.path.join(d, f"ycbv-{v}.mcap")
            if not os.path.exists(conv):
                _csa6d("convert", "ycbv", os.path.join(SAMPLE, "data", v), conv, "--models", models,
                       "--frames", f"1:{a.frames}")
            convs.append(conv)
        sets.append(("ycbv-sample 0000+0001 (real)", convs, a.driver))
    if not a.no_synthetic and os.path.isdir(models):
        syn = os.path.join(d, "synthetic-20001.mcap")
        if not os.path.exists(syn):
            _csa6d("synth", syn, "--models", models, "--frames", str(a.frames), "--seed", "20001", "--objects",
                   "003_cracker_box,006_mustard_bottle,010_potted_meat_can,025_mug,035_power_drill",
                   "--width", "640", "--height", "480")
        sets.append(("synthetic, YCB-Video meshes (seed 20001)", [syn], "kinect"))
    rows = []
    for label, convs, driver in sets:
        pooled = {"masks": None, "plain": None}
        fps = {"masks": [], "plain": []}
        for conv in convs:
            plain = conv.replace(".mcap", f"-plain-{driver}.mcap")
            if not os.path.exists(plain):
                write_plain(conv, plain, driver=driver)
            for kind, rec, extra in (("masks", conv, ()), ("plain", plain, ("--objects", "ycbv"))):
                out = os.path.join(d, os.path.basename(rec).replace(".mcap", "-result.mcap"))
                summary = _run(rec, out, *extra, *[x for s in a.set for x in ("--set", s)])
                fps[kind].append(summary.get("stream_fps") or float("nan"))
                data = collect(conv, out, smooth=False)
                pooled[kind] = data if pooled[kind] is None else pooled[kind].merge(data)
        for kind, what in (("masks", "converted: label masks"), ("plain", f"plain bag ({driver}), --objects ycbv")):
            r = report(pooled[kind])
            e, t = _cells(r, "estimates"), _cells(r, "tracks")
            rows.append(f"| {label} | {what} | {e[0]} | {t[0]} | {e[1]} / {t[1]} | {e[2]} / {t[2]} | "
                        f"{sum(fps[kind]) / len(fps[kind]):.2f} |")
    print_table(["recording", "run", "estimates ADD-S / ADD(S)", "tracks ADD-S / ADD(S)", "missed (estimates / tracks)",
                 "false objects (estimates / tracks)", "frames/s"], rows, d if a.keep else None)
    return 0


def print_table(header: list, rows: list, kept: str | None = None) -> None:
    """A markdown table of ``rows`` (each a finished "| ... |" line) under ``header``; where the
    recordings and results were kept, if they were."""
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    print("\n".join(rows))
    print(f"\n(recordings and results in {kept})" if kept else "")
