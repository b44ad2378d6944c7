"""Object symmetries as plain data, and the symmetry-equivalent pose closest to a reference.

An object with symmetry transforms ``S`` (each a 4x4 ``T_obj_obj'`` in the model frame, metres)
looks the same in pose ``T_x_obj`` and ``T_x_obj @ S``. A continuous symmetry is a rotation by
any angle about ``axis`` through ``offset`` (model frame, metres). Both can be combined (a can:
continuous about its axis plus a discrete flip).

This module does not import the ``recordings`` package: :meth:`ObjectSymmetry.from_dict`
takes the catalogue's JSON form (``{"kind": "discrete", "transforms": [...]}`` or
``{"kind": "continuous", "axis": [...], "offset": [...]}``) as plain data.
"""
from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Callable, Iterable, Optional

import numpy as np

from .errors import SymmetryError
from geometry.lie import se3_inv, se3_log

__all__ = ["ObjectSymmetry", "as_symmetry", "symmetry_transforms", "flip_axes", "axis_flips", "flip_transforms",
           "SymmetryTable"]

_I3, _I4 = np.eye(3), np.eye(4)


@dataclass(frozen=True)
class ObjectSymmetry:
    """Symmetry of one object class in its model frame.

    transforms: (K, 4, 4) discrete symmetry transforms T_obj_obj' (the identity may be
        included or not; it is always a candidate).
    axis: (3,) unit axis of a continuous rotational symmetry, or None.
    offset: (3,) a point on that axis, metres.
    """
    transforms: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    axis: Optional[np.ndarray] = None
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        S = np.asarray(self.transforms, float).reshape(-1, 4, 4)
        if not np.all(np.isfinite(S)) or (len(S) and not np.allclose(S[:, 3], [0, 0, 0, 1])):
            raise SymmetryError("symmetry transforms must be finite rigid 4x4 matrices")
        object.__setattr__(self, "transforms", S)
        if self.axis is not None:
            a = np.asarray(self.axis, float).reshape(3)
            n = np.linalg.norm(a)
            if not np.isfinite(n) or n < 1e-9:
                raise SymmetryError(f"continuous symmetry axis {a.tolist()} has no direction")
            object.__setattr__(self, "axis", a / n)
        object.__setattr__(self, "offset", np.asarray(self.offset, float).reshape(3))

    @staticmethod
    def none() -> "ObjectSymmetry":
        return ObjectSymmetry()

    @staticmethod
    def discrete(transforms: np.ndarray) -> "ObjectSymmetry":
        """From (K, 4, 4) symmetry transforms T_obj_obj' (metres)."""
        return ObjectSymmetry(transforms=transforms)

    @staticmethod
    def continuous(axis, offset=(0.0, 0.0, 0.0), transforms: Optional[np.ndarray] = None) -> "ObjectSymmetry":
        """Rotation about ``axis`` (3,) through ``offset`` (3,, metres), plus optional discrete flips."""
        return ObjectSymmetry(transforms=np.zeros((0, 4, 4)) if transforms is None else transforms,
                              axis=axis, offset=offset)

    @staticmethod
    def from_dict(d: dict) -> "ObjectSymmetry":
        """From the catalogue JSON form: kind none | discrete (transforms) | continuous (axis, offset)."""
        kind = d.get("kind", "none")
        if kind == "none":
            return ObjectSymmetry()
        if kind == "discrete":
            return ObjectSymmetry(transforms=np.asarray(d.get("transforms", []), float).reshape(-1, 4, 4))
        if kind == "continuous":
            return ObjectSymmetry(transforms=np.asarray(d.get("transforms", []), float).reshape(-1, 4, 4),
                                  axis=d.get("axis", (0.0, 0.0, 1.0)), offset=d.get("offset", (0.0, 0.0, 0.0)))
        raise SymmetryError(f"symmetry kind {kind!r}: expected none, discrete or continuous")

    @property
    def symmetric(self) -> bool:
        return self.axis is not None or len(self.transforms) > 0

    def candidates(self, T_x_obj: np.ndarray) -> np.ndarray:
        """Discrete candidates (K+1, 4, 4): T_x_obj @ S for the identity and every transform."""
        T = np.asarray(T_x_obj, float)
        if not len(self.transforms):
            return T[None]
        return np.concatenate([T[None], np.einsum("ij,kjl->kil", T, self.transforms)])

    def align_continuous(self, T_ref: np.ndarray, T_x_obj: np.ndarray) -> np.ndarray:
        """Rotate ``T_x_obj`` about the symmetry axis to minimise the rotation angle to ``T_ref``.

        Closed form: maximise trace(R_ref^T R R_a(phi)) = A cos(phi) + B sin(phi) + const.
        """
        if self.axis is None:
            return T_x_obj
        a = self.axis
        Ka, Ka2 = self._skew
        M = T_ref[:3, :3].T @ T_x_obj[:3, :3]
        A = float(np.trace(M) - a @ M @ a)
        B = float(np.vdot(M, Ka.T))                      # trace(M Ka)
        phi = math.atan2(B, A)
        R_a = _I3 + math.sin(phi) * Ka + (1 - math.cos(phi)) * Ka2
        S = _I4.copy()
        S[:3, :3] = R_a
        S[:3, 3] = self.offset - R_a @ self.offset
        return T_x_obj @ S

    @functools.cached_property
    def _skew(self) -> tuple:
        """hat(axis) and its square (3, 3), for :meth:`align_continuous`."""
        a = self.axis
        Ka = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
        return Ka, Ka @ Ka

    def closest(self, T_ref: np.ndarray, T_x_obj: np.ndarray, W: Optional[np.ndarray] = None) -> np.ndarray:
        """The symmetry-equivalent of ``T_x_obj`` (4, 4) closest to ``T_ref`` (4, 4).

        Distance: y^T W y with y = Log(T_ref^-1 T') (6,, [rad, m]); ``W`` (6, 6) is an inverse
        covariance (the filter passes S^-1); default weights 1 rad ~ 0.1 m.
        """
        if not self.symmetric:
            return T_x_obj
        cands = [self.align_continuous(T_ref, C) for C in self.candidates(T_x_obj)]
        if len(cands) == 1:
            return cands[0]
        # d >= lambda_min(W) |y|^2 >= lambda_min(W) angle^2: candidates in order of their angle to
        # T_ref, stopping at the first that cannot beat the best (the flipped ones, near pi,
        # would each take the logarithm's slow path)
        Rt = T_ref[:3, :3].T
        ang = [math.acos(min(1.0, max(-1.0, (float(np.trace(Rt @ C[:3, :3])) - 1.0) * 0.5))) for C in cands]
        lam = float(np.linalg.eigvalsh(W)[0]) if W is not None else 1.0
        inv_ref = se3_inv(T_ref)
        best, best_d = T_x_obj, math.inf
        for k in sorted(range(len(cands)), key=ang.__getitem__):
            if lam * ang[k] ** 2 * (1.0 - 1e-9) >= best_d:
                break
            y = se3_log(inv_ref @ cands[k])
            d = float(y @ W @ y) if W is not None else float(y[:3] @ y[:3] + 100.0 * (y[3:] @ y[3:]))
            if d < best_d:
                best, best_d = cands[k], d
        return best


