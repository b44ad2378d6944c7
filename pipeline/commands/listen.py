"""csa6d listen [RUN] — print live poses as they are published."""
from __future__ import annotations

import json
import queue
import time

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("listen", help="print live poses published on csa6d/<run>/poses/<object>")
    p.add_argument("run", nargs="?", default="default", help="run id (default: default)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="endpoint of a running pipeline or router, e.g. tcp/127.0.0.1:7447")
    config_arguments(p, help="pipeline TOML whose [zenoh] section is used (default: the shipped pipeline/config.toml)")
    p.add_argument("--count", type=int, default=0, help="exit after this many poses (0 = until Ctrl-C)")
    p.add_argument("--timeout", type=float, default=0.0, help="exit after this many seconds without a pose")
    p.add_argument("--json", action="store_true", help="print the raw JSON messages")
    p.set_defaults(func=run)


def format_pose(m: dict) -> str:
    st, p, q = m["header"]["stamp"], m["pose"]["position"], m["pose"]["orientation"]
    return (f"{st['sec']}.{st['nanosec']:09d} {m['object']:<14} track {m['track_id']:<3} {m['status']:<9} "
            f"t [{p['x']:+.4f} {p['y']:+.4f} {p['z']:+.4f}] m  q_xyzw [{q['x']:+.4f} {q['y']:+.4f} "
            f"{q['z']:+.4f} {q['w']:+.4f}]  conf {m.get('confidence', 0):.3f}")


def run(args) -> int:
    from pipeline.config import load_config
    from pipeline.transport import Keys, open_session
    cfg = load_config(args.config, args.set)
    keys = Keys(args.run)
    session = open_session(cfg.zenoh, listen=[], connect=args.connect or list(cfg.zenoh.connect))
    q: "queue.Queue[bytes]" = queue.Queue()
    sub = session.declare_subscriber(keys.poses("**"), lambda s: q.put(s.payload.to_bytes()))
    n, last = 0, time.monotonic()
    try:
        while not args.count or n < args.count:
            try:
                data = q.get(timeout=0.2)
            except queue.Empty:
                if args.timeout and time.monotonic() - last > args.timeout:
                    break
                continue
            last = time.monotonic()
            m = json.loads(data)
            print(json.dumps(m) if args.json else format_pose(m), flush=True)
            n += 1
    except KeyboardInterrupt:
        pass
    finally:
        sub.undeclare()
        session.close()
    return 0
