"""csa6d run INPUT.mcap -o OUTPUT.mcap [--config FILE] [--set KEY=VALUE ...] [--print-config] ..."""
from __future__ import annotations

import os

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("run", help="run the pipeline (source, segment, estimate, track, sink) over a recording")
    p.add_argument("input", nargs="*", help="input RGB-D .mcap (several, or folders of them: a batch); "
                                            "'ros2': live camera topics over rmw_zenoh (docs/ros2.md)")
    p.add_argument("-o", "--output", help="output .mcap (a folder for a batch); required unless --print-config")
    p.add_argument("--jobs", type=int, default=1, help="batch: recordings run at the same time")
    config_arguments(p, print_config=True)
    p.add_argument("--estimator", choices=("csa6d", "oracle"), default=None)
    p.add_argument("--segmenter", choices=("auto", "label", "network"), default=None,
                   help="auto (default): the recording's label topic where it has one, else the network")
    p.add_argument("--objects", default=None, metavar="SPEC",
                   help="the objects to look for in a recording without a catalogue: a model set (ycbv, demo) or a "
                        "comma list of its objects (025_mug,006_mustard_bottle); source.objects")
    p.add_argument("--color", default=None, metavar="TOPIC", help="colour image topic (default: found by type and "
                                                                  "the drivers' names); source.color_topic")
    p.add_argument("--depth", default=None, metavar="TOPIC", help="depth image topic, registered to the colour "
                                                                  "camera; source.depth_topic")
    p.add_argument("--camera-info", default=None, metavar="TOPIC", help="the colour camera's camera_info topic; "
                                                                        "source.camera_info_topic")
    p.add_argument("--realtime", nargs="?", const=1.0, type=float, default=None, metavar="RATE",
                   help="live mode: replay at the recorded rate (or RATE x)")
    p.add_argument("--copy-input", action="store_true", help="copy the input camera topics into the output")
    p.add_argument("--foxglove", nargs="?", const="127.0.0.1:8765", default=None, metavar="HOST:PORT",
                   help="serve a live Foxglove view while it runs (default 127.0.0.1:8765; docs/viewing.md)")
    p.add_argument("--ros2", action="store_true",
                   help="also publish estimates, tracks and /tf as ROS 2 topics over rmw_zenoh (ros2.publish; docs/ros2.md)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="csa6d run ros2: end the live stream after S seconds (ros2.duration_s; default: at Ctrl-C)")
    p.add_argument("--in-process", action="store_true",
                   help="call the stages in one loop in this process (no Zenoh); for comparison and debugging")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def overrides_from_args(args) -> list[str]:
    sets = list(args.set)
    if args.estimator:
        sets.append(f"estimate.estimator={args.estimator}")
    if getattr(args, "segmenter", None):
        sets.append(f"segment.segmenter={args.segmenter}")
    for flag, key in (("objects", "source.objects"), ("color", "source.color_topic"),
                      ("depth", "source.depth_topic"), ("camera_info", "source.camera_info_topic")):
        if getattr(args, flag, None):
            sets.append(f"{key}={_toml_string(getattr(args, flag))}")
    if getattr(args, "copy_input", False):
        sets.append("sink.copy_input=true")
    if getattr(args, "ros2", False):
        sets.append("ros2.publish=true")
    if getattr(args, "duration", None) is not None:
        sets.append(f"ros2.duration_s={float(args.duration)}")
    if getattr(args, "foxglove", None):
        sets.append(f'sink.live_view="{args.foxglove}"')
    return sets


def _toml_string(v: str) -> str:
    import json
    return json.dumps(v)          # a TOML basic string (the same escapes as JSON's)


def _batch_args(args) -> list[str]:
    out = []
    if args.config:
        out += ["--config", args.config]
    for s in overrides_from_args(args):
        out += ["--set", s]
    if args.realtime is not None:
        out += ["--realtime", str(args.realtime)]
    if args.in_process:
        out.append("--in-process")
    return out


def run(args) -> int:
    from pipeline.config import load_config
    from pipeline.errors import PipelineError
    from pipeline.report import format_summary
    inputs = args.input
    if args.print_config:           # the configuration this run would use, as TOML
        from pipeline.config import DEFAULT_CONFIG
        sets = overrides_from_args(args)
        cfg = load_config(args.config, sets)
        with_sets = " with " + " ".join("--set " + o for o in sets) if sets else ""
        print(f"# csa6d run --print-config: {os.path.abspath(args.config or DEFAULT_CONFIG)}{with_sets}; relative "
              f"paths are relative to {cfg.base_dir}\n{cfg.to_toml()}", end="")
        return 0
    if not inputs or not args.output:
        raise PipelineError("run needs INPUT.mcap and -o OUTPUT (or --print-config)")
    if len(inputs) > 1 or os.path.isdir(inputs[0]):
        from pipeline.batch import expand_inputs, format_batch, run_batch
        load_config(args.config, overrides_from_args(args))          # a bad key fails once, before any run
        rows = run_batch(expand_inputs(inputs), args.output, _batch_args(args), args.jobs)
        print(format_batch(rows))
        return 1 if any(r.status == "failed" for r in rows) else 0
    args.input = inputs[0]
    cfg = load_config(args.config, overrides_from_args(args))
    if not args.in_process:
        from pipeline.orchestrator import start_stage_server
        start_stage_server(cfg)         # it imports the stages' modules during the checks below
    from pipeline.ros2.camera import ROS2_INPUT
    if args.input == ROS2_INPUT and not os.path.exists(args.input):
        return _run_ros2(args, cfg)
    if not os.path.isfile(args.input):
        raise PipelineError(f"{args.input}: no such file")
    from pipeline.outputs import check_output_path
    check_output_path(args.input, args.output)
    from pipeline.preflight import preflight
    pre = preflight(args.input, cfg)     # every refusal of the recording comes before any stage starts
    cfg = pre.cfg                        # topics pinned, segmenter resolved
    if cfg.sink.live_view:          # a port in use is refused before any stage starts
        from pipeline.live_view import check_port_free, parse_endpoint
        check_port_free(*parse_endpoint(cfg.sink.live_view))
    realtime = args.realtime is not None or cfg.source.realtime
    rate = args.realtime if args.realtime is not None else cfg.source.rate
    if args.in_process:
        if realtime:
            raise PipelineError("--in-process runs offline only")
        from pipeline import interrupt
        from pipeline.inprocess import run_inprocess
        before = interrupt.install_terminate()      # SIGTERM as Ctrl-C: the sink finalises what it has
        try:
            summary = run_inprocess(args.input, args.output, cfg)
        finally:
            interrupt.restore_terminate(before)
        print(format_summary(summary, args.output))
        print("\n".join(pre.describe()))
        return 0
    from pipeline.orchestrator import run_pipeline
    res = run_pipeline(args.input, args.output, cfg, realtime=realtime, rate=rate, progress=not args.no_progress)
    if res.summary:
        print(format_summary(res.summary, args.output))
        print("\n".join(pre.describe()))
    if res.exit_code:
        import sys
        if os.path.exists(args.output) and res.summary.get("frames") is not None and "sink_wall_s" in res.summary:
            print(f"csa6d run: {res.error or 'failed'}; output {args.output} was finalised with "
                  f"{res.summary.get('frames', 0)} frames", file=sys.stderr)
        else:
            print(f"csa6d run: {res.error or 'failed'}; no output was written", file=sys.stderr)
    return res.exit_code


def _run_ros2(args, cfg) -> int:
    """``csa6d run ros2 -o OUT.mcap --objects SET``: live camera topics of a ROS 2 graph
    (rmw_zenoh) through the pipeline in live mode, into OUT (inputs and results), until
    ``--duration`` or Ctrl-C."""
    from pipeline.errors import PipelineError
    from pipeline.orchestrator import run_pipeline
    from pipeline.preflight import preflight_ros2
    from pipeline.report import format_summary
    if args.in_process:
        raise PipelineError("csa6d run ros2 runs live, in stage processes: drop --in-process")
    from pipeline.outputs import check_output_path
    check_output_path(args.input, args.output)
    pre = preflight_ros2(cfg)
    cfg = pre.cfg
    if cfg.sink.live_view:
        from pipeline.live_view import check_port_free, parse_endpoint
        check_port_free(*parse_endpoint(cfg.sink.live_view))
    print("\n".join(pre.describe()))
    res = run_pipeline(args.input, args.output, cfg, realtime=True, rate=1.0, progress=False)
    if res.summary:
        print(format_summary(res.summary, args.output))
    if res.exit_code:
        import sys
        print(f"csa6d run ros2: {res.error or 'failed'}", file=sys.stderr)
    return res.exit_code
