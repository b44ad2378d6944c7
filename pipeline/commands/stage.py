"""csa6d stage NAME --config FILE [--connect EP] [--listen EP] [--replica K/N] — one stage by hand."""
from __future__ import annotations

import logging

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("stage", help="run one pipeline stage in this process (for several machines)")
    p.add_argument("name", choices=("source", "segment", "estimate", "track", "sink"))
    config_arguments(p)
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/192.0.2.10:7447 (repeatable)")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--input", default="", help="input .mcap (source stage)")
    p.add_argument("--output", default="", help="output .mcap (sink stage)")
    p.add_argument("--run", default=None, help="run id (default: run.run_id of the config)")
    p.add_argument("--realtime", nargs="?", const=1.0, type=float, default=None, metavar="RATE")
    p.add_argument("--estimator", choices=("csa6d", "oracle"), default=None)
    p.add_argument("--segmenter", choices=("label", "network"), default=None)
    p.add_argument("--replica", default=None, metavar="K/N",
                   help="estimate or segment stage: be replica K of N (frames with seq %% N == K - 1); every "
                        "stage of the run needs estimate.replicas = N (and segment.replicas = N for segment "
                        "replicas; set here from N for this stage)")
    p.set_defaults(func=run)


def run(args) -> int:
    from pipeline.commands.run import overrides_from_args
    from pipeline.config import config_to_dict, load_config
    from pipeline.errors import PipelineError
    from pipeline.runner import StageRunner, StageSpec
    from pipeline.transport import parse_replica, replica_name
    args.copy_input = False
    overrides = overrides_from_args(args)
    name = args.name
    if args.replica:
        if args.name not in ("estimate", "segment"):
            raise PipelineError(f"--replica is for the estimate and segment stages, not {args.name}")
        k, n = parse_replica(args.replica)
        overrides = [*overrides, f"estimate.replicas={n}"] + ([f"segment.replicas={n}"] if args.name == "segment" else [])
        name = replica_name(k, n, args.name)
    cfg = load_config(args.config, overrides)
    if args.name == "source" and not args.input:
        raise PipelineError("stage source needs --input FILE.mcap")
    if args.name == "sink" and not args.output:
        raise PipelineError("stage sink needs --output FILE.mcap")
    d = config_to_dict(cfg)
    d.pop("base_dir", None)
    realtime = args.realtime is not None or cfg.source.realtime
    est = "oracle" if cfg.estimate.estimator == "oracle" else f"csa6d:{cfg.estimate.csa6d.checkpoint}"
    spec = StageSpec(name, d, cfg.base_dir, args.run or cfg.run.run_id, args.input, args.output,
                     listen=args.listen, connect=args.connect, realtime=realtime,
                     rate=args.realtime if args.realtime is not None else cfg.source.rate,
                     log_level=logging.getLogger().getEffectiveLevel() if logging.getLogger().level else logging.INFO,
                     extra={"standalone": True, "estimator": est})
    try:
        return StageRunner(spec).run()
    except KeyboardInterrupt:
        return 130
