"""Nearest neighbours between the small point sets of the verification search (camera frame,
metres): the observed points of a mask (a few hundred) against the model points visible at a
candidate pose (a few hundred), thousands of times per frame, the same observed points each time.

At these sizes a brute-force distance matrix in float32, about the queries' centroid (which
keeps the squared distances of points a metre away from the camera exact to well under a
micrometre), is three to four times faster than building and querying a KD-tree per pose; larger
sets go to scipy's cKDTree. :class:`Queries` prepares the observed points once for all poses.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["nearest", "Queries"]

BRUTE_MAX = 1 << 20     # query x point pairs up to which the distance matrix is used (4 MB of float32)


class Queries:
    """Query points (M, 3), prepared once for the nearest of many point sets."""

    def __init__(self, queries: np.ndarray):
        self.q = np.asarray(queries, float)
        self.centre = self.q.mean(axis=0) if len(self.q) else np.zeros(3)
        self.q32 = (self.q - self.centre).astype(np.float32)
        self.qq = (self.q32 * self.q32).sum(axis=1)

    def _d2(self, points: np.ndarray):
        """(M, N) squared distances less each query's own |q|^2 (its row's offset), float32."""
        p32 = (np.asarray(points, float) - self.centre).astype(np.float32)
        return (p32 * p32).sum(axis=1)[None, :] - 2.0 * (self.q32 @ p32.T)

    def _brute(self, points: np.ndarray) -> bool:
        return 0 < len(self.q) and len(self.q) * len(points) <= BRUTE_MAX

    def index(self, points: np.ndarray) -> np.ndarray:
        """(M,) index of each query's nearest of the points (N >= 1, 3)."""
        if not self._brute(points):
            return cKDTree(np.asarray(points, float)).query(self.q, k=1)[1]
        return np.argmin(self._d2(points), axis=1)

    def within(self, points: np.ndarray, upper: float) -> np.ndarray:
        """(M,) bool: whether a query has one of the points (N >= 1, 3) closer than ``upper``."""
        if not self._brute(points):
            return np.isfinite(cKDTree(np.asarray(points, float)).query(self.q, k=1, distance_upper_bound=upper)[0])
        return self._d2(points).min(axis=1) + self.qq < upper * upper

    def nearest(self, points: np.ndarray, upper: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """(distances (M,), indices (M,)) as ``cKDTree(points).query(queries, k=1,
        distance_upper_bound=upper)`` gives them: a query with none closer than ``upper`` gets
        distance inf and index N."""
        if not self._brute(points):
            return cKDTree(np.asarray(points, float)).query(self.q, k=1, distance_upper_bound=upper)
        d2 = self._d2(points)
        j = np.argmin(d2, axis=1)
        d = np.sqrt(np.maximum(d2[np.arange(len(self.q)), j] + self.qq, 0.0)).astype(np.float64)
        if np.isfinite(upper):
            far = d >= upper
            d[far] = np.inf
            j[far] = len(points)
        return d, j


def nearest(queries: np.ndarray, points: np.ndarray, upper: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """(distances (M,), indices (M,)) of each of the queries (M, 3) to its nearest of the
    points (N >= 1, 3): :meth:`Queries.nearest`."""
    return Queries(queries).nearest(points, upper)