def near_symmetric_flips(model_points: np.ndarray, tol_m: float) -> np.ndarray:
    """(K, 4, 4) transforms T_obj_obj' among the 24 axis flips of the model (:func:`axis_flips`)
    that map the model points onto themselves
    within ``tol_m`` (mean nearest-point distance, metres): the turns under which a box, or a
    can turned upside down, looks the same in depth. Identity excluded."""
    from scipy.spatial import cKDTree
    pts = np.asarray(model_points, float).reshape(-1, 3)
    if len(pts) > 2000:
        pts = pts[np.linspace(0, len(pts) - 1, 2000).astype(np.int64)]
    tree = cKDTree(pts)
    centre = _box_centre(pts)
    out = []
    for F in flip_transforms(pts):
        if float(tree.query(pts @ F[:3, :3].T + F[:3, 3])[0].mean()) <= tol_m:
            F = F.copy()
            F[:3, 3] = centre - F[:3, :3] @ centre        # about the shape's centre, not the centroid
            out.append(F)
    return np.asarray(out, float).reshape(-1, 4, 4)


def _box_centre(pts: np.ndarray) -> np.ndarray:
    """(3,) the centre of the points' bounding box in their :func:`flip_axes` frame (model frame, m).
    A sampled surface's centroid is off the symmetry centre of a box or a cylinder by
    millimetres (sampling density), the box's centre is not; a track aligning a measurement to
    a flip about the centroid moved it by that much (a can's measurements jumped 2-4 mm between
    its equivalents)."""
    V, _ = flip_axes(pts)
    q = pts @ V
    return V @ ((q.min(axis=0) + q.max(axis=0)) / 2)


