"""Exception root of the csa6d package; the CLI turns these into one line and an exit code."""

import configuration

__all__ = ["CSA6DError", "ConfigError", "CheckpointError", "TooFewPointsError", "UnknownObjectError",
           "InputError"]


class CSA6DError(Exception):
    """A user-facing problem with a network configuration, checkpoint or input."""


class ConfigError(CSA6DError, configuration.ConfigError):
    """A model configuration has an unknown key or an invalid value (the message names it)."""


class CheckpointError(CSA6DError):
    """A checkpoint cannot be read or does not match the expected objects / configuration."""


class TooFewPointsError(CSA6DError):
    """An object has too few mask pixels with valid depth to be estimated."""


class UnknownObjectError(CSA6DError):
    """An object name is not in the model's catalogue."""


class InputError(CSA6DError):
    """An image, depth map, mask or intrinsics array has the wrong shape or type."""
