"""Procedural textures: pattern helpers and one albedo function per object class.

An albedo function maps model-frame surface points ``p`` (N, 3) metres, unit normals ``n``
(N, 3) and material ids ``mat`` (N,) to linear RGB albedo (N, 3) float32 in [0, 1]. The
renderer evaluates it per pixel and the catalogue per mesh vertex (``mesh_colors``), so
the two agree up to mesh resolution. Each class uses fixed random tables (independent of
the scene seed): an object looks the same in every scene. Textures of symmetric objects
are invariant under their declared symmetries; the others have distinguishable sides.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["AlbedoFn", "ValueNoise", "text_mask", "ALBEDO", "BOX_SIZE", "BLOCK_SIZE"]

AlbedoFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

BOX_SIZE = (0.15, 0.055, 0.20)     # cracker-box-like, metres (x, y, z)
BLOCK_SIZE = (0.09, 0.07, 0.20)    # wood-block-like, metres; distinct sides keep its symmetry group at 4


class ValueNoise:
    """Periodic 2D value noise with smooth (C1) interpolation, values in [0, 1]; the lattice
    spacing is one unit of the input coordinates."""

    def __init__(self, seed: int, size: int = 64):
        self.grid = np.random.default_rng(seed).random((size, size)).astype(np.float32)
        self.size = size

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        fu, fv = np.floor(u), np.floor(v)
        iu, iv = fu.astype(np.int64) % self.size, fv.astype(np.int64) % self.size
        su, sv = u - fu, v - fv
        su, sv = su * su * (3 - 2 * su), sv * sv * (3 - 2 * sv)
        iu1, iv1 = (iu + 1) % self.size, (iv + 1) % self.size
        g = self.grid
        top = g[iu, iv] * (1 - sv) + g[iu, iv1] * sv
        bot = g[iu1, iv] * (1 - sv) + g[iu1, iv1] * sv
        return (top * (1 - su) + bot * su).astype(np.float32)

    def fbm(self, u: np.ndarray, v: np.ndarray, octaves: int = 3) -> np.ndarray:
        """Sum of ``octaves`` noise layers at doubling frequency, normalised to [0, 1]."""
        out, amp, tot = 0.0, 1.0, 0.0
        for k in range(octaves):
            out = out + amp * self(u * 2 ** k + 17.3 * k, v * 2 ** k + 5.1 * k)
            tot += amp
            amp *= 0.5
        return out / tot


def _rect(u, v, u0, v0, u1, v1):
    return (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)


def _disc(u, v, cu, cv, r):
    return (u - cu) ** 2 + (v - cv) ** 2 <= r * r


def text_mask(u: np.ndarray, v: np.ndarray, box: tuple, line_h: float, table: np.ndarray) -> np.ndarray:
    """Ink mask of text-like glyph rows filling ``box`` = (u0, v0, u1, v1) metres (lines run
    along +u, the first line at the top, v1). Glyphs are 3x4 pseudo-random cells; words and
    ragged line ends come from ``table`` (random values in [0, 1))."""
    u0, v0, u1, v1 = box
    inside = _rect(u, v, u0, v0, u1, v1)
    gv = (v1 - v) / line_h
    row = np.floor(gv).astype(np.int64)
    fv = gv - row
    char_w = 0.6 * line_h
    gu = (u - u0) / char_w
    col = np.floor(gu).astype(np.int64)
    fu = gu - col
    n = len(table)
    in_glyph = (fv < 0.7) & (fu < 0.8)
    sx, sy = np.floor(fu / 0.8 * 3).astype(np.int64), np.floor(fv / 0.7 * 4).astype(np.int64)
    ink = table[(row * 7919 + col * 104729 + sx * 31 + sy * 131) % n] > 0.45
    space = table[(row * 3571 + col * 1543 + 7) % n] < 0.16
    line_len = (u1 - u0) / char_w * (0.55 + 0.45 * table[(row * 977 + 3) % n])
    return inside & in_glyph & ink & ~space & (gu < line_len)


def _paint(out, mask, colour):
    out[mask] = np.asarray(colour, np.float32)


def _table(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random(4096)


# --- box (cracker-box-like, no symmetry) ------------------------------------------------

_BOX_NOISE = ValueNoise(101)
_BOX_TEXT = _table(102)


def _box_albedo(p, n, mat):
    out = np.zeros((len(p), 3), np.float32)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    uv = {0: (y, z), 1: (-y, z), 2: (-x, z), 3: (x, z), 4: (x, y), 5: (x, -y)}
    grain = _BOX_NOISE.fbm(x * 300 + y * 300, z * 300 + y * 170)[:, None]
    for m, (u, v) in uv.items():
        s = mat == m
        if not s.any():
            continue
        u, v, o = u[s], v[s], np.empty((int(s.sum()), 3), np.float32)
        if m == 2:    # front: red, yellow banner with text, logo top-left, cracker picture
            o[:] = (0.78, 0.09, 0.08)
            _paint(o, _rect(u, v, -0.075, 0.025, 0.075, 0.065), (0.97, 0.82, 0.12))
            _paint(o, text_mask(u, v, (-0.02, 0.03, 0.07, 0.062), 0.011, _BOX_TEXT), (0.55, 0.05, 0.05))
            _paint(o, _disc(u, v, -0.045, 0.078, 0.022), (0.1, 0.2, 0.75))
            _paint(o, _disc(u, v, -0.045, 0.078, 0.015), (0.98, 0.98, 0.95))
            pic = ((u - 0.015) / 0.05) ** 2 + ((v + 0.03) / 0.04) ** 2 <= 1
            crumb = _BOX_NOISE.fbm(u[pic] * 400, v[pic] * 400)[:, None]
            o[pic] = np.array([0.86, 0.64, 0.32], np.float32) * (0.7 + 0.5 * crumb)
            _paint(o, pic & (((u * 700).astype(int) + (v * 700).astype(int)) % 9 == 0), (0.45, 0.3, 0.12))
            _paint(o, _rect(u, v, -0.075, -0.1, 0.075, -0.08), (0.98, 0.98, 0.95))
            _paint(o, text_mask(u, v, (-0.07, -0.097, 0.05, -0.083), 0.006, _BOX_TEXT[::-1]), (0.1, 0.1, 0.1))
        elif m == 3:  # back: cream, nutrition table, blue bar, red top band
            o[:] = (0.93, 0.9, 0.8)
            _paint(o, _rect(u, v, -0.068, -0.07, 0.005, 0.075), (0.05, 0.05, 0.05))
            _paint(o, _rect(u, v, -0.065, -0.067, 0.002, 0.072), (1.0, 1.0, 1.0))
            _paint(o, text_mask(u, v, (-0.062, -0.064, 0.0, 0.068), 0.0075, _BOX_TEXT[7:]), (0.05, 0.05, 0.05))
            _paint(o, _rect(u, v, 0.02, -0.1, 0.06, 0.06), (0.12, 0.3, 0.7))
            _paint(o, _rect(u, v, 0.02, -0.1, 0.06, 0.06) & ((v * 150).astype(int) % 3 == 0), (0.95, 0.95, 0.9))
            _paint(o, v > 0.082, (0.78, 0.09, 0.08))
        elif m == 0:  # +x side: blue with a yellow diagonal and vertical text
            o[:] = (0.12, 0.27, 0.68)
            _paint(o, np.abs(v - 2.0 * u - 0.02) < 0.012, (0.97, 0.82, 0.12))
            _paint(o, text_mask(v, -u, (-0.09, -0.02, 0.05, 0.02), 0.009, _BOX_TEXT[13:]), (0.95, 0.95, 0.95))
        elif m == 1:  # -x side: green with a white chequer in the upper half
            o[:] = (0.18, 0.52, 0.2)
            chk = (((u + 1) * 100).astype(int) + ((v + 1) * 100).astype(int)) % 2 == 0
            _paint(o, chk & (v > 0.02), (0.95, 0.95, 0.9))
        elif m == 4:  # top: red with white diagonal stripes on one half
            o[:] = (0.78, 0.09, 0.08)
            _paint(o, (((u + v) * 120).astype(int) % 2 == 0) & (u > 0.0), (0.98, 0.98, 0.95))
        else:         # bottom: cardboard with a barcode in one corner
            o[:] = (0.62, 0.5, 0.34)
            bar = _rect(u, v, 0.02, -0.02, 0.065, 0.02) & (_BOX_TEXT[((u * 2000).astype(int)) % 4096] > 0.5)
            _paint(o, bar, (0.05, 0.05, 0.05))
        out[s] = o
    return np.clip(out * (0.88 + 0.24 * grain), 0, 1)


# --- can (uniform around its axis: function of z and radius only) ------------------------

CAN_RADIUS, CAN_HEIGHT = 0.051, 0.14
_CAN_BANDS = [(-1.0, -0.062, (0.75, 0.75, 0.78)), (-0.062, -0.045, (0.8, 0.1, 0.08)),
              (-0.045, -0.03, (0.97, 0.97, 0.95)), (-0.03, 0.035, (0.1, 0.22, 0.62)),
              (0.035, 0.045, (0.97, 0.97, 0.95)), (0.045, 0.062, (0.88, 0.68, 0.18)),
              (0.062, 1.0, (0.75, 0.75, 0.78))]
_CAN_NOISE = ValueNoise(201)


def _can_albedo(p, n, mat):
    z = p[:, 2]
    r = np.hypot(p[:, 0], p[:, 1])
    out = np.zeros((len(p), 3), np.float32)
    for lo, hi, c in _CAN_BANDS:
        _paint(out, (z >= lo) & (z < hi), c)
    _paint(out, (z > -0.03) & (z < 0.035) & ((z * 400).astype(int) % 5 == 0), (0.2, 0.4, 0.85))
    lid = mat != 0
    out[lid] = np.array([0.72, 0.72, 0.75], np.float32) * (0.85 + 0.15 * np.cos(r[lid] * 900))[:, None]
    return np.clip(out * (0.9 + 0.2 * _CAN_NOISE(z * 500, 0.5 + r * 0)[:, None]), 0, 1)


# --- mug (handle at +x; two different decals on the +y side and opposite the handle) -----

MUG_RADIUS, MUG_HEIGHT = 0.041, 0.082
_MUG_TEXT = _table(301)
_MUG_NOISE = ValueNoise(302)


def _mug_albedo(p, n, mat):
    out = np.empty((len(p), 3), np.float32)
    out[:] = (0.72, 0.07, 0.1)
    phi = np.arctan2(p[:, 1], p[:, 0])
    z = p[:, 2]
    outer = mat == 0
    # decal A: white label with text and a blue dot, centred at azimuth +90 degrees
    ua = MUG_RADIUS * (phi - np.pi / 2)
    _paint(out, outer & _rect(ua, z, -0.025, -0.022, 0.025, 0.022), (0.97, 0.97, 0.95))
    _paint(out, outer & text_mask(ua, z, (-0.022, -0.019, 0.01, 0.018), 0.007, _MUG_TEXT), (0.05, 0.05, 0.05))
    _paint(out, outer & _disc(ua, z, 0.016, 0.008, 0.006), (0.1, 0.25, 0.8))
    # decal B: yellow disc with dark stripes, opposite the handle (azimuth 180 degrees)
    ub = MUG_RADIUS * np.where(phi > 0, phi - np.pi, phi + np.pi)
    db = outer & _disc(ub, z, 0.0, 0.005, 0.02)
    _paint(out, db, (0.98, 0.8, 0.1))
    _paint(out, db & ((ub * 250).astype(int) % 2 == 0) & (z > 0.005), (0.2, 0.1, 0.05))
    # thin white ring near the rim on the -y half only
    _paint(out, outer & (z > 0.03) & (z < 0.034) & (p[:, 1] < 0), (0.97, 0.97, 0.95))
    inner = (mat == 1)
    out[inner] = (0.92, 0.9, 0.86)
    _paint(out, mat == 3, (0.8, 0.72, 0.6))
    return np.clip(out * (0.9 + 0.2 * _MUG_NOISE(phi * 20, z * 400)[:, None]), 0, 1)


# --- bowl (rotationally uniform: function of radius, z and material only) -----------------

BOWL_RADIUS, BOWL_HEIGHT = 0.08, 0.055
_BOWL_NOISE = ValueNoise(401)


def _bowl_albedo(p, n, mat):
    r = np.hypot(p[:, 0], p[:, 1])
    z = p[:, 2]
    out = np.empty((len(p), 3), np.float32)
    out[:] = (0.78, 0.18, 0.12)
    _paint(out, (mat == 0) & ((z * 260).astype(int) % 3 == 0), (0.85, 0.55, 0.15))
    inner = mat == 1
    out[inner] = (0.95, 0.88, 0.75)
    _paint(out, inner & ((r * 180).astype(int) % 4 == 0), (0.7, 0.2, 0.15))
    _paint(out, mat == 2, (0.65, 0.55, 0.45))
    return np.clip(out * (0.9 + 0.2 * _BOWL_NOISE(r * 500, z * 500)[:, None]), 0, 1)


# --- wood block (even in x, y and z: invariant under its 180-degree symmetries) -----------

_WOOD_NOISE = ValueNoise(501)


def _block_albedo(p, n, mat):
    ax, ay, az = np.abs(p[:, 0]), np.abs(p[:, 1]), np.abs(p[:, 2])
    warp = _WOOD_NOISE.fbm(az * 40, (ax + ay) * 60)
    ring = 0.5 + 0.5 * np.sin(2 * np.pi * (np.hypot(ax + 0.2, ay + 0.1) / 0.006 + 3.0 * warp))
    fine = _WOOD_NOISE(az * 900, (ax + ay) * 120)
    shade = (0.78 + 0.14 * ring + 0.08 * fine)[:, None]
    return np.clip(np.array([0.8, 0.6, 0.38], np.float32) * shade, 0, 1).astype(np.float32)


# --- drill (parts: 0 housing, 1 handle, 2 battery, 3 chuck, 4 bit) ----------------------

_DRILL_TEXT = _table(601)
DRILL_BATTERY_BAND_Z = -0.069   # model z below which the battery carries a red band on its +y face
_DRILL_NOISE = ValueNoise(602)


def _drill_albedo(p, n, mat):
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    out = np.empty((len(p), 3), np.float32)
    out[:] = (0.92, 0.7, 0.08)
    housing = mat == 0
    _paint(out, housing & (x > 0.005), (0.08, 0.08, 0.08))
    left = housing & (n[:, 1] > 0.6)
    _paint(out, left & text_mask(x, z, (-0.078, 0.04, -0.01, 0.068), 0.008, _DRILL_TEXT), (0.05, 0.05, 0.05))
    right = housing & (n[:, 1] < -0.6)
    _paint(out, right & (((x + z) * 160).astype(int) % 2 == 0) & (x < -0.02), (0.75, 0.1, 0.08))
    handle = mat == 1
    out[handle] = (0.1, 0.1, 0.1)
    _paint(out, handle & ((z * 300).astype(int) % 3 == 0) & (x < -0.0), (0.25, 0.25, 0.25))
    battery = mat == 2
    out[battery] = (0.22, 0.22, 0.24)
    _paint(out, battery & (n[:, 0] > 0.9), (0.92, 0.7, 0.08))
    _paint(out, battery & (n[:, 1] > 0.9) & (z < DRILL_BATTERY_BAND_Z), (0.75, 0.1, 0.08))
    chuck = mat == 3
    out[chuck] = (0.15, 0.15, 0.16)
    _paint(out, chuck & ((x * 500).astype(int) % 2 == 0), (0.35, 0.35, 0.37))
    _paint(out, mat == 4, (0.7, 0.7, 0.72))
    return np.clip(out * (0.9 + 0.2 * _DRILL_NOISE(x * 400 + y * 200, z * 400)[:, None]), 0, 1)


ALBEDO: dict[str, AlbedoFn] = {"box": _box_albedo, "can": _can_albedo, "mug": _mug_albedo,
                               "bowl": _bowl_albedo, "block": _block_albedo, "drill": _drill_albedo}
