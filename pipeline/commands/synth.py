"""csa6d synth OUT.mcap [--config SYNTH.toml] [--set KEY=VALUE ...] --frames N --seed S ... [--print-config]"""
from __future__ import annotations

import json
import time

from pipeline.commands import config_arguments

# the flags that set recordings.synth.SynthConfig keys (None: not given; the file's value or the default holds)
_KEYS = ("frames", "seed", "objects", "models", "colours", "distractors", "camera", "motion", "width", "height", "fps")


def register(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic RGB-D sequence with ground truth")
    p.add_argument("out", nargs="?", help="output .mcap (required unless --print-config)")
    config_arguments(p, help="TOML of SynthConfig keys (frames, seed, camera, ...; csa6d config schema synth); "
                             "the flags below override it", print_config=True)
    p.add_argument("--frames", type=int, default=None, help="default 100")
    p.add_argument("--seed", type=int, default=None, help="default 0")
    p.add_argument("--objects", default=None, help="comma-separated object names (default: 3-6 chosen by seed; "
                                                   "with --models 3-7 of the folder's objects)")
    p.add_argument("--models", default=None, help="render the real meshes of this folder (YCB-Video layout "
                                                  "NNN_name/textured_simple.obj, or BOP models/obj_*.ply) instead of "
                                                  "the procedural objects; the catalogue holds all of its objects")
    p.add_argument("--colours", default=None, help="TOML of the known colours of the untextured objects of --models "
                                                   "(e.g. configs/colours/ycbv.toml), worn in 75%% of scenes")
    p.add_argument("--distractors", type=int, default=None,
                   help="uncatalogued clutter objects (default: none for procedural scenes, 0-3 by seed with --models)")
    p.add_argument("--camera", choices=("handheld", "orbit", "static"), default=None, help="default handheld")
    p.add_argument("--motion", choices=("static", "moving"), default=None, help="default static")
    p.add_argument("--width", type=int, default=None, help="default 640")
    p.add_argument("--height", type=int, default=None, help="default 480")
    p.add_argument("--fps", type=float, default=None, help="default 30")
    p.add_argument("--depth-encoding", choices=("32FC1", "16UC1"), default="32FC1")
    p.add_argument("--color-format", choices=("raw", "png", "jpeg"), default="raw")
    p.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    p.set_defaults(func=run)


def run(args) -> int:
    from configuration import load
    from recordings.errors import RecordingError
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    if args.objects:
        args.objects = [s.strip() for s in args.objects.split(",") if s.strip()]
    flags = [f"{k}={json.dumps(getattr(args, k))}" for k in _KEYS if getattr(args, k) is not None]
    cfg = load(SynthConfig, args.config, [*args.set, *flags])
    if args.print_config:
        print(cfg.to_toml(), end="")
        return 0
    if not args.out:
        raise RecordingError("synth needs OUT.mcap (or --print-config)")
    t = time.perf_counter()
    catalogue, frames = generate(cfg)
    with RecordingWriter(args.out, catalogue, compression=args.compression, depth_encoding=args.depth_encoding,
                         color_format=args.color_format) as w:
        w.write_metadata("csa6d.source", {"dataset": "synthetic", "seed": str(cfg.seed), "camera": cfg.camera,
                                          "motion": cfg.motion, "frames": str(cfg.frames), "fps": str(cfg.fps),
                                          **({"models": str(cfg.models)} if cfg.models else {})})
        for f in frames:
            w.write_frame(f)
    dt = time.perf_counter() - t
    print(f"wrote {w.frames_written} frames ({cfg.width}x{cfg.height}) to {args.out} in {dt:.1f} s "
          f"({w.frames_written / max(dt, 1e-9):.1f} frames/s)")
    return 0
