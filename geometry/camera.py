"""The pinhole camera: pixels to camera-frame points and back. ``K`` (3, 3) intrinsics in pixels;
depth in metres; camera frame x right, y down, z forward."""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["pixel_points", "backproject", "project", "image_box"]


def pixel_points(depth: np.ndarray, K: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Points (N, 3) float64, metres, camera frame, of pixels (rows, cols) of an (H, W) depth
    map in metres: x = (u - cx) z / fx, y = (v - cy) z / fy with u = column, v = row."""
    K = np.asarray(K, np.float64)
    z = np.asarray(depth)[rows, cols].astype(np.float64)      # the pixels only, not the whole image
    x = (cols - K[0, 2]) * z / K[0, 0]
    y = (rows - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)


def backproject(depth_m: np.ndarray, K: np.ndarray, mask_exclude: Optional[np.ndarray] = None,
                min_range: float = 0.0, max_range: float = np.inf) -> np.ndarray:
    """Depth image (H, W) in metres -> camera-frame points (M, 3) in metres of its valid pixels.

    Pixels with non-finite or out-of-range depth (z outside [min_range, max_range], or 0) or
    with ``mask_exclude`` (H, W) True are dropped. ValueError for a depth that is not 2-D, a K
    that is not a pinhole matrix or a mask of another shape.
    """
    depth = np.asarray(depth_m)
    if depth.ndim != 2:
        raise ValueError(f"depth image: expected (H, W), got shape {depth.shape}")
    K = np.asarray(K, float)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"intrinsics: expected a 3x3 pinhole matrix, got {K.tolist()}")
    ok = np.isfinite(depth) & (depth >= min_range) & (depth <= max_range) & (depth > 0)
    if mask_exclude is not None:
        mask_exclude = np.asarray(mask_exclude, bool)
        if mask_exclude.shape != depth.shape:
            raise ValueError(f"mask has shape {mask_exclude.shape}, depth {depth.shape}")
        ok &= ~mask_exclude
    v, u = np.nonzero(ok)
    return pixel_points(depth, K, v, u)


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) (u = column, v = row) of camera-frame points (N, 3, metres, z > 0)."""
    z = np.maximum(points_cam[:, 2:3], 1e-6)
    return (points_cam[:, :2] / z) @ K[:2, :2].T + K[:2, 2]


def image_box(points_cam: np.ndarray, K: np.ndarray, shape: tuple,
              margin: float = 0.1) -> Optional[tuple[int, int, int, int]]:
    """(u0, v0, u1, v1): the pixel box (end exclusive) of the camera-frame points (N, 3, metres)
    in front of the camera, grown by ``margin`` of its size on each side and clipped to an image
    of ``shape`` (H, W); None when that leaves nothing."""
    p = np.asarray(points_cam, float)
    p = p[p[:, 2] > 1e-6]
    if len(p) == 0:
        return None
    uv = project(p, np.asarray(K, float))
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    grow = margin * (hi - lo)
    lo, hi = np.floor(lo - grow), np.ceil(hi + grow) + 1
    H, W = shape[:2]
    u0, v0 = int(max(lo[0], 0)), int(max(lo[1], 0))
    u1, v1 = int(min(hi[0], W)), int(min(hi[1], H))
    return (u0, v0, u1, v1) if u0 < u1 and v0 < v1 else None
