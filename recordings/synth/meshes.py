"""Object models from a folder of real meshes: the YCB-Video layout and BOP ``models/``.

* YCB-Video: ``<models>/NNN_name/textured_simple.obj`` (+ ``.mtl``), optional
  ``texture_map.png`` (OBJ UV convention: row = (1 - v) * height) and ``points.xyz`` (the
  evaluation points). Indices follow ``classes.txt`` beside the models folder when there
  is one (so they equal the converted YCB-Video recordings'), else the sorted folder names.
* BOP: ``<models>/obj_NNNNNN.ply`` in millimetres with ``models_info.json``; vertex
  colours are used as texture where the file has them.

Model frames are the meshes' own (metres). Objects without a texture get a randomised
appearance per scene (:func:`random_appearance`), around their known colours where a colour
prior names them (:func:`load_colour_prior`). Stable resting poses come from trimesh.
"""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Optional

import cv2
import numpy as np
from scipy.spatial import ConvexHull
from scipy.spatial.distance import pdist

from ..catalogue import Catalogue, Symmetry, read_xyz
from ..errors import ConversionError
from .objects import ObjectModel

__all__ = ["MeshSet", "load_mesh_set", "load_colour_prior", "random_appearance", "stable_rotations", "MeshError"]

log = logging.getLogger(__name__)

_YCB_MESH = "textured_simple.obj"
_MAX_POINTS = 2620          # evaluation points kept per object (YCB-Video's points.xyz has 2620)


class MeshError(ConversionError):
    """A mesh folder or one of its files is missing or unreadable (the message names it)."""


@dataclass(frozen=True)
class MeshSet:
    """All objects of one models folder: ``models`` in catalogue order, the full
    ``catalogue`` (every object of the folder, with meshes) and the names without texture."""
    root: str
    models: tuple[ObjectModel, ...]
    catalogue: Catalogue
    untextured: tuple[str, ...]

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.models]

    def model(self, name: str) -> ObjectModel:
        for m in self.models:
            if m.name == name:
                return m
        raise MeshError(f"{self.root}: no object {name!r}; the folder has {', '.join(self.names)}")


def _load_trimesh(path: str, scale: float = 1.0):
    import trimesh
    if not os.path.isfile(path):
        raise MeshError(f"{path}: missing")
    try:
        m = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    except Exception as e:                                     # trimesh raises many kinds
        raise MeshError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise MeshError(f"{path}: the mesh has no faces")
    if scale != 1.0:
        m.vertices = np.asarray(m.vertices) * scale
    return m


def _texture_file(folder: str) -> Optional[str]:
    """texture_map.png, or the map_Kd of the .mtl, where the file exists."""
    cand = [os.path.join(folder, "texture_map.png")]
    mtl = os.path.join(folder, _YCB_MESH + ".mtl")
    if os.path.isfile(mtl):
        for line in open(mtl, errors="replace"):
            if line.strip().startswith("map_Kd"):
                cand.append(os.path.join(folder, line.split(None, 1)[1].strip()))
    return next((c for c in cand if os.path.isfile(c)), None)


MAX_FACES_OFF_ATLAS = 0.05     # a texture whose atlas background gets more of the faces does not fit
_EMPTY_TEXEL = 0               # an atlas texel this dark in every channel is unused background (pure black:
                               # a dark object's own texels, the clamps' 1-6, are colour)


def _load_texture(path: str, uv: Optional[np.ndarray] = None, faces: Optional[np.ndarray] = None) -> Optional[np.ndarray]:
    """RGB uint8 atlas (background padded, :func:`_pad_atlas`), or None with a warning when it
    cannot be loaded or, given the mesh's ``uv`` (V, 2) and ``faces`` (F, 3), does not fit them
    (:func:`faces_off_atlas` above :data:`MAX_FACES_OFF_ATLAS`: an atlas of another UV unwrap)."""
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None or img.size == 0:
        log.warning("%s: texture cannot be loaded; the object renders untextured", path)
        return None
    rgb = np.ascontiguousarray(img[:, :, ::-1])
    if uv is not None and faces is not None:
        off = faces_off_atlas(rgb, uv, faces)
        if off > MAX_FACES_OFF_ATLAS:
            log.warning("%s: %.0f%% of the mesh's faces map onto the atlas' empty background (at most %.0f%% "
                        "expected): the texture does not fit this mesh's UVs (an atlas of another unwrap); the "
                        "object counts as untextured (a randomised appearance in renders, no colours in catalogues)",
                        path, 100 * off, 100 * MAX_FACES_OFF_ATLAS)
            return None
    return _pad_atlas(rgb)


