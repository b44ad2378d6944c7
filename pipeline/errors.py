"""Exception root of the pipeline package."""

import configuration

__all__ = ["PipelineError", "ConfigError", "WireFormatError", "StageFailure"]


class PipelineError(Exception):
    """A user-facing pipeline problem (configuration, transport, a stage that failed)."""


class ConfigError(PipelineError, configuration.ConfigError):
    """A configuration key or value is wrong; the message names the key path."""


class WireFormatError(PipelineError):
    """A payload on the wire is not a valid packet of a supported version."""


class StageFailure(PipelineError):
    """A stage process died or reported an error."""
