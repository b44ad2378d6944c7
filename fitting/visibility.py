"""Which model points the camera sees at a pose: camera frame, metres, viewpoint at the origin.

* :func:`zbuffer_visible`: the points projected onto image cells a few point spacings wide;
  a point within ``depth_slack`` of its cell's nearest is visible. One pass of numpy, no hull.
* :func:`hidden_point_removal`: Katz, Tal & Basri 2007 (spherical flip about the camera centre
  with radius ``max|p| * 10**exponent``; points on the convex hull of the flipped cloud and the
  centre are visible). A convex hull per pose: 4-6 ms for 2000 points.

Both serve to register and score against the side of a model facing the camera: registering
against all its points pulls a pose towards the unseen back (a ~4 mm bias, field notes).
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["point_spacing", "zbuffer_visible", "zbuffer_visible_many", "hidden_point_removal"]

_MAX_CELLS = 4_000_000      # zbuffer_visible_many: cells of the common grid of all copies at most (32 MB)


def _median(x: np.ndarray, axis: Optional[int] = None):
    """np.median of finite ``x`` (flattened, or along ``axis``), the same values: the middle
    element(s) by a partial sort, without np.median's wrapping (a tenth of its time at the few
    hundred points the verification search takes medians of, thousands of times per frame)."""
    x = np.asarray(x)
    if axis is None:
        x, axis = x.ravel(), 0
    n = x.shape[axis]
    if n == 0:
        return np.median(x, axis=axis)          # NaN, as np.median gives
    k = n // 2
    part = np.partition(x, k if n % 2 else (k - 1, k), axis=axis)
    return part.take(k, axis) if n % 2 else (part.take(k - 1, axis) + part.take(k, axis)) / 2.0


def point_spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance (m) of a point set (N, 3): the ``spacing`` of
    :func:`zbuffer_visible`."""
    from scipy.spatial import cKDTree
    pts = np.asarray(points, float)
    d, _ = cKDTree(pts).query(pts, k=2)
    return float(_median(d[:, 1]))


def zbuffer_visible(p_cam: np.ndarray, spacing: float, depth_slack: float, K: Optional[np.ndarray] = None,
                    cell_spacings: float = 2.0, neighbour_slack: Optional[float] = None) -> np.ndarray:
    """Bool (N,): camera-frame points (N, 3) not hidden by other points of the set. The points
    are binned by image cells ``cell_spacings`` x ``spacing`` (the points' nearest-neighbour
    distance, m) wide at their median depth; a point within ``depth_slack`` (m) of its cell's
    nearest counts as visible. With ``K`` (3, 3) the cells are pixels of that camera (at least
    one), without it the same in normalised image coordinates. A sparse sampling leaves cells
    that hold only points of the back: with ``neighbour_slack`` (m) a point must also be within
    that of the nearest in its cell's 3 x 3 neighbourhood (what registration wants; scoring
    counts such points as unseen anyway). Points at z <= 1 mm are not visible."""
    p = np.asarray(p_cam, float)
    return zbuffer_visible_many(p.reshape(1, -1, 3), spacing, depth_slack, K, cell_spacings, neighbour_slack)[0]


def zbuffer_visible_many(p_cam: np.ndarray, spacing: float, depth_slack: float, K: Optional[np.ndarray] = None,
                         cell_spacings: float = 2.0, neighbour_slack: Optional[float] = None) -> np.ndarray:
    """Bool (C, N): :func:`zbuffer_visible` of each of C posed copies (C, N, 3) of a point set
    (camera frame, m), each binned on its own cells (at its own median depth), in one pass: the
    same values as C calls (the verification scores all candidate poses of an object at once)."""
    p = np.asarray(p_cam, float)
    C = p.shape[0]
    z = p[..., 2]
    ok = z > 1e-3
    every = bool(ok.all())                  # the usual case: no masking by ok
    if not every and not ok.any():
        return ok
    if every:
        zmed = _median(z, axis=1)
    else:
        zmed = np.array([_median(z[c][ok[c]]) if ok[c].any() else 1.0 for c in range(C)])
    zs = z if every else np.where(ok, z, 1.0)
    if K is not None:
        cell = np.maximum(1.0, cell_spacings * K[0, 0] * spacing / zmed)[:, None]
        u = np.floor((K[0, 0] * p[..., 0] / zs + K[0, 2]) / cell).astype(np.int64)
        v = np.floor((K[1, 1] * p[..., 1] / zs + K[1, 2]) / cell).astype(np.int64)
    else:
        cell = (cell_spacings * spacing / zmed)[:, None]
        u = np.floor(p[..., 0] / zs / cell).astype(np.int64)
        v = np.floor(p[..., 1] / zs / cell).astype(np.int64)
    if every:
        u -= u.min(axis=1, keepdims=True)
        v -= v.min(axis=1, keepdims=True)
    else:                                   # each copy's cells from its own first (those of copies with none: 0)
        big = np.iinfo(np.int64).max
        umin, vmin = np.where(ok, u, big).min(axis=1, keepdims=True), np.where(ok, v, big).min(axis=1, keepdims=True)
        umin[umin == big] = 0
        vmin[vmin == big] = 0
        u, v = np.where(ok, u - umin, 0), np.where(ok, v - vmin, 0)
    width = int(u.max()) + 1                # cells of one copy: (v, u) on a grid of the widest
    height = int(v.max()) + 1
    if C > 1 and C * height * width > _MAX_CELLS:   # copies far apart in extent: one at a time
        return np.stack([zbuffer_visible_many(p[c:c + 1], spacing, depth_slack, K, cell_spacings, neighbour_slack)[0]
                         for c in range(C)])
    key = (np.arange(C)[:, None] * height + v) * width + u
    zmin = np.full(C * height * width, np.inf)
    np.minimum.at(zmin, key[ok] if not every else key.ravel(), z[ok] if not every else z.ravel())
    seen = z <= zmin[key] + depth_slack
    if neighbour_slack is not None:
        from scipy.ndimage import minimum_filter
        near = minimum_filter(zmin.reshape(C, height, width), size=(1, 3, 3), mode="constant", cval=np.inf).ravel()
        seen &= z <= near[key] + neighbour_slack
    return seen if every else seen & ok


def hidden_point_removal(p_cam: np.ndarray, exponent: float = 2.5) -> np.ndarray:
    """Indices (V,) of the camera-frame points (N, 3) visible from the origin by hidden-point
    removal (module docstring); all of them when the hull is degenerate."""
    from scipy.spatial import ConvexHull, QhullError
    p = np.asarray(p_cam, float).reshape(-1, 3)
    n = np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    R = float(n.max()) * 10.0 ** exponent
    flipped = p + 2.0 * (R - n) * p / n
    try:
        hull = ConvexHull(np.vstack([flipped, np.zeros((1, 3))]))
    except QhullError:
        return np.arange(len(p))
    v = hull.vertices
    return np.sort(v[v < len(p)])
