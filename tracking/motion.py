"""The pose filter's constant-velocity motion models on SE(3) (:mod:`tracking.pose_filter`).

``body_twist``: ``T_k+1 = T_k Exp(xi dt)``, twist ``xi = [omega, v]`` in the object frame (a
screw motion). ``decoupled``: ``R_k+1 = R_k Exp(omega dt)``, ``p_k+1 = p_k + v dt`` with ``v`` in
the world frame (a spinning object travels in a straight line). The error state is
``[dtheta, dp, domega, dv]`` (12,), right perturbation; units rad, m, rad/s, m/s, seconds.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from .config import FilterConfig
from geometry.lie import se3_adjoint, se3_exp, se3_inv, se3_right_jacobian, so3_exp, so3_right_jacobian

__all__ = ["motion", "transition", "process_noise", "decoupled_process_noise"]


def motion(T: np.ndarray, xi: np.ndarray, dt: float, decoupled: bool) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """(pose ``dt`` seconds ahead of ``T`` (4, 4) at twist ``xi`` (6,), body increment
    E = Exp(xi dt) (``body_twist``) or None (``decoupled``))."""
    if not decoupled:
        E = se3_exp(xi * dt)
        return T @ E, E
    out = np.eye(4)
    out[:3, :3] = T[:3, :3] @ so3_exp(xi[:3] * dt)
    out[:3, 3] = T[:3, 3] + xi[3:] * dt
    return out, None


def transition(xi: np.ndarray, T_next: np.ndarray, E: Optional[np.ndarray], dt: float) -> np.ndarray:
    """Error-state transition F (12, 12) over ``dt`` about the nominal twist ``xi``, to the pose
    ``T_next`` with increment ``E`` of :func:`motion` (None: the decoupled model)."""
    F = np.eye(12)
    if E is not None:
        # J_r series to 3rd order: exact to ~|xi dt|^4 / 120, one frame of motion is << 0.1
        F[:6, :6] = se3_adjoint(se3_inv(E))
        F[:6, 6:] = se3_right_jacobian(xi * dt, order=3) * dt
        return F
    Rt = so3_exp(xi[:3] * dt).T
    F[:3, :3] = Rt
    F[3:6, 3:6] = Rt
    F[:3, 6:9] = so3_right_jacobian(xi[:3] * dt) * dt
    F[3:6, 9:] = T_next[:3, :3].T * dt
    return F


def process_noise(config: FilterConfig, dt: float) -> np.ndarray:
    """White-acceleration process noise Q (12, 12) over ``dt`` seconds, state [dth, dp, dw, dv]:
    per axis ``sigma^2 [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` (``sigma_acc_rot``, ``sigma_acc_trans``)."""
    Q = np.zeros((12, 12))
    a, b, c = dt ** 3 / 3.0, dt ** 2 / 2.0, dt
    for off, q in ((0, config.sigma_acc_rot ** 2), (3, config.sigma_acc_trans ** 2)):
        for i in range(off, off + 3):
            Q[i, i] = q * a
            Q[i, i + 6] = Q[i + 6, i] = q * b
            Q[i + 6, i + 6] = q * c
    return Q


def decoupled_process_noise(Q: np.ndarray, T_next: np.ndarray) -> np.ndarray:
    """``Q`` of :func:`process_noise` for the decoupled model: dp is body-frame, dv world-frame,
    so the position-velocity blocks are rotated by ``T_next``'s rotation (a copy)."""
    Q = Q.copy()
    Rt = T_next[:3, :3].T
    Q[3:6, 9:] = Rt * Q[3, 9]
    Q[9:, 3:6] = Q[3:6, 9:].T
    return Q
