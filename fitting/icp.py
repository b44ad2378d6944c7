"""Robust point-to-plane ICP of observed points against an object's visible model points.

The alternative to kiss-icp's point-to-point registration in :func:`fitting.refine.refine_pose`
(``RefineConfig.icp = "plane"``). Point-to-plane converges in a few Gauss-Newton steps where
point-to-point needs tens from a pose a centimetre off (a tracked object's prediction); a
small point-to-point term (``point_weight``) keeps the directions a plane leaves free (a box
seen face-on) where they were. The robust weights are kiss-icp's Geman-McClure kernel,
``w = kernel**2 / (kernel + r**2)**2``.

Frames: observed points in the camera frame, model points and normals in the object frame,
metres; the pose solved for is ``T_obj_cam`` (camera points into the object frame), updated on
the left by ``exp(xi)``, ``xi = (omega, v)``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from geometry.lie import so3_exp

__all__ = ["point_normals", "align_point_to_plane"]


def point_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals (P, 3) of a surface's sample points (P, 3): the direction of least spread of
    each point's ``k`` nearest neighbours (their covariance's smallest eigenvector). Sign
    arbitrary (point-to-plane residuals do not depend on it)."""
    pts = np.asarray(points, float).reshape(-1, 3)
    k = int(min(k, len(pts)))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx] - pts[idx].mean(axis=1, keepdims=True)            # (P, k, 3)
    cov = np.einsum("pki,pkj->pij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]


def _exp(xi: np.ndarray) -> np.ndarray:
    """SE(3) element of a small step xi = (omega, v) (first-order translation: the steps are mm)."""
    T = np.eye(4)
    T[:3, :3] = so3_exp(xi[:3])
    T[:3, 3] = xi[3:]
    return T


def align_point_to_plane(observed_cam: np.ndarray, model: np.ndarray, normals: np.ndarray, T_obj_cam: np.ndarray,
                         max_correspondence: float, kernel: float, max_iterations: int = 15,
                         criterion: float = 1e-5, point_weight: float = 0.1,
                         tree: "cKDTree | None" = None) -> np.ndarray:
    """T_obj_cam (4, 4) registering the observed points (M, 3, camera frame) onto the model
    points (V, 3, object frame) with their ``normals`` (V, 3), from the initial ``T_obj_cam``.
    Correspondences: each observed point's nearest model point within ``max_correspondence``
    (m); stops when a step's norm falls below ``criterion`` or after ``max_iterations``.
    ``tree``: a cKDTree of ``model`` when the caller has one."""
    obs = np.asarray(observed_cam, float).reshape(-1, 3)
    T = np.array(T_obj_cam, float)
    if tree is None:
        tree = cKDTree(model)
    k2 = kernel * kernel
    pw = float(point_weight)
    for _ in range(max_iterations):
        x = obs @ T[:3, :3].T + T[:3, 3]
        d, j = tree.query(x, k=1, distance_upper_bound=max_correspondence)
        ok = np.isfinite(d)
        if ok.sum() < 6:
            break
        x, q, n = x[ok], model[j[ok]], normals[j[ok]]
        e = x - q                                             # (C, 3) point-to-point residuals
        r = np.einsum("ij,ij->i", e, n)                       # point-to-plane
        w = k2 / (kernel + r * r) ** 2
        Jp = np.hstack([np.cross(x, n), n])                   # (C, 6): d r / d xi
        H = (Jp * w[:, None]).T @ Jp
        g = (Jp * w[:, None]).T @ r
        if pw > 0:
            # point-to-point rows: d e / d xi = [-[x]x, I]; weighted by the same kernel of |e|
            wp = pw * k2 / (kernel + np.einsum("ij,ij->i", e, e)) ** 2
            sx = np.sum(wp)
            mx = (wp[:, None] * x).sum(0)
            xx = np.einsum("i,ij,ik->jk", wp, x, x)
            # H_pp = sum w [ -[x]x^T -[x]x , -[x]x^T ; -[x]x , I ]  with [x]x^T [x]x = |x|^2 I - x x^T
            Hrr = (np.trace(xx) * np.eye(3) - xx)
            Mx = np.array([[0, -mx[2], mx[1]], [mx[2], 0, -mx[0]], [-mx[1], mx[0], 0]])
            Hp = np.zeros((6, 6))
            Hp[:3, :3] = Hrr
            Hp[:3, 3:] = Mx
            Hp[3:, :3] = Mx.T
            Hp[3:, 3:] = sx * np.eye(3)
            we = wp[:, None] * e
            gp = np.concatenate([np.cross(x, we).sum(0), we.sum(0)])
            H = H + Hp
            g = g + gp
        try:
            xi = -np.linalg.solve(H + 1e-9 * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        T = _exp(xi) @ T
        if np.linalg.norm(xi) < criterion:
            break
    return T
