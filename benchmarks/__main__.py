"""python -m benchmarks [NAME ...] — run benchmarks (all when no name is given), each printing a table."""
from __future__ import annotations

import importlib
import pkgutil
import sys

import benchmarks


LONG = {"soak", "faults", "refine", "plain", "real", "live", "hostile", "ros2"}      # run only when named: minutes long


def main(argv: list[str]) -> int:
    names = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if not m.name.startswith("_"))
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print("available:", ", ".join(names))
        return 0
    chosen = [a for a in argv if not a.startswith("-")][:1] or [n for n in names if n not in LONG]
    rest = argv[1:] if argv else []
    for name in chosen:
        if name not in names:
            print(f"unknown benchmark {name!r}; available: {', '.join(names)}", file=sys.stderr)
            return 2
        print(f"\n## benchmark: {name}\n", flush=True)
        rc = importlib.import_module(f"benchmarks.{name}").main(rest if argv else [])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
