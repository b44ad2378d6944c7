"""Batched torch rotation helpers; quaternions in (w, x, y, z) order, matching
:mod:`geometry.transforms` (the numpy reference they are tested against)."""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["quat_wxyz_to_matrix", "quat_multiply_wxyz", "normalise_quat"]


def normalise_quat(q_wxyz: Tensor, eps: float = 1e-12) -> Tensor:
    """(..., 4) -> unit quaternions (..., 4)."""
    return q_wxyz / q_wxyz.norm(dim=-1, keepdim=True).clamp_min(eps)


def quat_wxyz_to_matrix(q_wxyz: Tensor) -> Tensor:
    """(..., 4) quaternions (normalised here) -> (..., 3, 3) rotation matrices."""
    q = normalise_quat(q_wxyz)
    w, x, y, z = q.unbind(-1)
    rows = [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def quat_multiply_wxyz(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product a * b of (..., 4) quaternions (rotation b first, then a)."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], dim=-1)