def with_near_symmetries(sym, model_points: np.ndarray, tol_m: float) -> ObjectSymmetry:
    """``sym`` (anything :func:`as_symmetry` takes) with the near-symmetric flips of the model
    added to its discrete transforms (its continuous axis, if any, kept)."""
    base = as_symmetry(sym)
    flips = near_symmetric_flips(model_points, tol_m) if tol_m > 0 else np.zeros((0, 4, 4))
    if base.axis is not None and len(flips):      # turns about the axis: the continuous symmetry has them exactly
        flips = flips[np.einsum("kij,j->ki", flips[:, :3, :3], base.axis) @ base.axis < 0.9]
    if not len(flips):
        return base
    return ObjectSymmetry(np.concatenate([base.transforms, flips]), base.axis, base.offset)


def as_symmetry(s) -> ObjectSymmetry:
    """Accept an :class:`ObjectSymmetry`, (K, 4, 4) transforms, a dict (catalogue JSON) or None."""
    if s is None:
        return ObjectSymmetry()
    if isinstance(s, ObjectSymmetry):
        return s
    if isinstance(s, dict):
        return ObjectSymmetry.from_dict(s)
    return ObjectSymmetry.discrete(np.asarray(s, float))


def symmetry_transforms(sym: ObjectSymmetry, n_continuous: int = 36) -> np.ndarray:
    """All symmetry transforms (K, 4, 4) with the identity first
    (:func:`geometry.symmetry.symmetry_group`); a continuous symmetry is discretised into
    ``n_continuous`` rotations (times each discrete transform)."""
    from geometry.symmetry import symmetry_group
    return symmetry_group(sym.transforms, sym.axis, sym.offset, n_continuous)


def flip_axes(model_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(axes (3, 3), columns; centre (3,), model frame, m) about which the model points are
    flipped: the model frame's own axes about the centre of its bounding box where they hold the
    points in a box no larger than their principal axes do (the frames of YCB-Video, BOP and most
    meshes are aligned with the object's faces, and two near-equal principal extents, as a potted
    meat can's or a mug's, leave the principal axes of its sampled points up to 45 degrees off
    them), else the principal axes about the centroid (a model turned in its frame, as YCB-Video's
    pudding box)."""
    pts = np.asarray(model_points, float)
    centroid = pts.mean(axis=0)
    c = pts - centroid
    _, V = np.linalg.eigh(c.T @ c)
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    own = np.prod(np.ptp(pts, axis=0))
    principal = np.prod(np.ptp(c @ V, axis=0))
    if own <= principal:
        return np.eye(3), 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    return V, centroid


def axis_flips(model_points: np.ndarray) -> list[np.ndarray]:
    """The 24 proper rotations (3, 3, model frame) mapping the :func:`flip_axes` of the model
    points onto themselves (signed permutations), identity first; about the flip centre, see
    :func:`flip_transforms`."""
    return _turns_about(flip_axes(model_points)[0])


def _turns_about(V: np.ndarray) -> list[np.ndarray]:
    """The 24 proper rotations mapping the axes (columns of ``V``) onto themselves, identity first."""
    out = [np.eye(3)]
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            S = np.zeros((3, 3))
            S[np.arange(3), perm] = signs
            if np.linalg.det(S) < 0 or np.allclose(S, np.eye(3)):
                continue
            out.append(V @ S @ V.T)
    return out


def flip_transforms(model_points: np.ndarray) -> list[np.ndarray]:
    """The 23 non-identity :func:`axis_flips` as (4, 4) transforms T_obj_obj' about the
    :func:`flip_axes` centre."""
    V, c = flip_axes(model_points)
    out = []
    for R in _turns_about(V)[1:]:
        F = np.eye(4)
        F[:3, :3] = R
        F[:3, 3] = c - R @ c
        out.append(F)
    return out


class SymmetryTable(Mapping):
    """Object name -> :class:`ObjectSymmetry`, each made by ``make(name)`` (anything
    :func:`as_symmetry` takes) on first use and kept: a catalogue's near-symmetric flips cost tens
    of milliseconds per object, so only the objects that get a track pay them."""

    def __init__(self, names: Iterable[str], make: Callable[[str], object]):
        self._names = list(dict.fromkeys(names))
        self._known = set(self._names)
        self._make = make
        self._made: dict[str, ObjectSymmetry] = {}

    def __getitem__(self, name: str) -> ObjectSymmetry:
        got = self._made.get(name)
        if got is None:
            if name not in self._known:
                raise KeyError(name)
            got = self._made[name] = as_symmetry(self._make(name))
        return got

    def __iter__(self):
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)
