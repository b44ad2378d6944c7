"""Exception root of the tracking package; the CLI catches :class:`TrackingError` by name.

Messages carry the values involved so one line is enough to act on.
"""

import configuration

__all__ = ["TrackingError", "ConfigError", "DetectionError", "StampError", "SymmetryError",
           "OdometryError"]


class TrackingError(Exception):
    """A user-facing problem in tracking, odometry, refinement or stability evaluation."""


class ConfigError(TrackingError, configuration.ConfigError):
    """A tracking configuration has an unknown key or an invalid value (message names the key path)."""


class DetectionError(TrackingError):
    """A detection is malformed (shape, non-rigid matrix, non-finite values, bad confidence)."""


class StampError(TrackingError):
    """Time stamps go backwards or are not integer nanoseconds."""


class SymmetryError(TrackingError):
    """A symmetry description is malformed."""


class OdometryError(TrackingError):
    """Camera odometry cannot produce a pose (too few points, missing given pose, bad input)."""


