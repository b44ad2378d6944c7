"""The procedural object set: six YCB-like objects with meshes, textures and symmetries.

Model frames: metres, z up, origin near the object's centre (on the symmetry axis for the
can and the bowl). Everything here is deterministic and independent of any scene seed.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Optional, Sequence

import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from ..catalogue import Catalogue, ObjectInfo, Symmetry
from .config import SynthConfigError
from .primitives import ROT_Z_TO_X, Part, box_parts, lathe, merge_parts, tube
from .textures import (ALBEDO, BLOCK_SIZE, BOWL_HEIGHT, BOWL_RADIUS, BOX_SIZE, CAN_HEIGHT, CAN_RADIUS,
                       MUG_HEIGHT, MUG_RADIUS, AlbedoFn)

__all__ = ["OBJECT_NAMES", "ObjectModel", "object_model", "procedural_catalogue", "N_POINTS"]

OBJECT_NAMES: tuple[str, ...] = ("box", "can", "mug", "bowl", "block", "drill")
N_POINTS = 2000


@dataclass(frozen=True)
class ObjectModel:
    """Everything the renderer and the scene builder need about one class (model frame,
    metres). ``footprint``: (P, 2) convex hull of the mesh projected on the xy plane,
    counter-clockwise; ``z_min``: lowest mesh z (the object rests on z = z_min). Mesh models
    (``recordings.synth.meshes``) may carry a UV texture and stable resting rotations."""
    index: int
    name: str
    vertices: np.ndarray        # (V, 3)
    normals: np.ndarray         # (V, 3) unit vertex normals
    faces: np.ndarray           # (F, 3) int64
    face_material: np.ndarray   # (F,) int64
    albedo: AlbedoFn
    symmetry: Symmetry
    points: np.ndarray          # (N_POINTS, 3) evaluation points on the surface
    colors: np.ndarray          # (V, 3) uint8 unlit vertex albedo
    diameter: float
    footprint: np.ndarray
    z_min: float
    uv: Optional[np.ndarray] = None          # (V, 2) texture coordinates (OBJ convention) of ``texture``
    texture: Optional[np.ndarray] = None     # (H, W, 3) uint8 RGB; when set it replaces ``albedo``
    rest_poses: Optional[tuple] = None       # ((R_support_model (3, 3), probability), ...); None = upright

    def info(self) -> ObjectInfo:
        """A catalogue entry with its own copies of the arrays."""
        return ObjectInfo(self.index, self.name, self.diameter, self.symmetry, self.points.copy(),
                          self.vertices.copy(), self.faces.copy(), self.colors.copy())


# --- geometry per class -----------------------------------------------------------------

def _cylinder_profile(r: float, z0: float, z1: float, rings: int, cap_rings: int = 3):
    """Profiles (bottom cap, side, top cap) of a closed cylinder about z."""
    rr = np.linspace(0, r, cap_rings)
    bottom = [(x, z0) for x in rr]
    side = [(r, z) for z in np.linspace(z0, z1, rings)]
    top = [(x, z1) for x in rr[::-1]]
    return bottom, side, top


def _box() -> list[Part]:
    return box_parts(BOX_SIZE, 80.0)


def _can() -> list[Part]:
    b, s, t = _cylinder_profile(CAN_RADIUS, -CAN_HEIGHT / 2, CAN_HEIGHT / 2, 20)
    return [lathe(b, 48, 2), lathe(s, 48, 0), lathe(t, 48, 1)]


def _mug() -> list[Part]:
    R, h, wall, base = MUG_RADIUS, MUG_HEIGHT, 0.005, 0.008
    z0, z1 = -h / 2, h / 2
    parts = [lathe([(x, z0) for x in np.linspace(0, R, 3)], 40, 3),
             lathe([(R, z) for z in np.linspace(z0, z1, 14)], 40, 0),
             lathe([(R, z1), (R - wall, z1)], 40, 0),
             lathe([(R - wall, z) for z in np.linspace(z1, z0 + base, 10)], 40, 1),
             lathe([(x, z0 + base) for x in np.linspace(R - wall, 0, 3)], 40, 1)]
    zt, reach, bulge = 0.024, 0.012, 0.024
    straight = np.linspace(R - 0.002, R + reach, 4)
    th = np.linspace(np.pi / 2, -np.pi / 2, 25)[1:-1]
    path = np.concatenate([np.stack([straight, 0 * straight, 0 * straight + zt], 1),
                           np.stack([R + reach + bulge * np.cos(th), 0 * th, zt * np.sin(th)], 1),
                           np.stack([straight[::-1], 0 * straight, 0 * straight - zt], 1)])
    handle = tube(path, 0.0065, 12, 2)
    handle.keep = lambda p: np.hypot(p[:, 0], p[:, 1]) >= R
    parts.append(handle)
    return parts


def _bowl() -> list[Part]:
    R, h, t, foot = BOWL_RADIUS, BOWL_HEIGHT, 0.004, 0.03
    z0, z1 = -h / 2, h / 2
    s = np.linspace(0, 1, 14)
    outer = [(foot + (R - foot) * np.sin(a * np.pi / 2), z0 + h * (1 - np.cos(a * np.pi / 2))) for a in s]
    fi = foot - t
    inner = [(fi + (R - t - fi) * np.sin(a * np.pi / 2), z0 + t + (h - t) * (1 - np.cos(a * np.pi / 2)))
             for a in s[::-1]]
    return [lathe([(x, z0) for x in np.linspace(0, foot, 3)], 48, 2), lathe(outer, 48, 0),
            lathe([(R, z1), (R - t, z1)], 48, 0), lathe(inner, 48, 1),
            lathe([(x, z0 + t) for x in np.linspace(fi, 0, 3)], 48, 1)]


def _block() -> list[Part]:
    return box_parts(BLOCK_SIZE, 60.0, materials=(0,) * 6)


# Drill layout before centring (metres): battery on the table, a leaning handle, a
# horizontal motor housing along x, then the chuck and the bit at the front (+x).
DRILL_OFFSET = np.array([-0.015, 0.0, -0.081])


def _x_cylinder(r: float, x0: float, x1: float, z: float, material: int, rings: int) -> list[Part]:
    """A closed cylinder of radius ``r`` along x from ``x0`` to ``x1`` with its axis at height ``z``."""
    b, s, t = _cylinder_profile(r, x0, x1, rings)
    side = lathe(s, 32, material)
    caps = [lathe(b, 32, material), lathe(t, 32, material)]
    return [p.transformed(ROT_Z_TO_X, (0.0, 0.0, z)) for p in [side] + caps]


def _drill() -> list[Part]:
    c = np.cos(np.radians(12)), np.sin(np.radians(12))
    R_handle = np.array([[c[0], 0, -c[1]], [0, 1, 0], [c[1], 0, c[0]]])
    solids = [  # (kind, parameters) for the inside tests
        ("box", np.array([-0.01, 0, 0.0175]), np.eye(3), np.array([0.085, 0.065, 0.035])),
        ("box", np.array([-0.017, 0, 0.08]), R_handle, np.array([0.032, 0.028, 0.095])),
        ("cyl", -0.075, 0.04, 0.135, 0.027), ("cyl", 0.04, 0.072, 0.135, 0.014),
        ("cyl", 0.072, 0.105, 0.135, 0.004)]
    groups = [[p for p in box_parts(solids[0][3], 80.0, materials=(2,) * 6, centre=solids[0][1])],
              [p.transformed(R_handle, solids[1][1]) for p in box_parts(solids[1][3], 80.0, materials=(1,) * 6)],
              _x_cylinder(0.027, -0.075, 0.04, 0.135, 0, 12), _x_cylinder(0.014, 0.04, 0.072, 0.135, 3, 4),
              _x_cylinder(0.004, 0.072, 0.105, 0.135, 4, 3)]

    def inside(k: int, p: np.ndarray, eps: float = 1e-4) -> np.ndarray:
        s = solids[k]
        if s[0] == "box":
            q = (p - s[1]) @ s[2]
            return np.all(np.abs(q) < s[3] / 2 - eps, axis=1)
        _, x0, x1, z, r = s
        return (p[:, 0] > x0 + eps) & (p[:, 0] < x1 - eps) & (np.hypot(p[:, 1], p[:, 2] - z) < r - eps)

    parts = []
    for k, group in enumerate(groups):
        others = [j for j in range(len(solids)) if j != k]
        for part in group:
            part = part.transformed(np.eye(3), DRILL_OFFSET)
            part.keep = (lambda p, o=others: ~np.any([inside(j, p - DRILL_OFFSET) for j in o], axis=0))
            parts.append(part)
    return parts


_BUILDERS: dict[str, Callable[[], list[Part]]] = {"box": _box, "can": _can, "mug": _mug, "bowl": _bowl,
                                                    "block": _block, "drill": _drill}


def _rot(axis: int) -> tuple:
    T = np.eye(4)
    for k in range(3):
        if k != axis:
            T[k, k] = -1.0
    return tuple(map(tuple, T))


_SYMMETRY = {"box": Symmetry(), "can": Symmetry("continuous", axis=(0.0, 0.0, 1.0), offset=(0.0, 0.0, 0.0)),
             "mug": Symmetry(), "bowl": Symmetry("continuous", axis=(0.0, 0.0, 1.0), offset=(0.0, 0.0, 0.0)),
             "block": Symmetry("discrete", transforms=(_rot(0), _rot(1), _rot(2))), "drill": Symmetry()}


# --- assembly -----------------------------------------------------------------------------

def _sample_points(parts: Sequence[Part], n: int, seed: int) -> np.ndarray:
    """``n`` area-weighted random surface points (metres), skipping those hidden inside
    another part."""
    rng = np.random.default_rng(seed)
    chunks = []
    for part in parts:
        tri = part.vertices[part.faces]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        chunks.append((part, tri, area))
    total = sum(a.sum() for _, _, a in chunks)
    out = []
    for part, tri, area in chunks:
        m = int(np.ceil(4 * n * area.sum() / total))
        f = np.searchsorted(np.cumsum(area) / area.sum(), rng.random(m)).clip(0, len(area) - 1)
        r1, r2 = np.sqrt(rng.random(m)), rng.random(m)
        p = tri[f, 0] * (1 - r1)[:, None] + tri[f, 1] * (r1 * (1 - r2))[:, None] + tri[f, 2] * (r1 * r2)[:, None]
        out.append(p[part.keep(p)] if part.keep is not None else p)
    pts = np.concatenate(out)
    return pts[np.sort(rng.choice(len(pts), n, replace=False))]


@lru_cache(maxsize=None)
def object_model(name: str) -> ObjectModel:
    """The (cached, shared: do not modify its arrays) model of one class."""
    if name not in _BUILDERS:
        raise SynthConfigError(f"unknown object {name!r}: known objects are {', '.join(OBJECT_NAMES)}")
    index = OBJECT_NAMES.index(name) + 1
    parts = _BUILDERS[name]()
    V, N, F, M, _ = merge_parts(parts)
    vmat = np.zeros(len(V), np.int64)
    for k in range(3):
        vmat[F[:, k]] = M
    colors = np.round(255 * ALBEDO[name](V, N, vmat)).astype(np.uint8)
    points = _sample_points(parts, N_POINTS, seed=7000 + index)
    hull = points[ConvexHull(points).vertices]
    diameter = float(pdist(hull).max())
    xy = V[:, :2]
    footprint = xy[ConvexHull(xy).vertices]
    for a in (V, N, F, M, colors, points, footprint):
        a.flags.writeable = False
    return ObjectModel(index, name, V, N, F, M, ALBEDO[name], _SYMMETRY[name], points, colors, diameter,
                       footprint, float(V[:, 2].min()))


def procedural_catalogue(names: Optional[Sequence[str]] = None) -> Catalogue:
    """Catalogue of the procedural objects (all six when ``names`` is None). Indices are
    fixed (box 1, can 2, mug 3, bowl 4, block 5, drill 6) whatever subset is asked for."""
    names = OBJECT_NAMES if names is None else tuple(names)
    return Catalogue([object_model(n).info() for n in names])


# --- flat clutter ---------------------------------------------------------------------------

FLAT_PATTERNS = ("keys", "print", "plain")


def flat_clutter(size: Sequence[float], pattern: str, rng: np.random.Generator, name: str = "flat") -> ObjectModel:
    """An uncatalogued (index 0) flat slab of ``size`` (sx, sy, sz) metres lying on the table,
    the clutter of real desks that no object set holds: ``keys`` a keyboard (a grid of keys on a
    dark body), ``print`` a closed book or a box of papers (lines of dark print on a light
    cover), ``plain`` a mat in one colour with a little value noise. Model frame: centred,
    z up; colours drawn from ``rng``."""
    if pattern not in FLAT_PATTERNS:
        raise SynthConfigError(f"flat_clutter: pattern {pattern!r} is none of {', '.join(FLAT_PATTERNS)}")
    sx, sy, sz = (float(v) for v in size)
    parts = box_parts((sx, sy, sz), cells_per_m=40.0)
    V, N, F, M, _ = merge_parts(parts)
    body = rng.uniform(0.03, 0.35) * rng.uniform(0.8, 1.2, 3) if pattern == "keys" else rng.uniform(0.1, 0.9, 3)
    ink = np.clip(body * rng.uniform(2.0, 4.0) if pattern == "keys" else rng.uniform(0.0, 0.25, 3), 0, 1)
    pitch = rng.uniform(0.016, 0.022) if pattern == "keys" else rng.uniform(0.005, 0.009)
    amp = rng.uniform(0.0, 0.15)
    body, ink = body.astype(np.float32), ink.astype(np.float32)

    def albedo(p: np.ndarray, n: np.ndarray, mat: np.ndarray) -> np.ndarray:
        out = np.broadcast_to(body, (len(p), 3)).copy()
        top = n[:, 2] > 0.5
        if pattern == "keys":
            u, v = np.mod(p[:, 0] / pitch, 1.0), np.mod(p[:, 1] / pitch, 1.0)
            out[top & (u < 0.8) & (v < 0.8)] = ink
        elif pattern == "print":
            row = np.mod(p[:, 1] / pitch, 1.0) < 0.35
            word = np.sin(p[:, 0] * 900.0 + np.floor(p[:, 1] / pitch) * 1.7) > -0.3
            margin = (np.abs(p[:, 0]) < 0.42 * sx) & (np.abs(p[:, 1]) < 0.42 * sy)
            out[top & row & word & margin] = ink
        wob = np.sin(p[:, 0] * 97.0) * np.sin(p[:, 1] * 83.0)
        out *= (1 + amp * wob.astype(np.float32))[:, None]
        return np.clip(out, 0, 1).astype(np.float32)

    vmat = np.zeros(len(V), np.int64)
    for k in range(3):
        vmat[F[:, k]] = M
    colors = np.round(255 * albedo(V, N, vmat)).astype(np.uint8)
    points = _sample_points(parts, N_POINTS, seed=int(rng.integers(1 << 30)))
    diameter = float(np.linalg.norm([sx, sy, sz]))
    xy = V[:, :2]
    footprint = xy[ConvexHull(xy).vertices]
    return ObjectModel(0, name, V, N, F, M, albedo, Symmetry(), points, colors, diameter, footprint,
                       float(V[:, 2].min()))
