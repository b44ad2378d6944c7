"""Recover an object's symmetry from its model points.

Dataset files say *that* an object counts as symmetric (YCB-Video's PoseCNN list) but
not about which axes in its model frame. The candidates here are the rotations about the
principal axes through the centroid: a full revolution sampled every 30° (continuous) and
the 180° turns (discrete). A candidate is kept when every rotated point lies within
``tol`` of the original point set (mean nearest-neighbour distance).
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .catalogue import Symmetry
from geometry.transforms import axis_angle_to_matrix

__all__ = ["fit_symmetry", "symmetry_residual"]


def symmetry_residual(points: np.ndarray, T: np.ndarray, tree: cKDTree | None = None) -> float:
    """Mean distance (metres) from the points moved by 4x4 ``T`` to the nearest original point."""
    tree = tree or cKDTree(points)
    moved = points @ T[:3, :3].T + T[:3, 3]
    return float(tree.query(moved)[0].mean())


def fit_symmetry(points: np.ndarray, tol: float | None = None) -> Symmetry:
    """Best symmetry description of an (N, 3) point set (metres, model frame).

    ``tol`` defaults to 2.5 times the mean nearest-neighbour spacing of the points (at least
    6 mm), since a rotated sample of a surface cannot land closer than its spacing.
    """
    pts = np.asarray(points, float)
    c = pts.mean(axis=0)
    _, _, Vt = np.linalg.svd(pts - c, full_matrices=False)
    tree = cKDTree(pts)
    if tol is None:
        spacing = float(tree.query(pts, k=2)[0][:, 1].mean())
        tol = max(0.006, 2.5 * spacing)

    def T_about(axis, angle):
        R = axis_angle_to_matrix(axis, angle)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ c
        return T

    for axis in Vt:
        if all(symmetry_residual(pts, T_about(axis, a), tree) < tol for a in np.deg2rad([30, 90, 150, 210])):
            return Symmetry("continuous", axis=tuple(map(float, axis)), offset=tuple(map(float, c)))
    found = [T_about(axis, np.pi) for axis in Vt if symmetry_residual(pts, T_about(axis, np.pi), tree) < tol]
    if found:
        return Symmetry("discrete", tuple(tuple(map(tuple, T)) for T in found))
    return Symmetry("none")
