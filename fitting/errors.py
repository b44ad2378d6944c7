"""Exception root of the fitting package; the CLI catches :class:`FittingError` by name."""
from __future__ import annotations

import configuration

__all__ = ["FittingError", "ConfigError", "RefineError"]


class FittingError(Exception):
    """Root of the fitting package's errors."""


class ConfigError(FittingError, configuration.ConfigError):
    """A fitting configuration key or value is wrong (the message names the key path)."""


class RefineError(FittingError):
    """ICP refinement cannot run (e.g. too few model points)."""