def faces_off_atlas(texture: np.ndarray, uv: np.ndarray, faces: np.ndarray, black: int = _EMPTY_TEXEL) -> float:
    """Fraction of the faces whose UV centroid (OBJ convention) lands on the atlas' empty
    (black) background: ~0 for a texture made for these UVs, about the background's share of
    the atlas for one of another unwrap (5 of the 8 ycbv-sample textures: 16-48 %)."""
    if len(faces) == 0:
        return 0.0
    rows, cols = _texels(texture.shape, np.asarray(uv, np.float64)[np.asarray(faces)].mean(axis=1))
    return float(np.mean(texture[rows, cols].max(axis=-1) <= black))


def _pad_atlas(texture: np.ndarray, black: int = _EMPTY_TEXEL) -> np.ndarray:
    """Fill the atlas' unused black background with the median used colour, so UVs that land
    outside their island (a decimated mesh's faces at island borders, at most
    :data:`MAX_FACES_OFF_ATLAS` of them) do not render black."""
    empty = texture.max(axis=2) <= black
    if not empty.any() or empty.all():
        return texture
    out = texture.copy()
    out[empty] = np.median(texture[~empty][::7], axis=0).astype(np.uint8)
    return out


def _texels(shape: tuple, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the nearest texels of texture coordinates ``uv`` (N, 2) in an atlas of
    ``shape`` (OBJ convention: row = (1 - v) * height; wrapped)."""
    h, w = shape[:2]
    u = np.mod(uv[:, 0], 1.0)
    v = np.mod(uv[:, 1], 1.0)
    return np.minimum(((1.0 - v) * h).astype(np.int64), h - 1), np.minimum((u * w).astype(np.int64), w - 1)


def texture_lookup(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) float32 in [0, 1] at texture coordinates ``uv`` (N, 2) (OBJ convention,
    wrapped), nearest texel."""
    rows, cols = _texels(texture.shape, uv)
    return texture[rows, cols].astype(np.float32) * np.float32(1 / 255)


def textured_vertex_colours(folder: str, mesh) -> Optional[np.ndarray]:
    """(V, 3) uint8 colours of the mesh's vertices from the texture of a YCB-Video object
    folder (``texture_map.png`` or the .mtl's map_Kd), or None without texture or UVs."""
    uv = getattr(mesh.visual, "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        return None
    uv = np.asarray(uv, np.float64)
    tex_file = _texture_file(folder)
    texture = _load_texture(tex_file, uv, mesh.faces) if tex_file else None
    if texture is None:
        return None
    return np.round(255 * texture_lookup(texture, uv)).astype(np.uint8)


def _grey_albedo(p, n, mat):
    return np.full((len(p), 3), 0.6, np.float32)


def _model(index: int, name: str, mesh, points: np.ndarray, symmetry: Symmetry, uv: Optional[np.ndarray],
           texture: Optional[np.ndarray], colors: Optional[np.ndarray]) -> ObjectModel:
    V = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    N = np.asarray(mesh.vertex_normals, np.float64)
    if colors is None:
        colors = (np.round(255 * texture_lookup(texture, uv)).astype(np.uint8) if texture is not None
                  else np.full((len(V), 3), 153, np.uint8))
    hull_src = points if len(points) >= 4 else V
    diameter = float(pdist(hull_src[ConvexHull(hull_src).vertices]).max())
    xy = V[:, :2]
    footprint = xy[ConvexHull(xy).vertices]
    rots = stable_rotations(mesh)
    arrays = [V, N, F, colors, points, footprint] + ([uv] if uv is not None else [])
    for a in arrays:
        a.flags.writeable = False
    return ObjectModel(index, name, V, N, F, np.zeros(len(F), np.int64), _grey_albedo, symmetry, points, colors,
                       diameter, footprint, float(V[:, 2].min()), uv=uv, texture=texture, rest_poses=rots)


def stable_rotations(mesh, min_probability: float = 0.03, max_poses: int = 8) -> tuple:
    """Resting rotations of ``mesh`` on a plane (tuple of ((3, 3) R_support_model, probability),
    the probabilities renormalised): trimesh's quasi-static stable poses."""
    import trimesh
    try:
        T, prob = trimesh.poses.compute_stable_poses(mesh)
    except Exception as e:                                     # degenerate hulls
        log.warning("stable poses failed (%s); objects rest upright", e)
        return ((np.eye(3), 1.0),)
    keep = [k for k in np.argsort(-prob)[:max_poses] if prob[k] >= min_probability] or [int(np.argmax(prob))]
    p = prob[keep] / prob[keep].sum()
    return tuple((np.asarray(T[k][:3, :3], float), float(pk)) for k, pk in zip(keep, p))


def _ycb_names(models_dir: str) -> list[str]:
    """Object names of a YCB-layout folder: classes.txt beside it (its order), else every
    sub-folder (sorted); each must hold textured_simple.obj."""
    root = os.path.dirname(os.path.abspath(models_dir.rstrip("/")))
    classes = os.path.join(root, "classes.txt")
    folders = sorted(d for d in os.listdir(models_dir) if os.path.isdir(os.path.join(models_dir, d)))
    if not any(os.path.exists(os.path.join(models_dir, d, _YCB_MESH)) for d in folders):
        return []
    names = [l.strip() for l in open(classes) if l.strip()] if os.path.isfile(classes) else folders
    for n in names:
        path = os.path.join(models_dir, n, _YCB_MESH)
        if not os.path.isfile(path):
            where = f" (listed in {classes})" if os.path.isfile(classes) else ""
            raise MeshError(f"{path}: missing or not a file{where}; every object folder needs its mesh")
    return names


def _ycb_symmetry(name: str, points: np.ndarray) -> Symmetry:
    from ..ycbv import SYMMETRIC_POSECNN
    from ..symmetry_fit import fit_symmetry
    if name not in SYMMETRIC_POSECNN:
        return Symmetry("none")
    sym = fit_symmetry(points)
    return sym if sym.kind != "none" else Symmetry("discrete", ())


@lru_cache(maxsize=8)
def load_mesh_set(models_dir: str) -> MeshSet:
    """Load every object of a YCB-Video or BOP models folder (cached per path; the arrays are
    shared, do not modify them). Raises :class:`MeshError` naming the bad file."""
    models_dir = os.path.abspath(models_dir)
    if not os.path.isdir(models_dir):
        raise MeshError(f"{models_dir}: not a folder (expected a YCB-Video or BOP models folder)")
    entries = os.listdir(models_dir)
    models, untextured = [], []
    if any(e.startswith("obj_") and e.endswith(".ply") for e in entries) or "models_info.json" in entries:
        from ..convert_bop import bop_catalogue
        cat = bop_catalogue(models_dir, with_meshes=False)
        for o in cat:
            ply = os.path.join(models_dir, f"obj_{o.index:06d}.ply")
            mesh = _load_trimesh(ply, scale=1e-3)
            colors = None
            vc = getattr(mesh.visual, "vertex_colors", None)
            if getattr(mesh.visual, "kind", None) == "vertex" and vc is not None and len(vc) == len(mesh.vertices):
                colors = np.ascontiguousarray(np.asarray(vc)[:, :3], dtype=np.uint8)
            else:
                untextured.append(o.name)
            if o.points is None:
                raise MeshError(f"{ply}: no points")
            models.append(_model(o.index, o.name, mesh, o.points, o.symmetry, None, None, colors))
    else:
        names = _ycb_names(models_dir)
        if not names:
            raise MeshError(f"{models_dir}: no <name>/{_YCB_MESH} and no obj_*.ply (expected a YCB-Video or BOP "
                            "models folder)")
        for i, name in enumerate(names, start=1):
            folder = os.path.join(models_dir, name)
            mesh = _load_trimesh(os.path.join(folder, _YCB_MESH))
            pfile = os.path.join(folder, "points.xyz")
            if os.path.exists(pfile):
                points = read_xyz(pfile, MeshError)
            else:
                points = np.asarray(mesh.sample(_MAX_POINTS, seed=i), float)  # area-weighted surface points
            uv = getattr(mesh.visual, "uv", None)
            uv = None if uv is None or len(uv) != len(mesh.vertices) else np.asarray(uv, np.float64)
            tex_file = _texture_file(folder) if uv is not None else None
            texture = _load_texture(tex_file, uv, mesh.faces) if tex_file else None
            if texture is None:
                untextured.append(name)
            models.append(_model(i, name, mesh, points, _ycb_symmetry(name, points), uv, texture, None))
    if untextured:
        log.warning("%s: %d of %d objects have no texture and get a randomised appearance per scene: %s",
                    models_dir, len(untextured), len(models), ", ".join(untextured))
    cat = Catalogue([m.info() for m in models])
    return MeshSet(models_dir, tuple(models), cat, tuple(untextured))


# --- randomised appearance of untextured objects ------------------------------------------

def _hsv(rng: np.random.Generator) -> np.ndarray:
    h = rng.uniform(0, 180)
    s = rng.uniform(0.0, 1.0) ** 0.7 * 255
    v = rng.uniform(0.15, 0.95) * 255
    rgb = cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0]
    return rgb.astype(np.float32) / 255


def _jittered(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A known sRGB colour (3,) uint8 as albedo (3,) in [0, 1], its hue turned by up to 6 %
    of the circle, saturation x0.75-1.15 and value x0.7-1.25 (print, wear, another batch)."""
    h, s, v = cv2.cvtColor(np.uint8([[rgb]]), cv2.COLOR_RGB2HSV)[0, 0].astype(np.float64)
    h = (h + rng.uniform(-11, 11)) % 180
    s = np.clip(s * rng.uniform(0.75, 1.15), 0, 255)
    v = np.clip(v * rng.uniform(0.7, 1.25), 0, 255)
    out = cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2RGB)[0, 0]
    return out.astype(np.float32) / 255


def load_colour_prior(path: str) -> dict[str, np.ndarray]:
    """Known colours of untextured objects from a TOML file: a table per object name with
    ``colours = [[r, g, b], ...]`` (sRGB, 0-255; the first is the main colour, a second
    one its bands). Returns name -> (k, 3) uint8. Raises :class:`MeshError` naming the
    file and key."""
    from configuration import read_toml
    out = {}
    for name, table in read_toml(path, MeshError).items():
        cols = table.get("colours") if isinstance(table, dict) else None
        ok = isinstance(cols, list) and len(cols) >= 1 and all(
            isinstance(c, list) and len(c) == 3 and all(type(v) is int and 0 <= v <= 255 for v in c) for c in cols)
        if not ok:
            raise MeshError(f"{path}: {name}.colours: expected a list of [r, g, b] colours, integers 0-255")
        out[name] = np.asarray(cols, np.uint8)
    return out


def random_appearance(model: ObjectModel, rng: np.random.Generator, colours: Optional[np.ndarray] = None) -> ObjectModel:
    """``model`` with a random appearance for one scene: a base colour, up to two bands of a
    second colour across a random model axis and a little value noise. ``colours`` ((k, 3)
    uint8, the object's known colours): the base and band colours are the first and second
    of those (the first again for an object of one colour), jittered, instead of random ones.
    Its texture, if any, is dropped."""
    if colours is None:
        base, second = _hsv(rng), _hsv(rng)
    else:
        base = _jittered(colours[0], rng)
        second = _jittered(colours[min(1, len(colours) - 1)], rng)     # one known colour: bands of a shade of it
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    proj = model.vertices @ axis
    lo, hi = float(proj.min()), float(proj.max())
    n_bands = int(rng.integers(0, 3))
    bands = [np.sort(rng.uniform(lo, hi, 2)) for _ in range(n_bands)]
    freq = rng.uniform(20, 120)
    amp = np.float32(rng.uniform(0.0, 0.12))
    phase = rng.uniform(0, 2 * np.pi, 3)

    def albedo(p: np.ndarray, n: np.ndarray, mat: np.ndarray) -> np.ndarray:
        s = p @ axis
        out = np.broadcast_to(base, (len(p), 3)).copy()
        for a, b in bands:
            out[(s >= a) & (s <= b)] = second
        wob = np.sin(freq * p[:, 0] + phase[0]) * np.sin(freq * p[:, 1] + phase[1]) * np.sin(freq * p[:, 2] + phase[2])
        out *= (1 + amp * wob.astype(np.float32))[:, None]
        return np.clip(out, 0, 1).astype(np.float32)

    return replace(model, albedo=albedo, texture=None, uv=None)
