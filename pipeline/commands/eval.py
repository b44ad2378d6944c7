"""csa6d eval GT.mcap RESULT.mcap | csa6d eval GT... RESULT_DIR | csa6d eval ycbv DATASET_ROOT --videos 0048-0059

With several recordings (files and folders of ``*.mcap``) and a folder of results, each
recording ``X.mcap`` is evaluated against ``RESULT_DIR/X.mcap`` (the names ``csa6d run A B -o
RESULT_DIR`` writes), one row per recording, and the report pools them all."""
from __future__ import annotations

import json
import os
import re
import sys
import tempfile

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("eval", help="accuracy and temporal stability of a result against ground truth "
                                    "(or: csa6d eval ycbv DATASET_ROOT ...)")
    p.add_argument("paths", nargs="+", metavar="PATH",
                   help="GT.mcap RESULT.mcap; or recordings (files, folders) then the folder of their results; "
                        "or the word ycbv then the YCB-Video dataset root")
    p.add_argument("--json", default=None, metavar="OUT.json")
    p.add_argument("--plots", default=None, metavar="DIR")
    p.add_argument("--symmetry", choices=("posecnn", "bop"), default="posecnn")
    p.add_argument("--no-smooth", action="store_true", help="skip the offline RTS-smoothed trajectory")
    # ycbv mode
    p.add_argument("--videos", default="0048-0059", help="ycbv: a range A-B and/or a comma list")
    p.add_argument("--keyframes", default=None, help="ycbv: keyframe.txt (lines NNNN/NNNNNN) to evaluate on")
    p.add_argument("--checkpoint", default=None, help="ycbv: CSA6D checkpoint (estimate.csa6d.checkpoint)")
    p.add_argument("--segmenter", choices=("label", "network"), default=None)
    p.add_argument("--estimator", choices=("csa6d", "oracle"), default=None)
    config_arguments(p, help="ycbv: pipeline TOML (default: the shipped pipeline/config.toml)")
    p.add_argument("--out", default=None, metavar="DIR", help="ycbv: keep per-video recordings, results and reports here")
    p.add_argument("--frames", default=None, metavar="FIRST:LAST", help="ycbv: frame numbers of each video")
    p.add_argument("--in-process", action="store_true", help="ycbv: run the stages in one process")
    p.set_defaults(func=run)


def _video_list(spec: str) -> list[str]:
    out = []
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d{1,4})-(\d{1,4})", part)
        if m:
            out += [f"{v:04d}" for v in range(int(m.group(1)), int(m.group(2)) + 1)]
        elif part:
            out.append(f"{int(part):04d}")
    return out


def _emit(args, data, rep, title: str) -> None:
    from evaluation.format import format_report, json_report
    print(f"## {title}\n")
    print(format_report(rep))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(json_report(rep), f, indent=2)
        print(f"\nwrote {args.json}")
    if args.plots:
        from pipeline.plots import write_plots
        files = write_plots(data, rep, args.plots)
        print(f"wrote {len(files)} plots to {args.plots}")


def run(args) -> int:
    from pipeline.errors import PipelineError
    from evaluation.summary import report
    from pipeline.evaluate import collect
    if len(args.paths) < 2:
        raise PipelineError("csa6d eval: expected GT.mcap RESULT.mcap, recordings then a results folder, "
                            "or ycbv DATASET_ROOT")
    if args.paths[0] == "ycbv":
        if len(args.paths) != 2:
            raise PipelineError(f"csa6d eval ycbv: expected one dataset root, got {' '.join(args.paths[1:])}")
        args.result = args.paths[1]
        return run_ycbv(args)
    *gts, result = args.paths
    if len(gts) == 1 and not os.path.isdir(gts[0]) and not os.path.isdir(result):
        data = collect(gts[0], result, args.symmetry, smooth=not args.no_smooth)
        _emit(args, data, report(data), f"{os.path.basename(result)} against {os.path.basename(gts[0])}")
        return 0
    return run_set(args, gts, result)


