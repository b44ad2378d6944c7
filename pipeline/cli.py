"""The ``csa6d`` command-line program: a thin layer over the library API.

Each module in :mod:`pipeline.commands` defines ``register(subparsers)`` which adds its
subcommand(s) and sets ``func`` on the parser; ``func(args) -> int`` is the exit code.
User errors (subclasses of the packages' error roots) print one line, no traceback.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys

__all__ = ["main", "build_parser"]

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    from . import commands
    parser = argparse.ArgumentParser(prog="csa6d", description="6D object pose estimation and tracking over RGB-D MCAP recordings")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if mod.name.startswith("_"):
            continue
        importlib.import_module(f"{commands.__name__}.{mod.name}").register(sub)
    return parser


def _user_error_types() -> tuple[type, ...]:
    types: list[type] = []
    for modname, attr in (("recordings.errors", "RecordingError"), ("csa6d.errors", "CSA6DError"),
                          ("tracking.errors", "TrackingError"), ("fitting.errors", "FittingError"),
                          ("evaluation.errors", "EvaluationError"),
                          ("pipeline.errors", "PipelineError")):
        try:
            types.append(getattr(importlib.import_module(modname), attr))
        except (ImportError, AttributeError):
            pass
    return tuple(types)


def main(argv: list[str] | None = None) -> int:
    from . import interrupt
    interrupt.install()            # first: a Ctrl-C during set-up is never lost (pipeline/interrupt.py)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except _user_error_types() as e:
        print(f"csa6d {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if interrupt.terminated():
            print(f"csa6d {args.command}: terminated (SIGTERM)", file=sys.stderr)
            return 143
        print(f"csa6d {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
