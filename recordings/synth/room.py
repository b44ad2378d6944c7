"""The analytic background: a textured table top in a box-shaped room, ray-cast per pixel.

World frame = table frame: origin at the centre of the table top, z up, metres. The table
top is the rectangle |x| <= half_x, |y| <= half_y at z = 0; the floor lies at
z = -table_height, the walls at |x| = room_half, |y| = room_half, the ceiling at
z = ceiling. Table and room count as background (label 0).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .textures import ValueNoise

__all__ = ["Room", "random_room", "SURFACE_NORMALS", "table_luminance"]


@dataclass(frozen=True)
class Room:
    """Geometry (metres) and appearance of one scene's background."""
    half_x: float
    half_y: float
    table_height: float
    room_half: float
    ceiling: float
    table_colour: np.ndarray      # (3,) linear RGB albedo of the wood
    flip: tuple                   # (+-1, +-1): mirrors the shared wood texture per scene
    wall_colour: np.ndarray       # (3,)
    floor_colour: np.ndarray      # (3,)
    posters: np.ndarray           # (P, 8): wall id, u0, v0, u1, v1, r, g, b
    noise: ValueNoise

    def cast(self, origin_world: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray, texel: float):
        """Intersect rays ``origin_world`` (3,) + t * (dx, dy, dz) (each (M,), world frame)
        with the table and the room (the camera is inside the room). Returns t (M,) (the
        camera z in metres when the directions have unit camera z), the surface id (M,)
        (0 -x wall, 1 +x wall, 2 -y wall, 3 +y wall, 4 floor, 5 ceiling, 6 table; see
        ``SURFACE_NORMALS``) and albedo (M, 3) float32; ``texel`` (metres) is the table
        texture resolution to use."""
        o = np.asarray(origin_world, float)
        t = np.full(len(dx), np.inf)
        sid = np.zeros(len(dx), np.int64)
        bounds = ((-self.room_half, self.room_half), (-self.room_half, self.room_half),
                  (-self.table_height, self.ceiling))
        with np.errstate(divide="ignore", invalid="ignore"):
            for a, (d, (lo, hi)) in enumerate(zip((dx, dy, dz), bounds)):
                pos = d > 0
                ta = np.where(pos, hi - o[a], lo - o[a]) / d
                better = ta < t
                t = np.where(better, ta, t)
                sid = np.where(better, 2 * a + pos, sid)
            if o[2] > 0:
                tt = -o[2] / dz
                hx, hy = o[0] + tt * dx, o[1] + tt * dy
                on_table = (dz < 0) & (np.abs(hx) <= self.half_x) & (np.abs(hy) <= self.half_y) & (tt < t)
                t = np.where(on_table, tt, t)
                sid[on_table] = 6
        px, py, pz = o[0] + t * dx, o[1] + t * dy, o[2] + t * dz
        return t, sid, self._albedo(px, py, pz, sid, texel)

    def _albedo(self, x, y, z, sid, texel):
        out = np.empty((len(x), 3), np.float32)
        nz = self.noise
        tab = sid == 6
        if tab.any():
            lum = table_luminance(texel)
            ix = np.clip(((self.flip[0] * x[tab] + _TABLE_EXTENT[0]) / texel).astype(np.int64), 0, lum.shape[1] - 1)
            iy = np.clip(((self.flip[1] * y[tab] + _TABLE_EXTENT[1]) / texel).astype(np.int64), 0, lum.shape[0] - 1)
            out[tab] = np.take(lum.ravel(), iy * lum.shape[1] + ix)[:, None] * (self.table_colour / 255.0)
        flo = sid == 4
        if flo.any():
            fx, fy = x[flo] / 0.4, y[flo] / 0.4
            tile = (np.floor(fx) + np.floor(fy)) % 2
            grout = (np.abs(fx - np.round(fx)) < 0.02) | (np.abs(fy - np.round(fy)) < 0.02)
            shade = (0.75 + 0.2 * tile + 0.1 * nz(fx * 8, fy * 8)) * np.where(grout, 0.6, 1.0)
            out[flo] = self.floor_colour * shade[:, None].astype(np.float32)
        wall = (sid < 4) | (sid == 5)
        if wall.any():
            wid = sid[wall]
            u = np.where(wid < 2, y[wall], x[wall])
            v = z[wall]
            o = self.wall_colour * (0.85 + 0.15 * nz(u * 8 + wid * 13.7, v * 8))[:, None]
            for w, u0, v0, u1, v1, r, g, b in self.posters:
                m = (wid == w) & (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)
                if m.any():
                    o[m] = np.array([r, g, b], np.float32) * (0.55 + 0.6 * nz(u[m] * 25 + w, v[m] * 25))[:, None]
            out[wall] = o
        return np.clip(out, 0, 1)


