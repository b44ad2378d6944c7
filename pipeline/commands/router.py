"""csa6d router --listen ENDPOINT — a Zenoh router for stages on several machines."""
from __future__ import annotations

import time

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("router", help="run a zenoh router (stages in client or peer mode connect to it)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="e.g. tcp/0.0.0.0:7447 to serve other machines (default tcp/127.0.0.1:7447)")
    config_arguments(p, help="pipeline TOML whose [zenoh] config_file is applied")
    p.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0 = until Ctrl-C)")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.config import load_config
    from pipeline.transport import open_session
    cfg = load_config(args.config, args.set)
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    session = open_session(cfg.zenoh, listen=listen, connect=[], mode="router")
    print(f"csa6d router listening on {', '.join(listen)} (Ctrl-C to stop)", flush=True)
    t0 = time.monotonic()
    try:
        while not args.seconds or time.monotonic() - t0 < args.seconds:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    return 0
