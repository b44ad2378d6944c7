"""csa6d convert ycbv|bop|plain ..."""
from __future__ import annotations

import time


def register(sub) -> None:
    p = sub.add_parser("convert", help="convert a dataset (YCB-Video, BOP) into an RGB-D MCAP recording")
    s = p.add_subparsers(dest="dataset", metavar="DATASET", required=True)
    y = s.add_parser("ycbv", help="one YCB-Video video folder (official layout)")
    y.add_argument("video_dir", help="e.g. YCB_Video_Dataset/data/0048")
    y.add_argument("out", help="output .mcap")
    y.add_argument("--models", default=None, help="models folder (default: DATASET_ROOT/models)")
    y.add_argument("--frames", default=None, metavar="FIRST:LAST", help="frame numbers, inclusive")
    y.add_argument("--symmetry", choices=("posecnn", "bop"), default="posecnn",
                   help="which objects count as symmetric for ADD(S)")
    y.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    y.set_defaults(func=run_ycbv)
    b = s.add_parser("bop", help="one BOP scene folder")
    b.add_argument("scene_dir")
    b.add_argument("out")
    b.add_argument("--models", required=True, help="models folder with models_info.json")
    b.add_argument("--compression", choices=("lz4", "zstd", "none"), default="lz4")
    b.set_defaults(func=run_bop)
    from recordings.plain import COLOR_CHOICES, DEPTH_CHOICES, DRIVERS
    q = s.add_parser("plain", help="a recording re-recorded as a camera driver writes it: colour, depth, "
                                   "camera_info only (no catalogue, labels, ground truth)")
    q.add_argument("input", help="an RGB-D .mcap (e.g. from convert ycbv or synth)")
    q.add_argument("out", help="output .mcap")
    q.add_argument("--driver", choices=tuple(DRIVERS), default="realsense", help="topic names, frame ids and "
                                                                                 "default encodings of this driver")
    q.add_argument("--color-encoding", choices=COLOR_CHOICES, default=None, help="default: the driver's")
    q.add_argument("--depth-encoding", choices=DEPTH_CHOICES, default=None, help="default: the driver's")
    q.add_argument("--decoys", action="store_true", help="also the driver's other image topics (unregistered "
                                                         "depth at its own size, infrared), as `ros2 bag record -a`")
    q.add_argument("--compression", choices=("lz4", "zstd", "none"), default="zstd")
    q.set_defaults(func=run_plain)


def run_ycbv(args) -> int:
    from recordings.convert_ycbv import convert_ycbv
    t = time.perf_counter()
    n = convert_ycbv(args.video_dir, args.out, args.models, args.frames, args.symmetry, args.compression)
    print(f"wrote {n} frames to {args.out} in {time.perf_counter() - t:.1f} s")
    return 0


def run_bop(args) -> int:
    from recordings.convert_bop import convert_bop
    t = time.perf_counter()
    n = convert_bop(args.scene_dir, args.out, args.models, args.compression)
    print(f"wrote {n} frames to {args.out} in {time.perf_counter() - t:.1f} s")
    return 0


def run_plain(args) -> int:
    from recordings.plain import write_plain
    t = time.perf_counter()
    n = write_plain(args.input, args.out, args.driver, args.color_encoding, args.depth_encoding, args.decoys,
                    args.compression)
    print(f"wrote {n} frames to {args.out} in {time.perf_counter() - t:.1f} s")
    return 0
