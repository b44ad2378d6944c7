"""The object catalogue: names, diameters, symmetries, models and evaluation points.

A recording carries its catalogue as the MCAP metadata record ``csa6d.objects`` (JSON in
the ``objects`` field) and, per object, two PLY attachments: ``models/<name>.ply`` (mesh,
metres, model frame) and ``points/<name>.ply`` (evaluation points, metres, model frame).
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from typing import Iterable, Optional

import numpy as np

from .errors import CatalogueError

__all__ = ["Symmetry", "ObjectInfo", "Catalogue", "METADATA_NAME", "FOLDER_INDEX", "read_xyz", "points_to_ply", "ply_to_points",
           "mesh_to_ply", "ply_to_mesh", "symmetry_transforms"]

METADATA_NAME = "csa6d.objects"
CATALOGUE_VERSION = 1
FOLDER_INDEX = "objects.json"      # a catalogue folder: this index + the attachments' files under their names


@dataclass(frozen=True)
class Symmetry:
    """Object symmetry in the model frame.

    kind: "none", "discrete" (``transforms``: list of 4x4 T_obj_obj' in metres, identity
    excluded) or "continuous" (rotation about ``axis`` through ``offset``, metres).
    """
    kind: str = "none"
    transforms: tuple = ()
    axis: tuple = (0.0, 0.0, 1.0)
    offset: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("none", "discrete", "continuous"):
            raise CatalogueError(f"symmetry kind {self.kind!r}: expected none, discrete or continuous")

    @property
    def symmetric(self) -> bool:
        return self.kind != "none"

    def to_json(self) -> dict:
        d: dict = {"kind": self.kind}
        if self.kind == "discrete":
            d["transforms"] = [np.asarray(T, float).reshape(4, 4).tolist() for T in self.transforms]
        if self.kind == "continuous":
            d["axis"] = list(map(float, self.axis))
            d["offset"] = list(map(float, self.offset))
        return d

    @staticmethod
    def from_json(d: dict) -> "Symmetry":
        kind = d.get("kind", "none")
        if kind == "discrete":
            return Symmetry("discrete", tuple(tuple(map(tuple, np.asarray(T, float).reshape(4, 4)))
                                              for T in d.get("transforms", [])))
        if kind == "continuous":
            return Symmetry("continuous", axis=tuple(d.get("axis", (0, 0, 1))), offset=tuple(d.get("offset", (0, 0, 0))))
        return Symmetry(kind)


def symmetry_transforms(sym: Symmetry, n_continuous: int = 36) -> np.ndarray:
    """All symmetry-equivalent transforms (K, 4, 4) including the identity first
    (:func:`geometry.symmetry.symmetry_group`); a continuous symmetry is discretised into
    ``n_continuous`` rotations about its axis."""
    from geometry.symmetry import symmetry_group
    return symmetry_group(sym.transforms if sym.kind == "discrete" else (),
                          sym.axis if sym.kind == "continuous" else None, sym.offset, n_continuous)


@dataclass
class ObjectInfo:
    """One object class. ``index`` is 1-based and is the value of its pixels in label images."""
    index: int
    name: str
    diameter: float  # metres
    symmetry: Symmetry = field(default_factory=Symmetry)
    points: Optional[np.ndarray] = None          # (N, 3) evaluation points, metres, model frame
    mesh_vertices: Optional[np.ndarray] = None   # (V, 3) metres
    mesh_faces: Optional[np.ndarray] = None      # (F, 3) int
    mesh_colors: Optional[np.ndarray] = None     # (V, 3) uint8, optional

    def to_json(self) -> dict:
        return {"index": self.index, "name": self.name, "diameter": float(self.diameter),
                "symmetry": self.symmetry.to_json()}


class Catalogue:
    """Ordered collection of :class:`ObjectInfo`, addressable by name or 1-based index."""

    def __init__(self, objects: Iterable[ObjectInfo]):
        self.objects = sorted(objects, key=lambda o: o.index)
        self._by_name = {o.name: o for o in self.objects}
        self._by_index = {o.index: o for o in self.objects}
        if len(self._by_name) != len(self.objects) or len(self._by_index) != len(self.objects):
            raise CatalogueError("catalogue has duplicate object names or indices")

    def __len__(self):
        return len(self.objects)

    def __iter__(self):
        return iter(self.objects)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def by_name(self, name: str) -> ObjectInfo:
        try:
            return self._by_name[name]
        except KeyError:
            raise CatalogueError(f"object {name!r} is not in the catalogue (known: {', '.join(self.names)})") from None

    def by_index(self, index: int) -> ObjectInfo:
        try:
            return self._by_index[int(index)]
        except KeyError:
            raise CatalogueError(f"object index {index} is not in the catalogue") from None

    def subset(self, names: Iterable[str]) -> "Catalogue":
        return Catalogue([self.by_name(n) for n in names])

    # --- MCAP metadata form -------------------------------------------------------------
    def metadata(self) -> dict[str, str]:
        return {"version": str(CATALOGUE_VERSION),
                "objects": json.dumps([o.to_json() for o in self.objects])}

    @staticmethod
    def from_metadata(md: dict[str, str], attachments: Optional[dict[str, bytes]] = None) -> "Catalogue":
        try:
            entries = json.loads(md["objects"])
        except (KeyError, json.JSONDecodeError) as e:
            raise CatalogueError(f"metadata record {METADATA_NAME!r} has no valid 'objects' JSON: {e}") from None
        attachments = attachments or {}
        objs = []
        for e in entries:
            o = ObjectInfo(int(e["index"]), e["name"], float(e["diameter"]), Symmetry.from_json(e.get("symmetry", {})))
            if f"points/{o.name}.ply" in attachments:
                o.points = ply_to_points(attachments[f"points/{o.name}.ply"])
            if f"models/{o.name}.ply" in attachments:
                o.mesh_vertices, o.mesh_faces, o.mesh_colors = ply_to_mesh(attachments[f"models/{o.name}.ply"])
            objs.append(o)
        return Catalogue(objs)

    # --- folder form (a model set's catalogue/) ------------------------------------------------
    def write_folder(self, folder: str) -> None:
        """Write ``objects.json`` (the metadata's entries) and every attachment as a file under
        its name (``models/<name>.ply``, ``points/<name>.ply``) into ``folder``."""
        import os
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, FOLDER_INDEX), "w") as f:
            json.dump({"version": CATALOGUE_VERSION, "objects": [o.to_json() for o in self.objects]}, f, indent=1)
            f.write("\n")
        for name, data in self.attachments().items():
            os.makedirs(os.path.dirname(os.path.join(folder, name)), exist_ok=True)
            with open(os.path.join(folder, name), "wb") as f:
                f.write(data)

    @staticmethod
    def from_folder(folder, names: Optional[Iterable[str]] = None) -> "Catalogue":
        """The catalogue of a folder written by :meth:`write_folder` (``folder``: a path or an
        importlib.resources Traversable); ``names``: only these objects (their indices kept)."""
        from pathlib import Path
        root = Path(folder) if isinstance(folder, str) else folder
        index = root / FOLDER_INDEX
        try:
            d = json.loads(index.read_text())
            entries = d["objects"]
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CatalogueError(f"{index}: not a catalogue index ({type(e).__name__}: {e})") from None
        wanted = None if names is None else list(names)
        if wanted is not None:
            known = [e.get("name") for e in entries]
            missing = [n for n in wanted if n not in known]
            if missing:
                raise CatalogueError(f"{root}: no object {', '.join(map(repr, missing))} (known: {', '.join(known)})")
            entries = [e for e in entries if e.get("name") in wanted]
        attachments = {}
        for e in entries:
            for kind in ("models", "points"):
                f = root / kind / f"{e['name']}.ply"
                if f.is_file():
                    attachments[f"{kind}/{e['name']}.ply"] = f.read_bytes()
        return Catalogue.from_metadata({"objects": json.dumps(entries)}, attachments)

    def attachments(self) -> dict[str, bytes]:
        out = {}
        for o in self.objects:
            if o.points is not None:
                out[f"points/{o.name}.ply"] = points_to_ply(o.points)
            if o.mesh_vertices is not None and o.mesh_faces is not None:
                out[f"models/{o.name}.ply"] = mesh_to_ply(o.mesh_vertices, o.mesh_faces, o.mesh_colors)
        return out


# --- point files ------------------------------------------------------------------------------

def read_xyz(path: str, error: type = CatalogueError) -> np.ndarray:
    """A points file (YCB-Video ``points.xyz``: lines ``x y z`` in metres) -> (N, 3) float64;
    ``error``: the exception raised, naming the file, when it cannot be read or is not that."""
    try:
        pts = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as e:
        raise error(f"{path}: cannot parse points ({e}); expected lines 'x y z' in metres") from None
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 4 or not np.all(np.isfinite(pts)):
        raise error(f"{path}: expected at least 4 lines of 3 finite numbers (x y z, metres), got shape {pts.shape}")
    return pts


# --- PLY (binary little endian) -------------------------------------------------------------

def points_to_ply(points: np.ndarray) -> bytes:
    """(N, 3) float points -> binary PLY bytes (float64 to keep values exact)."""
    p = np.ascontiguousarray(points, dtype="<f8")
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(p)}\nproperty double x\nproperty double y\nproperty double z\nend_header\n")
    return head.encode() + p.tobytes()


def ply_to_points(data: bytes) -> np.ndarray:
    """Read the vertices of a PLY file (any format trimesh reads) as (N, 3) float64."""
    v, _, _ = _read_ply(data)
    return v


def mesh_to_ply(vertices: np.ndarray, faces: np.ndarray, colors: Optional[np.ndarray] = None) -> bytes:
    """A triangle mesh -> binary PLY bytes in the layout trimesh writes: vertices float32 x, y,
    z (+ uchar red, green, blue, alpha 255 with ``colors`` (N, 3) uint8), faces as ``list uchar
    int``. Written with numpy: importing trimesh costs a stage process 0.6-1 s at start-up."""
    v = np.asarray(vertices, float)
    f = np.asarray(faces, np.int64)
    if f.size == 0:
        f = f.reshape(0, 3)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"mesh_to_ply: vertices (N, 3) and triangles (M, 3) expected, got {v.shape} and {f.shape}")
    props = [("x", "float"), ("y", "float"), ("z", "float")]          # (name, PLY type)
    if colors is not None:
        props += [("red", "uchar"), ("green", "uchar"), ("blue", "uchar"), ("alpha", "uchar")]
    rec = np.zeros(len(v), np.dtype([(k, _PLY_TYPES[t]) for k, t in props]))
    rec["x"], rec["y"], rec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if colors is not None:
        c = np.asarray(colors, np.uint8).reshape(len(v), -1)
        rec["red"], rec["green"], rec["blue"], rec["alpha"] = c[:, 0], c[:, 1], c[:, 2], 255
    tri = np.zeros(len(f), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    tri["n"], tri["i"] = 3, f
    head = ("ply\nformat binary_little_endian 1.0\n" f"element vertex {len(v)}\n"
            + "".join(f"property {t} {k}\n" for k, t in props)
            + f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    return head.encode() + rec.tobytes() + tri.tobytes()


def ply_to_mesh(data: bytes):
    return _read_ply(data)


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
              "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
              "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
_TRIMESH_GREY = np.array([102, 102, 102], np.uint8)   # the vertex colour trimesh's loader gives a mesh without any


def _read_binary_ply(data: bytes):
    """(vertices, faces, colours) of a binary little-endian PLY holding a vertex element (x, y,
    z and optionally red, green, blue, alpha among scalar properties) and optionally a triangle
    face element (one ``list uchar int vertex_indices``), read with numpy: the layout this
    module and trimesh write. None for anything else (the caller falls back to trimesh)."""
    if not data.startswith(b"ply\nformat binary_little_endian 1.0\n") or b"end_header\n" not in data[:4096]:
        return None
    end = data.index(b"end_header\n") + len(b"end_header\n")
    elements: list[list] = []           # [name, count, [(property, dtype)] or ("list", count dtype, item dtype)]
    for line in data[:end].decode("ascii", "replace").splitlines()[2:-1]:
        w = line.split()
        if not w or w[0] in ("comment", "obj_info"):
            continue
        if w[0] == "element" and len(w) == 3:
            elements.append([w[1], int(w[2]), []])
        elif w[0] == "property" and elements and len(w) == 3 and w[1] in _PLY_TYPES:
            elements[-1][2].append((w[2], _PLY_TYPES[w[1]]))
        elif (w[0] == "property" and elements and len(w) == 5 and w[1] == "list" and w[2] in _PLY_TYPES
              and w[3] in _PLY_TYPES and not elements[-1][2]):
            elements[-1][2] = ("list", _PLY_TYPES[w[2]], _PLY_TYPES[w[3]])
        else:
            return None
    if not elements or elements[0][0] != "vertex" or any(e[0] not in ("vertex", "face") for e in elements):
        return None
    off, v, f, c = end, None, None, None
    try:
        for name, n, props in elements:
            if name == "vertex":
                types = dict(props) if isinstance(props, list) else {}
                if not {"x", "y", "z"} <= set(types) or any(types.get(k, "u1") != "u1" for k in ("red", "green", "blue")):
                    return None                # colours other than bytes: trimesh scales them
                rec = np.frombuffer(data, np.dtype(props), n, off)
                off += rec.nbytes
                v = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
                if {"red", "green", "blue"} <= set(types):
                    c = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1)
            else:
                if not isinstance(props, tuple):
                    return None
                _, count_t, item_t = props
                rec = np.frombuffer(data, np.dtype([("n", count_t), ("i", item_t, 3)]), n, off)
                if n and not (rec["n"] == 3).all():
                    return None                # not all triangles
                off += rec.nbytes
                f = rec["i"].astype(np.int64)
    except ValueError:                         # shorter than its header says: trimesh reports it
        return None
    if f is not None and len(f) == 0:
        f = None
    if f is None:
        return v, None, None
    return v, f, c if c is not None else np.tile(_TRIMESH_GREY, (len(v), 1))


def _read_ply(data: bytes):
    fast = _read_binary_ply(data)
    if fast is not None:
        return fast
    import trimesh
    m = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    v = np.asarray(m.vertices, float)
    f = np.asarray(m.faces, np.int64) if hasattr(m, "faces") and len(getattr(m, "faces", [])) else None
    c = None
    vc = getattr(getattr(m, "visual", None), "vertex_colors", None)
    if f is not None and vc is not None and len(vc) == len(v):
        c = np.asarray(vc)[:, :3].astype(np.uint8)
    return v, f, c
