"""SO(3) and SE(3) exponential / logarithm maps and Jacobians, pure numpy.

Conventions
-----------
* Rotation vectors ``phi`` (3,) in radians; rotation matrices ``R`` (3, 3).
* Twists ``xi`` (6,) ordered ``[omega (rad), rho (m)]`` (rotation first, as the filter's
  error state ``[dtheta, dp, domega, dv]``).
* ``T`` (4, 4) homogeneous rigid transforms; ``T_a_b`` maps frame-b coordinates to frame a.
* Perturbations are on the right: ``T = T_hat @ se3_exp(delta)``, so ``delta`` lives in the
  body (object) frame.

The single-pose functions are written with scalar ``math`` and small numpy arrays because the
filter calls them per measurement; batched variants (``*_batch``) serve the metrics.
"""
from __future__ import annotations

import math

import numpy as np

from .transforms import make_T

_EYE4 = np.eye(4)
_EYE6 = np.eye(6)

__all__ = ["hat", "vee", "so3_exp", "so3_log", "so3_right_jacobian", "so3_right_jacobian_inv",
           "so3_left_jacobian", "so3_left_jacobian_inv", "se3_exp", "se3_log", "se3_inv",
           "se3_adjoint", "se3_ad", "se3_right_jacobian", "rotation_angle", "rotation_angle_batch",
           "so3_log_batch", "se3_inv_batch", "make_T", "project_to_so3"]


def hat(v: np.ndarray) -> np.ndarray:
    """(3,) -> (3, 3) skew-symmetric matrix with ``hat(a) @ b == cross(a, b)``."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """(3, 3) skew-symmetric -> (3,); inverse of :func:`hat` (uses the antisymmetric part)."""
    return 0.5 * np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]])


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) in radians -> rotation matrix (3, 3) (Rodrigues)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-8:
        a, b = 1.0 - th2 / 6.0 * (1.0 - th2 / 20.0), 0.5 - th2 / 24.0 * (1.0 - th2 / 30.0)
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    return _i_aK_bK2(phi, a, b)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> rotation vector (3,) in radians, angle in [0, pi].

    Stable near 0 (series) and near pi (axis from the symmetric part ``(R + R^T)/2``; at exactly
    pi the sign of the axis is arbitrary, both are valid logarithms).
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = np.asarray(R).tolist()   # scalars: the filter's hot path
    sx, sy, sz = (r21 - r12) * 0.5, (r02 - r20) * 0.5, (r10 - r01) * 0.5       # sin(th) * axis
    c = min(1.0, max(-1.0, (r00 + r11 + r22 - 1.0) * 0.5))
    sn = math.sqrt(sx * sx + sy * sy + sz * sz)
    th = math.atan2(sn, c)
    if th < 1e-4:
        f = 1.0 + th * th / 6.0
        return np.array([sx * f, sy * f, sz * f])
    if c > -0.99:
        f = th / sn
        return np.array([sx * f, sy * f, sz * f])
    s = np.array([sx, sy, sz])
    # near pi: R + R^T = 2 c I + 2 (1 - c) a a^T
    B = (0.5 * (R + R.T) - c * np.eye(3)) / (1.0 - c)
    i = int(np.argmax(np.diag(B)))
    a = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
    a /= np.linalg.norm(a)
    if float(a @ s) < 0.0:
        a = -a
    return th * a


def _i_aK_bK2(phi, a: float, b: float) -> np.ndarray:
    """I + a hat(phi) + b hat(phi)^2, written out (hat(phi)^2 = phi phi^T - |phi|^2 I)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    th2 = x * x + y * y + z * z
    return np.array([
        [1.0 + b * (x * x - th2), b * x * y - a * z, b * x * z + a * y],
        [b * x * y + a * z, 1.0 + b * (y * y - th2), b * y * z - a * x],
        [b * x * z - a * y, b * y * z + a * x, 1.0 + b * (z * z - th2)]])