def run_set(args, gts: list[str], result_dir: str) -> int:
    """Every recording against its result in ``result_dir``, one row each, the report pooled."""
    from pipeline.batch import expand_inputs
    from pipeline.errors import PipelineError
    from evaluation.summary import report
    from pipeline.evaluate import collect
    if not os.path.isdir(result_dir):
        raise PipelineError(f"{result_dir}: with several recordings the last path must be the folder of their results")
    pooled, missing = None, []
    print("| recording | instances | estimates ADD-S / ADD(S) | tracks ADD-S / ADD(S) | missed (estimates / tracks) "
          "| false (estimates / tracks) |")
    print("|---|---|---|---|---|---|")
    recordings = expand_inputs(gts)
    for gt in recordings:
        res = os.path.join(result_dir, os.path.basename(gt))
        if not os.path.isfile(res):
            missing.append(res)
            print(f"| {os.path.basename(gt)} | no result: {res} does not exist | | | | |")
            continue
        data = collect(gt, res, args.symmetry, smooth=not args.no_smooth)
        a = report(data)["all"]
        e, t = a["estimates"], a["tracks"]
        print(f"| {os.path.basename(gt)} | {e['instances']} | {e['adds_auc']:.1f} / {e['add_or_adds_auc']:.1f} | "
              f"{t['adds_auc']:.1f} / {t['add_or_adds_auc']:.1f} | {e['missed']} / {t['missed']} "
              f"| {e['false']} / {t['false']} |", flush=True)
        pooled = data if pooled is None else pooled.merge(data)
    print()
    if pooled is None:
        raise PipelineError(f"none of the recordings has a result in {result_dir}")
    _emit(args, pooled, report(pooled), f"{len(recordings) - len(missing)} recordings against their results in {result_dir}, pooled")
    if missing:
        print(f"csa6d eval: {len(missing)} recording(s) without a result: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


def run_ycbv(args) -> int:
    from pipeline.commands.run import overrides_from_args
    from pipeline.config import load_config
    from pipeline.errors import PipelineError
    from evaluation.format import format_report
    from evaluation.summary import report
    from pipeline.evaluate import collect
    from recordings.convert_ycbv import YCBV_BASE_STAMP_NS, YCBV_FPS, convert_ycbv
    root = args.result
    if not os.path.isfile(os.path.join(root, "classes.txt")):
        raise PipelineError(f"{root}: not a YCB-Video dataset root (no classes.txt)")
    args.copy_input = False
    sets = overrides_from_args(args)
    if args.checkpoint:
        sets.append(f'estimate.csa6d.checkpoint="{os.path.abspath(args.checkpoint)}"')
    cfg = load_config(args.config, sets)
    keyframes = None
    if args.keyframes:
        keyframes = {}
        for line in open(args.keyframes):
            m = re.fullmatch(r"\s*(\d{4})/(\d{6})\s*", line)
            if m:
                keyframes.setdefault(m.group(1), set()).add(
                    YCBV_BASE_STAMP_NS + int(round((int(m.group(2)) - 1) * 1e9 / YCBV_FPS)))
    out_dir = args.out or tempfile.mkdtemp(prefix="csa6d-ycbv-")
    os.makedirs(out_dir, exist_ok=True)
    pooled = None
    for video in _video_list(args.videos):
        vdir = os.path.join(root, "data", video)
        if not os.path.isdir(vdir):
            print(f"csa6d eval ycbv: skipping video {video}: {vdir} does not exist", file=sys.stderr)
            continue
        rec = os.path.join(out_dir, f"{video}.mcap")
        res = os.path.join(out_dir, f"{video}-result.mcap")
        convert_ycbv(vdir, rec, frames=args.frames, symmetry=args.symmetry)
        if args.in_process:
            from pipeline.inprocess import run_inprocess
            run_inprocess(rec, res, cfg)
        else:
            from pipeline.orchestrator import run_pipeline
            r = run_pipeline(rec, res, cfg, progress=False)
            if r.exit_code:
                raise PipelineError(f"video {video}: pipeline failed: {r.error}")
        kf = None if keyframes is None else keyframes.get(video, set())
        data = collect(rec, res, args.symmetry, kf, smooth=not args.no_smooth)
        print(f"## video {video}\n\n{format_report(report(data))}\n", flush=True)
        pooled = data if pooled is None else pooled.merge(data)
        if not args.out:
            for f in (rec, res):
                os.remove(f)
    if pooled is None:
        raise PipelineError(f"no video of {args.videos} found under {root}/data")
    _emit(args, pooled, report(pooled), f"YCB-Video {args.videos}, pooled")
    return 0
