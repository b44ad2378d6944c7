"""The pose filter's measurement noise R and its adaptation per track (:mod:`tracking.pose_filter`).

R = diag(sigma_rot^2 I3, sigma_t^2 I3) * s(c)^2, ``s(c) = clamp(c_ref / c, scale_min,
scale_max)`` (``noise_model = inverse``; ``constant``: s = 1). ``adaptive``: ``inverse``'s R(c)
with its rotation and translation blocks times factors k^2 learned per track from the
innovations (covariance matching, :class:`NoiseAdaptation`). Rotation in rad, translation in m.
"""
from __future__ import annotations

import numpy as np

from .config import FilterConfig, NoiseModel

__all__ = ["measurement_variances", "measurement_noise", "NoiseAdaptation"]

_DIAG3 = np.arange(3)


def measurement_variances(config: FilterConfig, confidence: float = 1.0) -> tuple[float, float]:
    """Per-axis variances (rotation rad^2, translation m^2) of :func:`measurement_noise`."""
    if config.noise_model in (NoiseModel.INVERSE, NoiseModel.ADAPTIVE):   # adaptive: x learned factors
        s = config.noise_scale_max if confidence <= 0 else config.confidence_ref / confidence
        s = min(config.noise_scale_max, max(config.noise_scale_min, s))
    else:
        s = 1.0
    return (config.meas_sigma_rot * s) ** 2, (config.meas_sigma_t * s) ** 2


def measurement_noise(config: FilterConfig, confidence: float = 1.0) -> np.ndarray:
    """Measurement covariance R (6, 6) for [rotation (rad), translation (m)] at a confidence.

    ``inverse``: sigma = base * clamp(confidence_ref / confidence, noise_scale_min,
    noise_scale_max); a confidence <= 0 gives the maximum scale.
    """
    r2, t2 = measurement_variances(config, confidence)
    return np.diag([r2, r2, r2, t2, t2, t2])


class NoiseAdaptation:
    """One track's measurement noise: the configured R(c), times learned factors k^2 on its
    rotation and translation blocks (``adaptive``). Each accepted innovation moves k^2 towards
    ``mean(y_i^2) / mean(R(c)_ii)`` over the block's 3 axes by ``adapt_rate`` (clamped to
    [adapt_min^2, adapt_max^2]); with ``adapt_warmup`` the first ones are averaged evenly
    (weight 1/(n+1))."""

    def __init__(self, config: FilterConfig):
        self.config = config
        self.adaptive = config.noise_model == NoiseModel.ADAPTIVE
        self.k2 = np.ones(2)       # squared factors on R's [rotation, translation] blocks
        self.n = 0                 # measurements they have learned from

    def noise(self, confidence: float) -> np.ndarray:
        """R (6, 6) for a measurement at ``confidence``."""
        r2, t2 = measurement_variances(self.config, confidence)
        if self.adaptive:
            k_r, k_t = self.k2.tolist()
            r2, t2 = r2 * k_r, t2 * k_t
        R = np.zeros((6, 6))
        R[_DIAG3, _DIAG3], R[_DIAG3 + 3, _DIAG3 + 3] = r2, t2       # np.diag's matrix, without building its list
        return R

    def adapt(self, y: np.ndarray, confidence: float) -> None:
        """Move the factors towards this innovation's (6,) size relative to the confidence-scaled
        noise R(c) of the measurement."""
        c = self.config
        r = measurement_variances(c, confidence)
        for i in (0, 1):
            yb = y[3 * i:3 * i + 3]
            k2 = float(yb @ yb) / 3.0 / r[i]            # mean square over the block's 3 axes vs its variance
            k2 = min(c.adapt_max ** 2, max(c.adapt_min ** 2, k2))
            rate = max(c.adapt_rate, 1.0 / (self.n + 1)) if c.adapt_warmup else c.adapt_rate
            self.k2[i] = (1.0 - rate) * self.k2[i] + rate * k2
        self.n += 1

    @property
    def warming(self) -> bool:
        """``adapt_warmup`` still averaging the first measurements' factors evenly."""
        c = self.config
        return self.adaptive and c.adapt_warmup and self.n <= 1.0 / c.adapt_rate
