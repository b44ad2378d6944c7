"""A vectorised numpy z-buffer triangle rasteriser (pinhole camera, no per-triangle loop).

Pixel (row i, column j) is sampled at its centre, image coordinates (u, v) = (j, i) in the
OpenCV convention of ``K``. Triangles are culled when back-facing or closer than ``near``;
each triangle row becomes one span (the interval where all barycentrics are >= 0), spans
expand into fragments, and the nearest fragment per pixel wins through one
``np.minimum.at`` over packed (depth, face) keys. Depth is interpolated exactly (1/z is affine in the image), barycentrics are
perspective-correct.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Raster", "rasterize"]

_FACE_BITS = 24
_NO_HIT = np.iinfo(np.int64).max


@dataclass
class Raster:
    """The covered pixels of one rasterisation (M of them).

    pixels: (M,) int64 flat row-major pixel indices; faces: (M,) int64 index of the winning
    face; depth: (M,) float64 camera z in metres; bary: (M, 3) float64 perspective-correct
    barycentric weights of the face's three vertices.
    """
    pixels: np.ndarray
    faces: np.ndarray
    depth: np.ndarray
    bary: np.ndarray


def rasterize(vertices_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int,
              near: float = 0.02) -> Raster:
    """Rasterise triangles ``faces`` (F, 3) over ``vertices_cam`` (V, 3), metres, camera frame
    (x right, y down, z forward), with intrinsics ``K`` (3x3) into a ``width`` x ``height``
    image. Faces are front-facing when wound counter-clockwise seen from outside."""
    if len(faces) >= 1 << _FACE_BITS:
        raise ValueError(f"rasterize: {len(faces)} faces exceed the packed-key limit {1 << _FACE_BITS}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tri = vertices_cam[faces]                                   # (F, 3, 3)
    z = tri[:, :, 2]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    keep = (z.min(axis=1) > near) & (np.einsum("ij,ij->i", n, tri[:, 0]) < 0)
    fidx = np.nonzero(keep)[0]
    tri, z = tri[fidx], z[fidx]
    u = fx * tri[:, :, 0] / z + cx
    v = fy * tri[:, :, 1] / z + cy
    x0 = np.maximum(np.ceil(u.min(axis=1)), 0).astype(np.int64)
    x1 = np.minimum(np.floor(u.max(axis=1)), width - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(v.min(axis=1)), 0).astype(np.int64)
    y1 = np.minimum(np.floor(v.max(axis=1)), height - 1).astype(np.int64)
    area = (u[:, 1] - u[:, 0]) * (v[:, 2] - v[:, 0]) - (v[:, 1] - v[:, 0]) * (u[:, 2] - u[:, 0])
    ok = (x1 >= x0) & (y1 >= y0) & (np.abs(area) > 1e-12)
    sel = np.nonzero(ok)[0]
    fidx, u, v, z, area = fidx[sel], u[sel], v[sel], z[sel], area[sel]
    x0, x1, y0, y1 = x0[sel], x1[sel], y0[sel], y1[sel]

    # b1, b2 and 1/z are affine in (px, py): b = a_u * px + a_v * py + a_0 per face
    iz = 1.0 / z
    du1, dv1, du2, dv2 = u[:, 1] - u[:, 0], v[:, 1] - v[:, 0], u[:, 2] - u[:, 0], v[:, 2] - v[:, 0]
    b1u, b1v = dv2 / area, -du2 / area
    b2u, b2v = -dv1 / area, du1 / area
    b1c = -b1u * u[:, 0] - b1v * v[:, 0]
    b2c = -b2u * u[:, 0] - b2v * v[:, 0]
    d1, d2 = iz[:, 1] - iz[:, 0], iz[:, 2] - iz[:, 0]
    izu, izv, izc = d1 * b1u + d2 * b2u, d1 * b1v + d2 * b2v, iz[:, 0] + d1 * b1c + d2 * b2c

    # one span per (face, row): the x interval where b0, b1, b2 >= 0
    rows = y1 - y0 + 1
    rf = np.repeat(np.arange(len(sel)), rows)
    ry = (np.repeat(y0 - np.cumsum(rows) + rows, rows) + np.arange(int(rows.sum()))).astype(np.float64)
    lo = np.full(len(rf), -np.inf)
    hi = np.full(len(rf), np.inf)
    for au, av, a0 in ((b1u, b1v, b1c), (b2u, b2v, b2c), (-b1u - b2u, -b1v - b2v, 1.0 - b1c - b2c)):
        au, c = au[rf], av[rf] * ry + a0[rf]
        with np.errstate(divide="ignore", invalid="ignore"):
            root = -c / au
        lo = np.where(au > 0, np.maximum(lo, root), lo)
        hi = np.where(au < 0, np.minimum(hi, root), hi)
        hi = np.where((au == 0) & (c < 0), -np.inf, hi)
    xl = np.maximum(np.ceil(lo - 1e-9), x0[rf])
    xr = np.minimum(np.floor(hi + 1e-9), x1[rf])
    n = np.maximum(xr - xl + 1, 0).astype(np.int64)
    keep = n > 0
    rf, ry, xl, n = rf[keep], ry[keep], xl[keep], n[keep]

    # fragments: 1/z runs linearly along each span
    iz0 = izu[rf] * xl + izv[rf] * ry + izc[rf]
    local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    invz = np.repeat(iz0, n) + np.repeat(izu[rf], n) * local
    pix = np.repeat(ry.astype(np.int64) * width + xl.astype(np.int64), n) + local
    zq = np.minimum((1 << 26) / invz, (1 << (62 - _FACE_BITS)) - 1).astype(np.int64)
    key = (zq << _FACE_BITS) | np.repeat(rf, n)
    buf = np.full(width * height, _NO_HIT, np.int64)
    np.minimum.at(buf, pix, key)

    pixels = np.nonzero(buf != _NO_HIT)[0]
    win = buf[pixels] & ((1 << _FACE_BITS) - 1)
    pyw, pxw = np.divmod(pixels, width)
    pxw, pyw = pxw.astype(np.float64), pyw.astype(np.float64)
    b1 = b1u[win] * pxw + b1v[win] * pyw + b1c[win]
    b2 = b2u[win] * pxw + b2v[win] * pyw + b2c[win]
    invz = izu[win] * pxw + izv[win] * pyw + izc[win]
    izw = np.take(iz, win, axis=0)
    bary = np.stack([(1 - b1 - b2) * izw[:, 0], b1 * izw[:, 1], b2 * izw[:, 2]], 1) / invz[:, None]
    return Raster(pixels, fidx[win], 1.0 / invz, bary)
