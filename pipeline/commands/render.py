"""csa6d render RESULT.mcap --input IN.mcap -o overlay.mp4 [--frames A:B] [--png DIR] [--layout side|estimates|tracks]"""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("render", help="overlay video of a result: projected mesh outlines and axes of the "
                                      "estimates and tracks on the colour frames")
    p.add_argument("result", help="output of csa6d run")
    p.add_argument("--input", required=True, help="the recording the result was computed from (any readable MCAP)")
    p.add_argument("-o", "--output", default=None, help="MP4 to write")
    p.add_argument("--png", default=None, metavar="DIR", help="also (or only) write one PNG per frame here")
    p.add_argument("--frames", default=None, metavar="A:B", help="frame indices, inclusive (0-based)")
    p.add_argument("--layout", choices=("side", "estimates", "tracks"), default="side",
                   help="estimates and tracks side by side (default), or one of them")
    p.add_argument("--fps", type=float, default=None, help="video rate (default: the recording's)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def _range(s):
    from pipeline.errors import PipelineError
    if not s:
        return None
    a, sep, b = s.partition(":")
    try:
        return int(a or 0), int(b) if b else 1 << 40
    except ValueError:
        raise PipelineError(f"--frames {s!r}: expected FIRST:LAST frame indices") from None


def run(args) -> int:
    from pipeline.errors import PipelineError
    from pipeline.overlay import render_overlay
    if not args.output and not args.png:
        raise PipelineError("render: give -o OUT.mp4 and/or --png DIR")
    try:
        n = render_overlay(args.result, args.input, args.output, args.png, _range(args.frames), args.layout,
                           args.fps, progress=not args.no_progress)
    except (ValueError, OSError) as e:
        raise PipelineError(str(e)) from None
    print(f"wrote {n} frames" + (f" to {args.output}" if args.output else "") + (f", PNGs in {args.png}" if args.png else ""))
    return 0
