"""``csa6d model summary``: per-part parameter counts of a CSA6D configuration.
``csa6d model catalogue OUT_DIR (--ycbv ROOT | --bop MODELS | --procedural)``: write the object
catalogue of a model set (``models/<set>/catalogue/``: meshes with their colours, evaluation
points, diameters, symmetries) from a dataset's models.

Torch is imported only inside the command so that building the CLI stays light.
"""
from __future__ import annotations

import argparse

__all__ = ["register", "summary"]


def register(subparsers) -> None:
    parser = subparsers.add_parser("model", help="inspect the CSA6D network",
                                   description="Inspect the CSA6D pose network.")
    actions = parser.add_subparsers(dest="model_command", metavar="ACTION")
    s = actions.add_parser("summary", help="print per-part parameter counts",
                           description="Build a CSA6D network (random weights) and print the parameter count of "
                                       "each part and the total.")
    s.add_argument("--preset", choices=("paper", "small"), default="paper", help="base configuration (default paper)")
    s.add_argument("--config", metavar="TOML", help="read the [model] table of a TOML file instead of a preset")
    s.add_argument("--objects", type=int, metavar="N", help="number of objects (paper preset: 21)")
    s.add_argument("--refiner", action=argparse.BooleanOptionalAction, default=None,
                   help="include the refiner (default: as the preset, i.e. no)")
    s.add_argument("--no-attention", action="store_true", help="switch off both attention blocks")
    s.add_argument("--no-channel", action="store_true", help="switch off the channel attention block")
    s.add_argument("--no-spatial", action="store_true", help="switch off the spatial attention block")
    s.add_argument("--points", type=int, metavar="N", help="observed points per object")
    s.set_defaults(func=summary)
    c = actions.add_parser("catalogue", help="write a model set's object catalogue folder from a dataset's models",
                           description="Write OUT_DIR/objects.json, OUT_DIR/models/<name>.ply (mesh, metres, vertex "
                                       "colours from the texture) and OUT_DIR/points/<name>.ply (evaluation points): "
                                       "what `csa6d run --objects` gives a recording without a catalogue.")
    c.add_argument("out_dir")
    src = c.add_mutually_exclusive_group(required=True)
    src.add_argument("--ycbv", metavar="ROOT", help="YCB-Video root (classes.txt, models/<name>/points.xyz and "
                                                   "textured_simple.obj)")
    src.add_argument("--bop", metavar="MODELS", help="BOP models folder (models_info.json, obj_*.ply)")
    src.add_argument("--procedural", action="store_true", help="the six procedural demo objects")
    c.add_argument("--symmetry", choices=("posecnn", "bop"), default="posecnn", help="YCB-Video: which objects are "
                                                                                     "symmetric (as convert ycbv)")
    c.set_defaults(func=catalogue)
    parser.set_defaults(func=lambda args: (parser.print_help(), 2)[1])


def _config(args):
    import dataclasses
    from csa6d.config import ModelConfig
    base = ModelConfig.from_toml(args.config) if args.config else ModelConfig.preset(args.preset)
    overrides = {}
    if args.objects is not None:
        overrides["n_objects"] = args.objects
    if args.points is not None:
        overrides["n_points"] = args.points
    if args.refiner is not None:
        overrides["refiner"] = args.refiner
    if args.no_attention or args.no_channel:
        overrides["channel_attention"] = False
    if args.no_attention or args.no_spatial:
        overrides["spatial_attention"] = False
    return dataclasses.replace(base, **overrides)


def summary(args) -> int:
    cfg = _config(args)
    from csa6d.network import build_model
    from csa6d.summary import format_parameter_table, parameter_table
    model = build_model(cfg)
    attention = "+".join(n for n, on in (("channel", cfg.channel_attention), ("spatial", cfg.spatial_attention)) if on)
    print(f"CSA6D {args.config or args.preset}: {cfg.n_objects} objects, {cfg.n_points} points, "
          f"attention {attention or 'off'}, refiner {'on' if cfg.refiner else 'off'}, "
          f"backbone width {cfg.backbone_width} norm {cfg.backbone_norm}, fusion {cfg.fusion_dim}")
    print(format_parameter_table(parameter_table(model)))
    return 0


def catalogue(args) -> int:
    if args.ycbv:
        from recordings.convert_ycbv import ycbv_catalogue
        names = {o.name for o in ycbv_catalogue(args.ycbv, symmetry=args.symmetry)}
        cat = ycbv_catalogue(args.ycbv, symmetry=args.symmetry, meshes_for=names)
    elif args.bop:
        from recordings.convert_bop import bop_catalogue
        cat = bop_catalogue(args.bop)
    else:
        from recordings.synth.objects import procedural_catalogue
        cat = procedural_catalogue()
    cat.write_folder(args.out_dir)
    meshes = sum(o.mesh_vertices is not None for o in cat)
    print(f"{len(cat)} objects ({meshes} with meshes) in {args.out_dir}")
    return 0
