"""Exception root of the evaluation package; the CLI catches :class:`EvaluationError` by name."""
from __future__ import annotations

__all__ = ["EvaluationError", "MetricError"]


class EvaluationError(Exception):
    """Root of the evaluation package's errors."""


class MetricError(EvaluationError, ValueError):
    """A metric got inputs it cannot score (shapes, stamps), named in the message."""
