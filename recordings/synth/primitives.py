"""Mesh primitives for the procedural objects: subdivided boxes, surfaces of revolution and
swept tubes.

Lengths are metres in the model frame. Every :class:`Part` carries unit outward vertex
normals, faces wound counter-clockwise seen from outside, and one material id that the
object's texture function uses to pick its pattern.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional, Sequence

import numpy as np

__all__ = ["Part", "box_parts", "lathe", "tube", "merge_parts", "ROT_Z_TO_X"]

# Proper rotation (about y by +90 degrees) that maps the z axis onto the x axis.
ROT_Z_TO_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


@dataclass
class Part:
    """One surface piece of an object. ``keep``, when set, maps (N, 3) surface points to a
    (N,) bool mask of those not hidden inside another part (used for evaluation points)."""
    vertices: np.ndarray   # (V, 3) float64, metres
    normals: np.ndarray    # (V, 3) float64, unit, outward
    faces: np.ndarray      # (F, 3) int64
    material: int
    keep: Optional[Callable[[np.ndarray], np.ndarray]] = None

    def transformed(self, R: np.ndarray, t: Sequence[float]) -> "Part":
        """The part moved by rotation ``R`` (3x3) then translation ``t`` (metres)."""
        return replace(self, vertices=self.vertices @ R.T + np.asarray(t, float), normals=self.normals @ R.T)


def _finish(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, material: int) -> Part:
    """Drop degenerate faces and wind every face so its geometric normal agrees with its
    vertex normals."""
    faces = np.asarray(faces, np.int64)
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    faces, n = faces[area2 > 1e-14], n[area2 > 1e-14]
    flip = np.einsum("ij,ij->i", n, normals[faces].sum(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    nn = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return Part(np.ascontiguousarray(vertices, float), nn, faces, int(material))


def _grid_faces(rows: int, cols: int, wrap_cols: bool = False) -> np.ndarray:
    """Two triangles per cell of a (rows, cols) vertex grid stored row-major."""
    r, c = np.meshgrid(np.arange(rows - 1), np.arange(cols if wrap_cols else cols - 1), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % cols
    a, b, d, e = r * cols + c, r * cols + c1, (r + 1) * cols + c1, (r + 1) * cols + c
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, e], 1)])


def box_parts(size: Sequence[float], cells_per_m: float = 80.0, materials: Sequence[int] = (0, 1, 2, 3, 4, 5),
              centre: Sequence[float] = (0.0, 0.0, 0.0)) -> list[Part]:
    """Six subdivided faces of an axis-aligned box of ``size`` (sx, sy, sz) metres around
    ``centre``; face k (order +x, -x, +y, -y, +z, -z) gets ``materials[k]``."""
    size = np.asarray(size, float)
    parts = []
    for k, (axis, sign) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1), (2, 1), (2, -1)]):
        b, c = (axis + 1) % 3, (axis + 2) % 3
        nb = max(2, int(np.ceil(size[b] * cells_per_m)) + 1)
        nc = max(2, int(np.ceil(size[c] * cells_per_m)) + 1)
        gb, gc = np.meshgrid(np.linspace(-size[b] / 2, size[b] / 2, nb),
                             np.linspace(-size[c] / 2, size[c] / 2, nc), indexing="ij")
        v = np.zeros((nb * nc, 3))
        v[:, axis] = sign * size[axis] / 2
        v[:, b], v[:, c] = gb.ravel(), gc.ravel()
        n = np.zeros_like(v)
        n[:, axis] = sign
        parts.append(_finish(v + np.asarray(centre, float), n, _grid_faces(nb, nc), materials[k]))
    return parts


def lathe(profile_rz: Sequence[Sequence[float]], segments: int, material: int) -> Part:
    """Revolve a polyline of (r, z) points (metres) about the model z axis.

    Walk the profile with the outside on the right (up the outer wall, down an inner
    wall): the outward normal of a segment with tangent (dr, dz) is (dz, -dr). Normals are
    smooth along the profile; start a new part for a hard edge.
    """
    p = np.asarray(profile_rz, float)
    d = np.diff(p, axis=0)
    seg_n = np.stack([d[:, 1], -d[:, 0]], 1)
    seg_n /= np.linalg.norm(seg_n, axis=1, keepdims=True)
    vn = np.zeros_like(p)
    vn[:-1] += seg_n
    vn[1:] += seg_n
    vn /= np.linalg.norm(vn, axis=1, keepdims=True)
    th = 2 * np.pi * np.arange(segments) / segments
    ct, st = np.cos(th), np.sin(th)
    v = np.stack([p[:, :1] * ct, p[:, :1] * st, np.repeat(p[:, 1:], segments, 1)], -1).reshape(-1, 3)
    n = np.stack([vn[:, :1] * ct, vn[:, :1] * st, np.repeat(vn[:, 1:], segments, 1)], -1).reshape(-1, 3)
    return _finish(v, n, _grid_faces(len(p), segments, wrap_cols=True), material)


def tube(path: np.ndarray, radius: float, segments: int, material: int,
         ref: Sequence[float] = (0.0, 1.0, 0.0)) -> Part:
    """A circular tube of ``radius`` metres swept along ``path`` (P, 3) metres; ``ref`` is a
    direction never parallel to the path, used to orient the cross-sections. Open ends."""
    path = np.asarray(path, float)
    tan = np.gradient(path, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    ref = np.asarray(ref, float)
    nrm = ref - (tan @ ref)[:, None] * tan
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    bin_ = np.cross(tan, nrm)
    th = 2 * np.pi * np.arange(segments) / segments
    dirs = np.cos(th)[None, :, None] * nrm[:, None] + np.sin(th)[None, :, None] * bin_[:, None]
    v = (path[:, None] + radius * dirs).reshape(-1, 3)
    return _finish(v, dirs.reshape(-1, 3), _grid_faces(len(path), segments, wrap_cols=True), material)


def merge_parts(parts: Sequence[Part]):
    """Concatenate parts: (vertices (V,3), normals (V,3), faces (F,3), face_material (F,),
    face_part (F,))."""
    vs, ns, fs, ms, ps = [], [], [], [], []
    off = 0
    for k, p in enumerate(parts):
        vs.append(p.vertices)
        ns.append(p.normals)
        fs.append(p.faces + off)
        ms.append(np.full(len(p.faces), p.material, np.int64))
        ps.append(np.full(len(p.faces), k, np.int64))
        off += len(p.vertices)
    return (np.concatenate(vs), np.concatenate(ns), np.concatenate(fs), np.concatenate(ms), np.concatenate(ps))
