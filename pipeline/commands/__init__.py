"""Subcommands of the csa6d program, one module each (see pipeline.cli)."""
