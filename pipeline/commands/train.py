"""csa6d train / train-seg / train-render / holdout: training and evaluation of the networks.

    csa6d train --config configs/train-demo.toml [--set optim.lr=3e-4 ...] [--resume]
    csa6d train-seg --config configs/train-seg-demo.toml [--set seg.epochs=4 ...] [--resume]
    csa6d train-render OUT_DIR --seeds 1-400 --frames 10 [--width 320 --height 240]
    csa6d holdout --checkpoint models/demo/csa6d-small.pt --seg models/demo/seg-small.pt --recording heldout.mcap

Configuration errors (unknown keys, bad values, missing paths) are reported before any work.
"""
from __future__ import annotations

from pipeline.commands import config_arguments


def register(sub) -> None:
    p = sub.add_parser("train", help="train the CSA6D pose network (and refiner) from a TOML config")
    config_arguments(p, help="training TOML (see configs/train-*.toml)", print_config=True)
    p.add_argument("--resume", action="store_true", help="continue from run.out_dir/state.pt")
    p.set_defaults(func=run_train)

    s = sub.add_parser("train-seg", help="train the semantic segmentation network from a TOML config")
    config_arguments(s, help="training TOML (see configs/train-seg-*.toml)", print_config=True)
    s.add_argument("--resume", action="store_true", help="continue from the state next to seg.out")
    s.set_defaults(func=run_train_seg)

    r = sub.add_parser("train-render", help="pre-render synthetic training scenes to MCAP shards")
    r.add_argument("out_dir")
    r.add_argument("--seeds", required=True, help="seed ranges, e.g. 1-400 or 1-10,20")
    r.add_argument("--frames", type=int, default=10, help="frames per scene")
    r.add_argument("--width", type=int, default=320)
    r.add_argument("--height", type=int, default=240)
    r.add_argument("--models", default=None, help="folder of real meshes (YCB-Video or BOP layout) to render "
                                                   "instead of the procedural objects")
    r.add_argument("--colours", default=None, help="TOML of the known colours of the untextured objects of "
                                                   "--models (e.g. configs/colours/ycbv.toml)")
    r.add_argument("--flat-clutter", type=int, default=0, metavar="N",
                   help="up to N flat slabs of clutter per scene (keyboards, books, mats; background)")
    r.set_defaults(func=run_render)

    h = sub.add_parser("holdout", help="per-frame accuracy tables of a checkpoint on a held-out recording")
    h.add_argument("--checkpoint", required=True)
    h.add_argument("--seg", default=None, help="segmentation checkpoint (adds the predicted-mask table and IoU)")
    h.add_argument("--recording", required=True, action="append", help="repeatable: the tables pool them")
    h.add_argument("--max-frames", type=int, default=0)
    h.add_argument("--refine-iterations", type=int, default=None)
    h.add_argument("--json", default=None, help="also write the results as JSON here")
    h.add_argument("--icp", action="store_true", help="also ICP-refine every estimate with the pipeline config's "
                                                     "[estimate.icp_refine] settings")
    config_arguments(h, help="pipeline config for --icp, --verify, --regions (default: the shipped pipeline/config.toml)")
    h.add_argument("--hypotheses", type=int, default=1, help="verify that many network hypotheses against the depth "
                                                             "(as estimate.csa6d.hypotheses)")
    h.add_argument("--verify", action="store_true", help="with --icp: the verification search of the config's "
                                                        "[estimate.verify] (network hypotheses + principal-axis flips)")
    h.add_argument("--regions", action="store_true", help="with --seg: the predicted masks are depth regions "
                   "classified by the network (the config's [segment.regions], as the segment stage runs it)")
    h.add_argument("--known-objects", action="store_true", help="with --seg: masks only for the objects the frame's "
                   "ground truth lists (as segment.objects; BOP's localisation of known instances)")
    h.add_argument("--group", action="append", default=[], metavar="LABEL=A,B",
                   help="also pool these objects into one row (repeatable)")
    h.set_defaults(func=run_holdout)


def _load_config(args):
    """The training config with --set overrides; None when --print-config printed it."""
    import logging
    from csa6d.training_config import TrainConfig
    cfg = TrainConfig.from_toml(args.config, args.set)
    if args.print_config:
        print(cfg.to_toml(), end="")
        return None
    logging.getLogger("csa6d").setLevel(logging.INFO)
    return cfg


def run_train(args) -> int:
    import os
    cfg = _load_config(args)
    if cfg is None:
        return 0
    from csa6d.train import train
    res = train(cfg, resume=args.resume)
    if int(os.environ.get("RANK", "0")) != 0:   # torchrun: rank 0 reports
        return 0
    print(f"trained {res.epochs_done} epochs: best validation distance {res.best_val_dis:.4f} m, "
          f"checkpoints in {res.out_dir}")
    return 0


def run_train_seg(args) -> int:
    cfg = _load_config(args)
    if cfg is None:
        return 0
    from csa6d.segmentation_train import train_segmentation
    res = train_segmentation(cfg, resume=args.resume)
    print(f"trained {res['epochs']} epochs: validation mean IoU {res['val_miou']:.3f}, checkpoint {res['checkpoint']}")
    return 0


def run_render(args) -> int:
    from csa6d.datasets.shards import render_shards
    from csa6d.training_config import TrainConfigError, parse_seeds
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as e:
        raise TrainConfigError(f"--seeds: {e}") from None
    paths = render_shards(args.out_dir, seeds, args.frames, args.width, args.height, models=args.models,
                          colours=args.colours, flat_clutter=args.flat_clutter)
    print(f"{len(paths)} shards in {args.out_dir}")
    return 0


def _groups(specs) -> dict:
    out = {}
    for g in specs:
        label, sep, names = g.partition("=")
        if not sep or not label or not names:
            raise SystemExit(f"--group {g!r}: expected LABEL=OBJECT,OBJECT,...")
        out[label] = [n.strip() for n in names.split(",") if n.strip()]
    return out


def run_holdout(args) -> int:
    from csa6d.holdout import evaluate_recording, format_holdout
    icp = verify = regions = None
    if args.icp or args.verify or args.regions:
        import dataclasses
        from pipeline.config import load_config
        cfg = load_config(args.config, args.set)
        est = cfg.estimate
        icp = est.icp_refine.to_dict() if args.icp or args.verify else None
        verify = est.verify.to_dict() if args.verify else None
        regions = dataclasses.asdict(cfg.segment.regions) if args.regions else None
    res = evaluate_recording(args.checkpoint, args.recording, seg_checkpoint=args.seg, max_frames=args.max_frames,
                             refine_iterations=args.refine_iterations, icp=icp, groups=_groups(args.group),
                             hypotheses=args.hypotheses, verify=verify,
                             regions=regions, known_objects=args.known_objects)
    print(format_holdout(res))
    if args.json:
        import json
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0
