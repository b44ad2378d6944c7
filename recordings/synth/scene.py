"""Table-top object layouts and object motion.

Objects stand upright on the table (world z = 0, z up) with a random yaw, packed close
together so that they occlude each other from typical viewpoints. Footprints are convex
hulls of the meshes in the xy plane, kept apart with a separating-axis test, also along the
whole (periodic) motion of moving objects. All poses are ``T_world_obj`` (4x4, metres).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from .config import SynthConfigError
from .objects import ObjectModel

__all__ = ["Placement", "Layout", "random_layout", "MOTION_PERIOD_S"]

MOTION_PERIOD_S = 10.0          # every moving object repeats its path after this many seconds
_MARGIN = 0.006                 # metres between footprints
_CHECK_STEPS = 64               # collision checks per motion period


@dataclass(frozen=True)
class Placement:
    """One object on the table: rest pose (x, y, yaw) plus a periodic slide/turn.

    Translation offset (metres) = amp_xy * sin(2 pi harm_xy t / period + phase_xy); yaw
    offset (radians) = amp_yaw * sin(2 pi harm_yaw t / period + phase_yaw). Static objects
    have zero amplitudes.
    """
    model: ObjectModel
    x: float
    y: float
    yaw: float
    amp_xy: tuple = (0.0, 0.0)
    harm_xy: tuple = (1, 1)
    phase_xy: tuple = (0.0, 0.0)
    amp_yaw: float = 0.0
    harm_yaw: int = 1
    phase_yaw: float = 0.0
    R_rest: Optional[np.ndarray] = None     # resting rotation (support frame <- model) before the yaw

    @property
    def rest_footprint(self) -> np.ndarray:
        """(P, 2) footprint of the resting model in the support frame (before yaw and shift)."""
        if self.R_rest is None:
            return self.model.footprint
        return _rested(self.model, self.R_rest)[0]

    @property
    def z_rest(self) -> float:
        """Lowest z of the resting model (the object's origin sits at -z_rest above the table)."""
        if self.R_rest is None:
            return self.model.z_min
        return _rested(self.model, self.R_rest)[1]

    @property
    def moving(self) -> bool:
        return self.amp_xy != (0.0, 0.0) or self.amp_yaw != 0.0

    def state(self, t_s: float) -> tuple[float, float, float]:
        """(x, y, yaw) on the table at time ``t_s`` seconds."""
        w = 2 * np.pi / MOTION_PERIOD_S
        x = self.x + self.amp_xy[0] * np.sin(w * self.harm_xy[0] * t_s + self.phase_xy[0])
        y = self.y + self.amp_xy[1] * np.sin(w * self.harm_xy[1] * t_s + self.phase_xy[1])
        yaw = self.yaw + self.amp_yaw * np.sin(w * self.harm_yaw * t_s + self.phase_yaw)
        return float(x), float(y), float(yaw)

    def T_world_obj(self, t_s: float) -> np.ndarray:
        """4x4 pose at time ``t_s``: yaw about world z, the model's lowest point on z = 0."""
        x, y, yaw = self.state(t_s)
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        if self.R_rest is not None:
            T[:3, :3] = T[:3, :3] @ self.R_rest
        T[:3, 3] = (x, y, -self.z_rest)
        return T

    def footprint(self, t_s: float) -> np.ndarray:
        """(P, 2) footprint polygon in world xy at time ``t_s``."""
        x, y, yaw = self.state(t_s)
        c, s = np.cos(yaw), np.sin(yaw)
        return self.rest_footprint @ np.array([[c, s], [-s, c]]) + (x, y)


@dataclass(frozen=True)
class Layout:
    """The objects of one scene, in catalogue order."""
    placements: tuple[Placement, ...]

    @property
    def centre(self) -> np.ndarray:
        """World point (metres) the cameras look at: the mean rest position at mid height."""
        xy = np.mean([(p.x, p.y) for p in self.placements], axis=0)
        h = np.mean([-2 * p.z_rest for p in self.placements])
        return np.array([xy[0], xy[1], 0.5 * h])

    def poses(self, t_s: float) -> list[np.ndarray]:
        return [p.T_world_obj(t_s) for p in self.placements]


_REST_CACHE: dict = {}


def _rested(model: ObjectModel, R: np.ndarray) -> tuple[np.ndarray, float]:
    """(footprint (P, 2), lowest z) of ``model`` rotated by ``R`` (cached per model and R)."""
    key = (id(model.vertices), R.tobytes())
    hit = _REST_CACHE.get(key)
    if hit is None:
        from scipy.spatial import ConvexHull
        V = model.vertices @ R.T
        xy = V[:, :2]
        hit = (xy[ConvexHull(xy).vertices], float(V[:, 2].min()))
        if len(_REST_CACHE) > 4096:
            _REST_CACHE.clear()
        _REST_CACHE[key] = hit
    return hit


def _rest_rotation(rng: np.random.Generator, model: ObjectModel) -> Optional[np.ndarray]:
    """A stable resting rotation drawn by its probability (mesh models), else None (upright)."""
    if not model.rest_poses:
        return None
    p = np.array([q for _, q in model.rest_poses])
    return model.rest_poses[int(rng.choice(len(p), p=p / p.sum()))][0]


def _overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    """Separating-axis test of two convex polygons (P, 2), grown by ``margin`` metres."""
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        nrm = np.stack([e[:, 1], -e[:, 0]], 1)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        pa, pb = a @ nrm.T, b @ nrm.T
        if np.any((pa.max(0) + margin < pb.min(0)) | (pb.max(0) + margin < pa.min(0))):
            return False
    return True


def _collides(p: Placement, others: Sequence[Placement]) -> bool:
    times = [0.0] if not (p.moving or any(o.moving for o in others)) else \
        np.arange(_CHECK_STEPS) * MOTION_PERIOD_S / _CHECK_STEPS
    for t in times:
        fp = p.footprint(t)
        for o in others:
            if _overlap(fp, o.footprint(t), _MARGIN):
                return True
    return False


def _random_motion(rng: np.random.Generator, p: Placement) -> Placement:
    """Give ``p`` a smooth periodic slide (2-4 cm) and turn (8-25 degrees): a few mm/frame."""
    sgn = rng.choice([-1.0, 1.0], 2)
    return Placement(p.model, p.x, p.y, p.yaw, R_rest=p.R_rest, amp_xy=tuple(rng.uniform(0.02, 0.04, 2) * sgn),
                     harm_xy=tuple(int(h) for h in rng.integers(2, 5, 2)), phase_xy=tuple(rng.uniform(0, 2 * np.pi, 2)),
                     amp_yaw=float(np.radians(rng.uniform(8, 25)) * rng.choice([-1.0, 1.0])),
                     harm_yaw=int(rng.integers(1, 4)), phase_yaw=float(rng.uniform(0, 2 * np.pi)))


def random_layout(rng: np.random.Generator, models: Sequence[ObjectModel], moving: bool) -> Layout:
    """Pack ``models`` around the table centre. With ``moving``, 1 to ceil(n/2) of them get
    a periodic motion; no two footprints ever come closer than a few millimetres."""
    n = len(models)
    n_moving = int(rng.integers(1, (n + 1) // 2 + 1)) if moving else 0
    movers = set(rng.choice(n, n_moving, replace=False).tolist()) if n_moving else set()
    for _ in range(200):
        placed: list[Placement] = []
        for k in rng.permutation(n):
            m = models[k]
            for _try in range(60):
                R = _rest_rotation(rng, m)
                yaw = float(rng.uniform(-np.pi, np.pi))
                if not placed:
                    xy = rng.uniform(-0.03, 0.03, 2)
                else:
                    anchor = placed[int(rng.integers(len(placed)))]
                    r_a = np.linalg.norm(anchor.rest_footprint, axis=1).max()
                    r_m = np.linalg.norm(m.footprint if R is None else _rested(m, R)[0], axis=1).max()
                    ang = rng.uniform(0, 2 * np.pi)
                    dist = (r_a + r_m) * rng.uniform(0.55, 1.0) + rng.uniform(0.005, 0.03)
                    xy = np.array([anchor.x, anchor.y]) + dist * np.array([np.cos(ang), np.sin(ang)])
                cand = Placement(m, float(xy[0]), float(xy[1]), yaw, R_rest=R)
                if k in movers:
                    cand = _random_motion(rng, cand)
                if np.hypot(*xy) < 0.28 and not _collides(cand, placed):
                    placed.append(cand)
                    break
            else:
                break
        if len(placed) == n:
            order = sorted(range(n), key=lambda j: placed[j].model.index)
            return Layout(tuple(placed[j] for j in order))
    raise SynthConfigError(f"could not place {[m.name for m in models]} on the table without overlap")