def so3_left_jacobian(phi: np.ndarray) -> np.ndarray:
    """Left Jacobian J_l(phi) (3, 3) of SO(3); also the V matrix of the SE(3) exponential."""
    th2 = float(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if th2 < 1e-6:
        a = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
        b = 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0
    else:
        th = math.sqrt(th2)
        a, b = (1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th)
    return _i_aK_bK2(phi, a, b)


def so3_left_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_left_jacobian` (3, 3). Valid for angles below 2 pi."""
    th2 = float(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    if th2 < 1e-6:
        coef = 1.0 / 12.0 + th2 / 720.0 + th2 * th2 / 30240.0
    else:
        th = math.sqrt(th2)
        coef = (1.0 - th * math.sin(th) / (2.0 * (1.0 - math.cos(th)))) / th2
    return _i_aK_bK2(phi, -0.5, coef)


def so3_right_jacobian(phi: np.ndarray) -> np.ndarray:
    """Right Jacobian J_r(phi) = J_l(-phi) (3, 3): Exp(phi + d) ~= Exp(phi) Exp(J_r d)."""
    return so3_left_jacobian(-np.asarray(phi, float))


def so3_right_jacobian_inv(phi: np.ndarray) -> np.ndarray:
    """Inverse right Jacobian (3, 3): Log(Exp(phi) Exp(d)) ~= phi + J_r^-1 d."""
    return so3_left_jacobian_inv(-np.asarray(phi, float))


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist ``[omega (rad), rho (m)]`` (6,) -> (4, 4): R = Exp(omega), t = J_l(omega) rho."""
    w = xi[:3]
    T = _EYE4.copy()
    T[:3, :3] = so3_exp(w)
    T[:3, 3] = so3_left_jacobian(w) @ xi[3:]
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """(4, 4) -> twist ``[omega (rad), rho (m)]`` (6,); inverse of :func:`se3_exp`."""
    w = so3_log(T[:3, :3])
    out = np.empty(6)
    out[:3] = w
    out[3:] = so3_left_jacobian_inv(w) @ T[:3, 3]
    return out


def se3_inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform (4, 4) without a general matrix inverse."""
    Rt = T[:3, :3].T
    out = _EYE4.copy()
    out[:3, :3] = Rt
    out[:3, 3] = -Rt @ T[:3, 3]
    return out


def se3_adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint (6, 6) for ``[omega, rho]`` ordering: T Exp(xi) T^-1 = Exp(Ad_T xi)."""
    R = T[:3, :3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = hat(T[:3, 3]) @ R
    return A


def se3_ad(xi: np.ndarray) -> np.ndarray:
    """Small adjoint ad_xi (6, 6) for ``[omega, rho]`` ordering (Lie bracket matrix)."""
    W = hat(xi[:3])
    A = np.zeros((6, 6))
    A[:3, :3] = W
    A[3:, 3:] = W
    A[3:, :3] = hat(xi[3:])
    return A


def se3_right_jacobian(xi: np.ndarray, order: int = 6) -> np.ndarray:
    """Right Jacobian of SE(3) (6, 6), series sum_n (-ad_xi)^n / (n+1)! to ``order`` terms.

    Exp(xi + d) ~= Exp(xi) Exp(J_r(xi) d). The series is accurate to ~1e-9 for ||xi|| < 0.5,
    which covers one filter step (per-frame motion); larger arguments lose accuracy.
    """
    A = -se3_ad(xi)
    J = _EYE6.copy()
    term = _EYE6
    fact = 1.0
    for n in range(1, order + 1):
        term = term @ A
        fact *= (n + 1)
        J = J + term / fact
    return J


# --- batched helpers (metrics) ---------------------------------------------------------------

def rotation_angle(R: np.ndarray) -> float:
    """Geodesic angle (rad) of a rotation matrix (3, 3), accurate near 0 and pi."""
    return float(rotation_angle_batch(np.asarray(R)[None])[0])


def rotation_angle_batch(R: np.ndarray) -> np.ndarray:
    """Geodesic angles (N,) in radians of rotations (N, 3, 3): atan2(|sin|, cos), robust near 0."""
    R = np.asarray(R, float)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) * 0.5
    s = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                        R[..., 1, 0] - R[..., 0, 1]], -1)
    return np.arctan2(np.linalg.norm(s, axis=-1), np.clip(c, -1.0, 1.0))


def so3_log_batch(R: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) in radians of rotations (N, 3, 3)."""
    R = np.asarray(R, float)
    return np.stack([so3_log(r) for r in R]) if len(R) else np.zeros((0, 3))


def se3_inv_batch(T: np.ndarray) -> np.ndarray:
    """Inverses (N, 4, 4) of rigid transforms (N, 4, 4)."""
    T = np.asarray(T, float)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[:, :3, :3], 1, 2)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (3, 3) to a 3x3 matrix in the Frobenius sense (SVD, det +1)."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
