"""Subcommands of the csa6d program, one module each (see pipeline.cli)."""


def config_arguments(p, help: str = "pipeline TOML (default: the shipped pipeline/config.toml)",
                     print_config: bool = False) -> None:
    """The configuration options every command that reads a config has: --config FILE, --set
    KEY=VALUE (repeatable; checked like the file) and, where asked, --print-config."""
    p.add_argument("--config", default=None, help=help)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config key with a TOML value, checked like the file (repeatable)")
    if print_config:
        p.add_argument("--print-config", action="store_true", help="print the resolved configuration as TOML and exit")