# outward normals of the surface ids returned by Room.cast (pointing into the room)
SURFACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, 0, 1]], float)

_TABLE_EXTENT = (0.8, 0.5)     # half sizes (metres) of the baked table texture
_PLANK = 0.12                  # plank width, metres


@lru_cache(maxsize=4)
def table_luminance(texel: float) -> np.ndarray:
    """Wood-plank luminance (rows along world y, columns along x) at ``texel`` metres, with
    values in [0, 255] (float32); shared by all scenes, which tint and flip it."""
    nz = ValueNoise(911)
    xs = np.arange(-_TABLE_EXTENT[0], _TABLE_EXTENT[0], texel, dtype=np.float32)
    ys = np.arange(-_TABLE_EXTENT[1], _TABLE_EXTENT[1], texel, dtype=np.float32)
    x, y = np.meshgrid(xs, ys)
    plank = np.floor(y / _PLANK)
    frac = y / _PLANK - plank
    tone = nz.grid[plank.astype(np.int64) % nz.size, 3]
    grain = nz.fbm(x * 12 + plank * 7.3, frac * 3 + nz(x * 3, plank) * 4)
    fine = nz(x * 400, y * 60 + 11)
    seam = np.minimum(frac, 1 - frac) * _PLANK < 0.0015
    shade = 0.6 + 0.35 * grain + 0.15 * tone + 0.08 * fine - 0.35 * seam
    out = np.clip(shade * 255.0, 0, 255).astype(np.float32)
    out.flags.writeable = False
    return out


def random_room(rng: np.random.Generator) -> Room:
    """A room with a seeded table size, wood tone, wall and floor colours and posters."""
    table = np.array([0.6, 0.4, 0.22]) * rng.uniform(0.75, 1.2) * rng.uniform(0.9, 1.1, 3)
    posters = []
    for _ in range(int(rng.integers(6, 12))):
        w = int(rng.integers(0, 4))
        uc, vc = rng.uniform(-1.6, 1.6), rng.uniform(-0.3, 1.2)
        hw, hh = rng.uniform(0.15, 0.5, 2)
        posters.append([w, uc - hw, vc - hh, uc + hw, vc + hh, *rng.uniform(0.1, 0.95, 3)])
    return Room(half_x=float(rng.uniform(0.55, 0.75)), half_y=float(rng.uniform(0.38, 0.48)), table_height=0.75,
                room_half=float(rng.uniform(1.8, 2.6)), ceiling=1.6, table_colour=table.astype(np.float32),
                flip=tuple(float(f) for f in rng.choice([-1.0, 1.0], 2)),
                wall_colour=(np.array([0.8, 0.78, 0.72]) * rng.uniform(0.7, 1.05, 3)).astype(np.float32),
                floor_colour=(np.array([0.45, 0.42, 0.4]) * rng.uniform(0.7, 1.3, 3)).astype(np.float32),
                posters=np.array(posters, float), noise=ValueNoise(int(rng.integers(1 << 31))))
