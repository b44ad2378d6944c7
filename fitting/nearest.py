"""Nearest neighbours between the small point sets of the verification search (camera frame,
metres): the observed points of a mask (a few hundred) against the model points visible at a
candidate pose (a few hundred), thousands of times per frame.

At these sizes a brute-force distance matrix in float32, about the queries' centroid (which
keeps the squared distances of points a metre away from the camera exact to well under a
micrometre), is three to four times faster than building and querying a KD-tree per pose; larger
sets go to scipy's cKDTree.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest"]

BRUTE_MAX = 1 << 20     # query x point pairs up to which the distance matrix is used (4 MB of float32)


def nearest(queries: np.ndarray, points: np.ndarray, upper: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(distances (M,), indices (M,)) of each of the queries (M, 3) to its nearest of the
    points (N >= 1, 3), as ``cKDTree(points).query(queries, k=1, distance_upper_bound=upper)``
    gives them: a query with none within ``upper`` gets distance inf and index N."""
    q = np.asarray(queries, float)
    p = np.asarray(points, float)
    if len(q) * len(p) > BRUTE_MAX or len(q) == 0:
        return cKDTree(p).query(q, k=1, distance_upper_bound=upper)
    c = q.mean(axis=0)
    q32 = (q - c).astype(np.float32)
    p32 = (p - c).astype(np.float32)
    d2 = (p32 * p32).sum(axis=1)[None, :] - 2.0 * (q32 @ p32.T)
    j = np.argmin(d2, axis=1)
    d = np.sqrt(np.maximum(d2[np.arange(len(q)), j] + (q32 * q32).sum(axis=1), 0.0)).astype(np.float64)
    if np.isfinite(upper):
        far = d >= upper
        d[far] = np.inf
        j[far] = len(p)
    return d, j
