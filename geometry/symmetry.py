"""Object symmetries as rigid transforms of the model frame: the group an object's symmetry
generates, identity first. A symmetry is given by discrete transforms (4, 4) and / or a
continuous axis (unit vector, model frame) through ``offset`` (metres); both the catalogue's
:class:`recordings.catalogue.Symmetry` and tracking's :class:`tracking.symmetry.ObjectSymmetry`
use this one function."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from .lie import so3_exp

__all__ = ["symmetry_group"]


def symmetry_group(transforms: Sequence = (), axis: Optional[Sequence[float]] = None,
                   offset: Sequence[float] = (0.0, 0.0, 0.0), n_continuous: int = 36) -> np.ndarray:
    """All symmetry transforms (K, 4, 4) with the identity first: the identity and the discrete
    ``transforms`` (an identity among them dropped), each times the ``n_continuous`` rotations
    2 pi k / n about ``axis`` through ``offset`` when there is an axis."""
    base = [np.eye(4)] + [T for T in (np.asarray(S, float).reshape(4, 4) for S in transforms)
                          if not np.allclose(T, np.eye(4))]
    if axis is None:
        return np.stack(base)
    a, o = np.asarray(axis, float), np.asarray(offset, float)
    a = a / np.linalg.norm(a)
    rots = []
    for k in range(n_continuous):
        R = so3_exp(a * (2 * np.pi * k / n_continuous))
        rots.append(np.block([[R, (o - R @ o)[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]))
    return np.stack([B @ Rk for B in base for Rk in rots])
