"""A Kinect-like structured-light depth model applied to rendered depth.

Effects, in metres: axial Gaussian noise sigma(z) = 0.0012 + 0.0019 (z - 0.4)^2;
quantisation to 1/8-pixel disparity steps of a 580 px, 7.5 cm baseline sensor (about
1.5 mm at 0.8 m); projector shadows beside foreground edges (the projector sits
``baseline`` to the camera's +x); holes at depth discontinuities and grazing surfaces; a
few random dropouts and blobs; nothing outside the working range. 0 means no measurement.
"""
from __future__ import annotations

import numpy as np

__all__ = ["kinect_depth", "depth_sigma"]

_DISP_FB = 580.0 * 0.075      # focal length (px) x baseline (m) of the disparity quantiser
_RANGE = (0.3, 4.0)           # metres


def depth_sigma(z: np.ndarray) -> np.ndarray:
    """Axial noise standard deviation (metres) at depth ``z`` (metres)."""
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def kinect_depth(z_true: np.ndarray, fx: float, rng: np.random.Generator, baseline: float = 0.075) -> np.ndarray:
    """Noisy (H, W) float32 depth from exact ``z_true`` (H, W) metres (0 = no surface);
    ``fx`` is the camera focal length in pixels (sets the projector-shadow width)."""
    z = np.asarray(z_true, np.float32)
    H, W = z.shape
    valid = z > 0
    # near-Gaussian unit noise as the (Irwin-Hall) sum of three uniforms: far cheaper than normals
    g = rng.random((3, H, W), dtype=np.float32).sum(axis=0)
    noisy = z + depth_sigma(z) * (2 * (g - np.float32(1.5)))
    disp = np.float32(8 * _DISP_FB) / np.maximum(noisy, np.float32(1e-3))
    out = np.float32(8 * _DISP_FB) / np.maximum(np.rint(disp), np.float32(1.0))

    # projector shadows: pixel j is dark when some k > j in its row has d_k - d_j > k - j (d:
    # disparity in this camera's pixels), i.e. when the suffix maximum of (d_k - k) beyond j
    # exceeds d_j - j (half a pixel of tolerance)
    zs = np.where(valid, z, np.float32(np.inf))
    a = np.float32(fx * baseline) / zs - np.arange(W, dtype=np.float32)
    suffix = np.maximum.accumulate(a[:, ::-1], axis=1)[:, ::-1]
    holes = np.zeros((H, W), bool)
    holes[:, :-1] = suffix[:, 1:] > a[:, :-1] + np.float32(0.5)
    # discontinuities and grazing angles from the exact depth
    jump = np.zeros((H, W), np.float32)
    dx, dy = np.abs(np.diff(z, axis=1)), np.abs(np.diff(z, axis=0))
    jump[:, 1:] = dx
    np.maximum(jump[:, :-1], dx, out=jump[:, :-1])
    np.maximum(jump[1:], dy, out=jump[1:])
    np.maximum(jump[:-1], dy, out=jump[:-1])
    u = rng.random((H, W), dtype=np.float32)
    holes |= (jump > np.float32(0.01) + np.float32(0.01) * z) & (u < np.float32(0.75))
    holes |= (jump * np.float32(fx) > np.float32(6.0) * z) & (u < np.float32(0.5))   # grazing
    holes |= u > np.float32(0.9985)
    for _ in range(int(rng.poisson(2.0))):
        cy, cx, r = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(0.5, 0.5 + 0.012 * W)
        y0, y1, x0, x1 = int(max(cy - r, 0)), int(min(cy + r + 1, H)), int(max(cx - r, 0)), int(min(cx + r + 1, W))
        yy, xx = np.mgrid[y0:y1, x0:x1]
        holes[y0:y1, x0:x1] |= (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    holes |= ~valid | (out < _RANGE[0]) | (out > _RANGE[1])
    out[holes] = 0.0
    return out
