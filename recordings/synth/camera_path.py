"""Camera trajectories around the table: handheld, orbit and static.

Poses are ``T_world_cam`` (N, 4, 4), metres; the camera frame is x right, y down,
z forward (optical frame); the world frame is the table frame (z up). Viewpoints are given
in spherical coordinates about the look-at point: azimuth, elevation above the table plane,
distance (0.5 to 1.2 m).
"""
from __future__ import annotations

import numpy as np

__all__ = ["look_at", "camera_path", "DIST_RANGE"]

DIST_RANGE = (0.5, 1.2)   # metres from the look-at point


def look_at(position: np.ndarray, target: np.ndarray, roll: np.ndarray | float = 0.0) -> np.ndarray:
    """Camera poses (N, 4, 4) at ``position`` (N, 3) looking at ``target`` (N, 3) with world z
    up in the image, rotated by ``roll`` (N,) radians about the optical axis."""
    position, target = np.atleast_2d(position), np.atleast_2d(target)
    z = target - position
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    roll = np.broadcast_to(np.asarray(roll, float), (len(position),))
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    x, y = c * x + s * y, -s * x + c * y
    T = np.tile(np.eye(4), (len(position), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, position
    return T


def _spherical(centre: np.ndarray, az, el, dist) -> np.ndarray:
    az, el, dist = np.broadcast_arrays(np.asarray(az, float), np.asarray(el, float), np.asarray(dist, float))
    return centre + np.stack([dist * np.cos(el) * np.cos(az), dist * np.cos(el) * np.sin(az), dist * np.sin(el)], -1)


def _wave(rng: np.random.Generator, tau: np.ndarray, amp: float, f_lo: float, f_hi: float, k: int = 3) -> np.ndarray:
    """Sum of ``k`` random sinusoids of total amplitude ``amp`` and frequency in [f_lo, f_hi]."""
    w = rng.dirichlet(np.ones(k)) * amp
    f = rng.uniform(f_lo, f_hi, k)
    ph = rng.uniform(0, 2 * np.pi, k)
    return (w[None] * np.sin(2 * np.pi * f[None] * tau[:, None] + ph[None])).sum(1)


def _handheld(rng, n, fps, centre):
    """A smooth random sweep (azimuth +-30 deg, elevation +-8 deg, distance +-8 cm, a few mm
    of hand tremor) traversed at 1.2-3.0 mm per frame, looking at a slowly wandering point
    near ``centre`` with a little roll."""
    az0, el0, d0 = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(28, 55)), rng.uniform(0.65, 0.95)
    v0 = rng.uniform(1.7, 2.3) / 1000.0                     # metres per frame
    fv, phv = rng.uniform(0.05, 0.15), rng.uniform(0, 2 * np.pi)
    speed = v0 * (1 + 0.25 * np.sin(2 * np.pi * fv * np.arange(n) / fps + phv))
    arc = np.concatenate([[0.0], np.cumsum(speed[:-1])])     # metres travelled at each frame
    # dense curve parameter tau (seconds of a nominal sweep); extend until long enough
    seeds = rng.integers(1 << 31, size=7)
    step = 0.05
    tau = np.arange(0, max(arc[-1] / 0.02, 10.0) + step, step)
    while True:
        def g(i, amp, lo, hi):
            return _wave(np.random.default_rng(seeds[i]), tau, amp, lo, hi)
        pos = _spherical(centre, az0 + g(0, np.radians(30), 0.01, 0.04),
                         np.clip(el0 + g(1, np.radians(8), 0.01, 0.05), np.radians(15), np.radians(75)),
                         d0 + g(2, 0.08, 0.01, 0.05))
        pos = pos + np.stack([g(3 + k, 0.002, 0.3, 0.8) for k in range(3)], 1)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        if s[-1] >= arc[-1]:
            break
        tau = np.arange(0, 2 * tau[-1] + step, step)
    ti = np.interp(arc, s, tau)
    p = np.stack([np.interp(ti, tau, pos[:, k]) for k in range(3)], 1)
    r = np.random.default_rng(seeds[6])
    target = centre + np.stack([_wave(r, ti, 0.025, 0.02, 0.08) for _ in range(3)], 1) * (1, 1, 0.4)
    roll = _wave(r, ti, np.radians(3.0), 0.02, 0.1)
    return look_at(p, target, roll)


def _orbit(rng, n, fps, centre):
    """A circle about the vertical through ``centre`` at fixed elevation and distance,
    1.5-3 mm per frame in a random direction."""
    el, d = np.radians(rng.uniform(25, 50)), rng.uniform(0.6, 1.0)
    dphi = rng.uniform(1.5, 3.0) / 1000.0 / (d * np.cos(el)) * rng.choice([-1.0, 1.0])
    az = rng.uniform(0, 2 * np.pi) + dphi * np.arange(n)
    return look_at(_spherical(centre, az, el, d), np.broadcast_to(centre, (n, 3)))


def _static(rng, n, fps, centre):
    az, el, d = rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(25, 60)), rng.uniform(0.6, 1.0)
    T = look_at(_spherical(centre, az, el, d)[None], centre[None], rng.uniform(-0.05, 0.05))
    return np.repeat(T, n, axis=0)


_PATHS = {"handheld": _handheld, "orbit": _orbit, "static": _static}


def camera_path(kind: str, rng: np.random.Generator, n_frames: int, fps: float, centre: np.ndarray) -> np.ndarray:
    """``T_world_cam`` (n_frames, 4, 4) for path ``kind`` ("handheld", "orbit", "static")
    around the world point ``centre`` (3,), metres."""
    return _PATHS[kind](rng, n_frames, fps, np.asarray(centre, float))
