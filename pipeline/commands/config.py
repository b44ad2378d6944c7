"""csa6d config schema [NAME]: the JSON schema of a configuration, for editors.

taplo / Even Better TOML complete and check a TOML file whose first line is
``#:schema ./docs/config.schema.json`` (the pipeline schema, committed; the others:
``csa6d config schema train > train.schema.json``).
"""
from __future__ import annotations

SCHEMAS = {"pipeline": ("pipeline.config", "PipelineConfig"), "train": ("csa6d.training_config", "TrainConfig"),
           "train-seg": ("csa6d.training_config", "TrainConfig"), "synth": ("recordings.synth.config", "SynthConfig"),
           "model": ("csa6d.config", "ModelConfig")}


def register(sub) -> None:
    p = sub.add_parser("config", help="configuration tools (the JSON schema of a config)")
    actions = p.add_subparsers(dest="config_command", metavar="ACTION")
    s = actions.add_parser("schema", help="print the JSON schema of a configuration (editors complete and check "
                                          "the TOML with it)")
    s.add_argument("name", nargs="?", default="pipeline", choices=SCHEMAS,
                   help="pipeline (config.toml, default), train / train-seg (configs/train-*.toml), synth, model")
    s.set_defaults(func=lambda args: print(schema_text(args.name)) or 0)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def schema_text(name: str = "pipeline") -> str:
    """The schema as indented JSON (docs/config.schema.json is ``schema_text("pipeline")``)."""
    import importlib
    import json
    from configuration import schema
    module, cls = SCHEMAS[name]
    return json.dumps(schema(getattr(importlib.import_module(module), cls)), indent=2)
