"""csa6d synth OUT.mcap --frames N --seed S ..."""
from __future__ import annotations

import time


def register(sub) -> None:
    p = sub.add_parser("synth", help="render a synthetic RGB-D sequence with ground truth")
    p.add_argument("out", help="output .mcap")
    p.add_argument("--frames", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--objects", default=None, help="comma-separated object names (default: 3-6 chosen by seed; "
                                                   "with --models 3-7 of the folder's objects)")
    p.add_argument("--models", default=None, help="render the real meshes of this folder (YCB-Video layout "
                                                  "NNN_name/textured_simple.obj, or BOP models/obj_*.ply) instead of "
                                                  "the procedural objects; the catalogue holds all of its objects")
    p.add_argument("--distractors", type=int, default=None,
                   help="uncatalogued clutter objects (default: none for procedural scenes, 0-3 by seed with --models)")
    p.add_argument("--camera", choices=("handheld", "orbit", "static"), default="handheld")
    p.add_argument("--motion", choices=("static", "moving"), default="static")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--depth-encoding", choices=("32FC1", "16UC1"), default="32FC1")
    p.add_argument("--color-format", choices=("raw", "png", "jpeg"), default="raw")
    p.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    p.set_defaults(func=run)


def run(args) -> int:
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    objects = tuple(s.strip() for s in args.objects.split(",") if s.strip()) if args.objects else None
    cfg = SynthConfig(frames=args.frames, seed=args.seed, objects=objects, camera=args.camera,
                      motion=args.motion, width=args.width, height=args.height, fps=args.fps, models=args.models,
                      distractors=args.distractors)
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
