"""What Foxglove draws of the results: a ``foxglove.SceneUpdate`` with the object models on the
tracks' TF frames, and ``foxglove.ImageAnnotations`` with each track's projected outline and 3D
box on the colour image (protobuf, foxglove-schemas-protobuf).

:class:`SceneBuilder` turns one frame's tracks into those messages:

* scene (``/csa6d/scene``): a track that appears gets entity ``track/<id>`` frame-locked to its
  TF frame ``<name>_<id>`` (the child frame the sink writes on ``/tf``) with the object's mesh as
  an embedded GLB model (a box of the object's extent when the catalogue has no mesh, with a
  warning), in the track's colour; it is sent once, ``/tf`` moves it. Entity ``label/<id>`` (a
  billboard text "name #id score") is sent with it, then again when its text changed and it is
  ``label_every`` frames old. Tracks that end are deleted (both entities).
* annotations (``/csa6d/annotations``, on the colour image's frame and stamp): per confirmed
  track the convex outline of its projected model points (LINE_LOOP: their extreme points in 64
  image directions, in turn), its projected 3D bounding box (LINE_LIST, 12 edges) and its name,
  in the track's colour.

Colours: one per track id from a fixed palette (alpha 1; estimates, when drawn, 0.4).
"""
from __future__ import annotations

import functools
import logging
import struct
from typing import NamedTuple, Optional

import numpy as np

__all__ = ["SceneBuilder", "track_colour", "SCENE_TOPIC", "ANNOTATIONS_TOPIC", "glb_of"]

log = logging.getLogger(__name__)

SCENE_TOPIC = "/csa6d/scene"
ANNOTATIONS_TOPIC = "/csa6d/annotations"

_PALETTE = np.array([[0.90, 0.10, 0.29], [0.24, 0.71, 0.29], [0.26, 0.39, 0.85], [1.00, 0.88, 0.10],
                     [0.96, 0.51, 0.19], [0.57, 0.12, 0.71], [0.27, 0.94, 0.94], [0.94, 0.20, 0.90],
                     [0.74, 0.96, 0.05], [0.98, 0.75, 0.83], [0.00, 0.50, 0.50], [0.67, 0.43, 0.16]])
_BOX_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
_BOX_EDGE_INDEX = np.array(_BOX_EDGES).ravel()     # LINE_LIST: the corners of each edge in turn


def track_colour(track_id: int, alpha: float = 1.0) -> tuple:
    """(r, g, b, a) in [0, 1] for a track id (a fixed palette, cycled)."""
    r, g, b = _PALETTE[int(track_id) % len(_PALETTE)]
    return float(r), float(g), float(b), float(alpha)


def glb_of(vertices: np.ndarray, faces: np.ndarray, colours: Optional[np.ndarray] = None) -> bytes:
    """A binary glTF 2.0 (GLB) of a triangle mesh: vertices (N, 3) metres in the model frame,
    faces (F, 3) vertex indices, per-vertex colours (N, 3 or 4) uint8 if given (COLOR_0, RGBA,
    normalised). One mesh, one node, no material. Written here rather than by trimesh, whose
    import (about 2 s) the sink would pay at every start."""
    import json
    V = np.ascontiguousarray(vertices, np.float32).reshape(-1, 3)
    F = np.ascontiguousarray(faces, np.uint32).reshape(-1, 3)
    if len(F) and int(F.max()) >= len(V):
        raise ValueError(f"glb_of: face index {int(F.max())} beyond the {len(V)} vertices")
    parts = [V.tobytes()]
    attributes = {"POSITION": 0}
    accessors = [{"bufferView": 0, "componentType": 5126, "count": len(V), "type": "VEC3",
                  "min": V.min(axis=0).tolist() if len(V) else [0, 0, 0],
                  "max": V.max(axis=0).tolist() if len(V) else [0, 0, 0]}]
    if colours is not None:
        C = np.asarray(colours, np.uint8)
        if C.ndim != 2 or len(C) != len(V) or C.shape[1] not in (3, 4):
            raise ValueError(f"glb_of: colours {C.shape} for {len(V)} vertices: expected ({len(V)}, 3 or 4)")
        if C.shape[1] == 3:
            C = np.hstack([C, np.full((len(C), 1), 255, np.uint8)])
        parts.append(np.ascontiguousarray(C).tobytes())
        attributes["COLOR_0"] = 1
        accessors.append({"bufferView": 1, "componentType": 5121, "normalized": True, "count": len(V), "type": "VEC4"})
    parts.append(F.tobytes())
    accessors.append({"bufferView": len(parts) - 1, "componentType": 5125, "count": F.size, "type": "SCALAR"})
    views, offset = [], 0
    for k, b in enumerate(parts):            # every part's length is a multiple of 4: no padding between them
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(b),
                      "target": 34963 if k == len(parts) - 1 else 34962})
        offset += len(b)
    doc = {"asset": {"version": "2.0", "generator": "csa6d"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0}], "meshes": [{"primitives": [{"attributes": attributes, "indices": len(parts) - 1,
                                                              "mode": 4}]}],
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": offset}]}
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    body = b"".join(parts)
    out = struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(js) + 8 + len(body))
    return out + struct.pack("<II", len(js), 0x4E4F534A) + js + struct.pack("<II", len(body), 0x004E4942) + body


class _Pb:
    """The protobuf message classes, imported once on first use."""
    _done = False

    @classmethod
    def load(cls) -> "type[_Pb]":
        if not cls._done:
            from google.protobuf.timestamp_pb2 import Timestamp
            from foxglove_schemas_protobuf.Color_pb2 import Color
            from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
            from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
            from foxglove_schemas_protobuf.TextAnnotation_pb2 import TextAnnotation
            from foxglove_schemas_protobuf.Point2_pb2 import Point2
            cls.Timestamp, cls.Color, cls.ImageAnnotations = Timestamp, Color, ImageAnnotations
            cls.PointsAnnotation, cls.TextAnnotation, cls.Point2 = PointsAnnotation, TextAnnotation, Point2
            cls._done = True
        return cls


def _point2_template(field_number: int, x_number: int, y_number: int, n: int = 256) -> np.ndarray:
    """``n`` entries of a repeated ``Point2`` field in protobuf wire form, (n, 20) bytes: tag,
    length 18, then x and y as 64-bit doubles each after its own tag; x and y to be filled."""
    t = np.zeros((n, 20), np.uint8)
    t[:, 0], t[:, 1], t[:, 2], t[:, 11] = field_number << 3 | 2, 18, x_number << 3 | 1, y_number << 3 | 1
    return t


def _text_position(x: float, y: float) -> bytes:
    """The ``position`` field (2) of a ``foxglove.TextAnnotation``: a Point2 (x: 1, y: 2, doubles)."""
    return struct.pack("<BBBdBd", 2 << 3 | 2, 18, 1 << 3 | 1, x, 2 << 3 | 1, y)


_IA_POINTS, _IA_TEXTS = 2, 3           # foxglove.ImageAnnotations field numbers (checked by the tests)
_SU_DELETIONS, _SU_ENTITIES = 1, 2      # foxglove.SceneUpdate field numbers (checked by the tests)


@functools.lru_cache(maxsize=8192)      # tags and lengths repeat from frame to frame
def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, body: bytes) -> bytes:
    """A length-delimited protobuf field (an embedded message) in wire form."""
    return _varint(number << 3 | 2) + _varint(len(body)) + body


def _ts(stamp_ns: int):
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return _Pb.load().Timestamp(seconds=sec, nanos=nsec)


def _ts_bytes(stamp_ns: int) -> bytes:
    """A ``google.protobuf.Timestamp`` in wire form (seconds: field 1, nanos: field 2, varints;
    zero fields left out, as protobuf does)."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nsec) if nsec else b"")


class SceneBuilder:
    """Per-frame Foxglove messages of the tracks (see the module docstring); ``catalogue``:
    recordings.catalogue.Catalogue (meshes, evaluation points)."""

    def __init__(self, catalogue, max_outline_points: int = 120, label_every: int = 10,
                 outline_directions: int = 64):
        from scipy.spatial import ConvexHull  # noqa: F401  (the outlines of tracks that appear: imported now, not on a frame)
        self.catalogue = catalogue
        self.live: dict[int, str] = {}          # track id -> entity frame id
        self._glb: dict[str, Optional[bytes]] = {}
        self._corners: dict[str, np.ndarray] = {}
        self._outline: dict[str, np.ndarray] = {}
        self._stacks: dict[tuple, np.ndarray] = {}      # the last set of tracked objects: their stacked points
        self._parts: dict[int, tuple] = {}           # track id -> serialised constant fields: annotations
        self._label_cache: dict[int, tuple] = {}     # track id -> the same for its scene label
        self._warned: set[str] = set()
        self.max_outline_points = max_outline_points
        self.label_every = label_every
        self._label_sent: dict[int, tuple] = {}      # track id -> (frames since its label was sent, text, score)
        self.meshes_sent = 0
        if outline_directions < 4 or outline_directions % 4:
            raise ValueError(f"outline_directions: expected a positive multiple of 4, got {outline_directions}")
        a = 2 * np.pi * np.arange(outline_directions) / outline_directions    # 0: +x; D/2: -x, 3D/4: -y (up)
        self._directions = np.stack([np.cos(a), np.sin(a)], axis=1).astype(np.float32)   # (D, 2)
        self._templates: dict[tuple, _Template] = {}

    # --- per object ------------------------------------------------------------------------
    def _object(self, name: str):
        cat = self.catalogue
        return cat.by_name(name) if cat is not None and name in cat else None

    def _points(self, name: str) -> np.ndarray:
        o = self._object(name)
        for a in (getattr(o, "points", None), getattr(o, "mesh_vertices", None)):
            if a is not None and len(a):
                return np.asarray(a, float)
        return np.zeros((1, 3))

    def corners(self, name: str) -> np.ndarray:
        """(8, 3) corners of the object's axis-aligned box in its model frame (m)."""
        if name not in self._corners:
            p = self._points(name)
            lo, hi = p.min(axis=0), p.max(axis=0)
            self._corners[name] = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                            for z in (lo[2], hi[2])])
        return self._corners[name]

    def _annotated_points(self, name: str) -> np.ndarray:
        """(N + 8, 3) model frame: the vertices of the model points' convex hull, the only
        points that can lie on the outline (the convex hull of their projection; an even
        subsample of at most ``max_outline_points``), then the 8 box corners."""
        if name not in self._outline:
            p = self._points(name)
            try:
                from scipy.spatial import ConvexHull
                p = p[ConvexHull(p).vertices]
            except Exception:               # fewer than 4 points, or all in a plane: the points themselves
                pass
            sub = p[np.linspace(0, len(p) - 1, min(len(p), self.max_outline_points)).astype(int)]
            self._outline[name] = np.vstack([sub, self.corners(name)])
        return self._outline[name]

    def _stacked(self, names: tuple) -> np.ndarray:
        """(n, 4, M) float32: the annotated points of these objects in homogeneous coordinates,
        one column per point: the outline candidates padded to one length by repeating their last
        point, then the 8 box corners (cached for the last set of names)."""
        if names not in self._stacks:
            P = [self._annotated_points(n) for n in names]
            m = max(len(p) for p in P)
            P = [p if len(p) == m else np.vstack([p[:-8], np.repeat(p[-9:-8], m - len(p), 0), p[-8:]]) for p in P]
            self._stacks = {names: np.stack([np.vstack([p.T, np.ones(m)]) for p in P]).astype(np.float32)}
        return self._stacks[names]

    def glb(self, name: str) -> Optional[bytes]:
        """The object's mesh as GLB, or None (no mesh in the catalogue: a box is drawn, with a warning)."""
        if name not in self._glb:
            o = self._object(name)
            V, F = getattr(o, "mesh_vertices", None), getattr(o, "mesh_faces", None)
            if V is None or F is None or len(F) == 0:
                self._glb[name] = None
                if name not in self._warned:
                    self._warned.add(name)
                    log.warning("foxglove scene: %s has no mesh in the catalogue; drawn as a box of its extent", name)
            else:
                self._glb[name] = glb_of(V, F, getattr(o, "mesh_colors", None))
        return self._glb[name]

    # --- messages --------------------------------------------------------------------------
    def _entity(self, stamp_ns: int, t: dict):
        from foxglove_schemas_protobuf.Color_pb2 import Color
        from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
        from foxglove_schemas_protobuf.ModelPrimitive_pb2 import ModelPrimitive
        from foxglove_schemas_protobuf.Pose_pb2 import Pose
        from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
        from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
        from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
        name, tid = t["name"], int(t["track_id"])
        r, g, b, a = track_colour(tid)
        e = SceneEntity(timestamp=_ts(stamp_ns), frame_id=f"{name}_{tid}", id=f"track/{tid}", frame_locked=True)
        e.metadata.add(key="object", value=name)
        identity = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))
        data = self.glb(name)
        if data is not None:
            e.models.append(ModelPrimitive(pose=identity, scale=Vector3(x=1, y=1, z=1), color=Color(r=r, g=g, b=b, a=a),
                                           override_color=False, media_type="model/gltf-binary", data=data))
            self.meshes_sent += 1
        else:
            c = self.corners(name)
            lo, hi = c.min(axis=0), c.max(axis=0)
            mid = (lo + hi) / 2
            e.cubes.append(CubePrimitive(pose=Pose(position=Vector3(x=mid[0], y=mid[1], z=mid[2]),
                                                   orientation=Quaternion(x=0, y=0, z=0, w=1)),
                                         size=Vector3(x=hi[0] - lo[0], y=hi[1] - lo[1], z=hi[2] - lo[2]),
                                         color=Color(r=r, g=g, b=b, a=0.6)))
        return e

    def _label_parts(self, name: str, tid: int) -> tuple:
        """Per track, the label entity's serialised constant fields and those of its text
        primitive, and the field numbers of the timestamp, the texts and the text."""
        if tid not in self._label_cache:
            from foxglove_schemas_protobuf.Color_pb2 import Color
            from foxglove_schemas_protobuf.Pose_pb2 import Pose
            from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
            from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
            from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
            from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
            r, g, b, a = track_colour(tid)
            top = float(self.corners(name)[:, 2].max()) + 0.02
            entity = SceneEntity(frame_id=f"{name}_{tid}", id=f"label/{tid}", frame_locked=True).SerializeToString()
            text = TextPrimitive(pose=Pose(position=Vector3(x=0, y=0, z=top), orientation=Quaternion(w=1)),
                                 billboard=True, font_size=14, scale_invariant=True,
                                 color=Color(r=r, g=g, b=b, a=a)).SerializeToString()
            f = SceneEntity.DESCRIPTOR.fields_by_name
            self._label_cache[tid] = (entity, text, f["timestamp"].number, f["texts"].number,
                                      TextPrimitive.DESCRIPTOR.fields_by_name["text"].number)
        return self._label_cache[tid]

    def _label(self, stamp_ns: int, t: dict) -> bytes:
        """The serialised ``label/<id>`` SceneEntity of a track: a billboard "name #id score"
        above the object (constant fields cached, this frame's stamp and score appended); b""
        while the label shown is at most ``label_every`` frames old or its text is the same
        (the entity stays until replaced: a label per frame cost more than the annotations'
        outline of the track)."""
        name, tid = t["name"], int(t["track_id"])
        age, shown, score = self._label_sent.get(tid, (self.label_every, b"", None))
        confidence = float(t.get("confidence", 0.0))
        if age + 1 < self.label_every or confidence == score:     # not due, or the same score: not formatted
            self._label_sent[tid] = (age + 1, shown, score)
            return b""
        label = f"{name} #{tid} {confidence:.2f}".encode()
        if label == shown:
            self._label_sent[tid] = (age + 1, shown, confidence)
            return b""
        self._label_sent[tid] = (0, label, confidence)
        entity, text, ts_no, texts_no, text_no = self._label_parts(name, tid)
        return (entity + _field(ts_no, _ts_bytes(stamp_ns))
                + _field(texts_no, text + _field(text_no, label)))

    def scene_update(self, stamp_ns: int, tracks: list[dict]):
        """The ``foxglove.SceneUpdate`` of one frame (:meth:`scene_update_bytes`, decoded)."""
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
        return SceneUpdate.FromString(self.scene_update_bytes(stamp_ns, tracks))

    def scene_update_bytes(self, stamp_ns: int, tracks: list[dict]) -> bytes:
        """The SceneUpdate of one frame in wire form: new tracks' models, every track's label,
        deletions of the tracks that ended (a message is the concatenation of its fields)."""
        now = {int(t["track_id"]): t for t in tracks if t.get("status", "confirmed") == "confirmed"}
        out = bytearray()
        for tid in sorted(self.live.keys() - now.keys()):
            from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
            for kind in ("track", "label"):
                out += _field(_SU_DELETIONS, SceneEntityDeletion(
                    timestamp=_ts(stamp_ns), type=SceneEntityDeletion.MATCHING_ID, id=f"{kind}/{tid}").SerializeToString())
            del self.live[tid]
            self._label_sent.pop(tid, None)
        for tid, t in sorted(now.items()):
            if tid not in self.live:
                out += _field(_SU_ENTITIES, self._entity(stamp_ns, t).SerializeToString())
                self.live[tid] = t["name"]
                self._label_sent.pop(tid, None)          # a (re)sent model gets its label with it
            label = self._label(stamp_ns, t)
            if label:
                out += _field(_SU_ENTITIES, label)
        return bytes(out)

    def frame_annotations(self, p, tracks: list[dict]) -> Optional[bytes]:
        """:meth:`annotations_bytes` of a pipeline packet (its K and image size), None without them."""
        if "K" not in p.meta or not p.meta.get("width"):
            return None
        return self.annotations_bytes(p.stamp_ns, p.frame_id, tracks, p.meta["K"],
                                      int(p.meta["width"]), int(p.meta["height"]))

    def _static_parts(self, tid: int, name: str) -> tuple:
        """Per track, the serialised fields that do not change from frame to frame: outline
        and box (type, colour, thickness) and the label (text, size, colours)."""
        if tid not in self._parts:
            pb = _Pb.load()
            col = pb.Color(**dict(zip("rgba", track_colour(tid))))
            self._parts[tid] = (
                pb.PointsAnnotation(type=pb.PointsAnnotation.LINE_LOOP, outline_color=col, thickness=2).SerializeToString(),
                pb.PointsAnnotation(type=pb.PointsAnnotation.LINE_LIST, outline_color=col, thickness=1).SerializeToString(),
                pb.TextAnnotation(text=f"{name} #{tid}", font_size=12, text_color=col,
                                  background_color=pb.Color(r=0, g=0, b=0, a=0.5)).SerializeToString())
        return self._parts[tid]

    def annotations(self, stamp_ns: int, frame_id: str, tracks: list[dict], K: np.ndarray,
                    width: int, height: int):
        """The ``foxglove.ImageAnnotations`` of one frame (:meth:`annotations_bytes`, decoded)."""
        return _Pb.load().ImageAnnotations.FromString(self.annotations_bytes(stamp_ns, frame_id, tracks, K, width, height))

    def annotations_bytes(self, stamp_ns: int, frame_id: str, tracks: list[dict], K: np.ndarray,
                          width: int, height: int) -> bytes:
        """ImageAnnotations of one frame on the colour image in wire form (pixels, float32
        arithmetic; points behind the camera are left out, the rest clipped to the image).

        A track's outline is the extreme point of its projected outline candidates in each of
        ``outline_directions`` image directions, in turn: points of their convex hull, once
        around it; a hull vertex extreme in none of the directions is cut off (at 64 directions
        at most 1 px on the benchmark's 640x480 YCB-Video scenes, at least 99.4 % of the hull's
        area), one extreme in several repeats. So every track has the same number of points, the
        message is a cached template per set of tracks into which this frame's doubles and stamp
        are scattered, and no call is made per track: in the sink each numpy call costs several
        times what it does in a tight loop."""
        live = [t for t in tracks if t.get("status", "confirmed") == "confirmed"]
        if not live:
            return b""
        Q = self._stacked(tuple(t["name"] for t in live))      # (n, 4, N + 8): homogeneous, box corners last
        n_out = Q.shape[2] - 8
        P = np.asarray(K, np.float32).reshape(3, 3) @ np.asarray([t["T"] for t in live], np.float32).reshape(-1, 4, 4)[:, :3]
        h = P @ Q                                              # pixels: K [R | t] [p; 1], (n, 3, N + 8)
        every = bool(h[:, 2].min() > 1e-3)                     # the usual case: all in front of the camera
        uv = h[:, :2] / (h[:, 2:] if every else np.maximum(h[:, 2:], 1e-3))
        np.maximum(uv, 0, out=uv)                              # kept inside the image
        np.minimum(uv, np.array([[[width - 1], [height - 1]]], np.float32), out=uv)
        reach = self._directions @ uv[:, :, :n_out]            # (n, D, N): each candidate's reach per direction
        if every:
            outline = box = (True,) * len(live)
        else:
            front = h[:, 2] > 1e-3
            reach[~np.broadcast_to(front[:, None, :n_out], reach.shape)] = -np.inf
            outline = tuple(bool(c) for c in front[:, :n_out].sum(axis=1) >= 3)
            box = tuple(bool(c) for c in front[:, n_out:].all(axis=1))
        ts = _ts_bytes(stamp_ns)
        tpl = self._template(tuple((int(t["track_id"]), t["name"]) for t in live), len(ts), outline, box, n_out)
        reach.argmax(axis=2, out=tpl.support[:-1].reshape(len(live), -1))   # (n, D) candidates; a 0 after them
        buf = tpl.bytes.copy()
        buf[tpl.double_at] = uv.ravel()[tpl.double_of + tpl.support[tpl.double_support]].astype(np.float64).view(np.uint8)
        if ts:
            buf[tpl.stamp_at] = np.frombuffer(ts, np.uint8)[tpl.stamp_of]
        return buf.tobytes()

    def _template(self, tracks: tuple, ts_len: int, outline: tuple, box: tuple, n_out: int) -> "_Template":
        """The ImageAnnotations bytes of these tracks ((id, name), in order) with a ``ts_len``-byte
        timestamp, the doubles and stamps to be filled: per track its outline (a LINE_LOOP of
        ``outline_directions`` points) and its box (a LINE_LIST of 24), then the tracks' labels
        at their outlines' top left. ``outline`` / ``box``: per track, whether it has one;
        ``n_out``: outline candidates per track (its 8 box corners follow them)."""
        key = (tracks, ts_len, outline, box, n_out)
        tpl = self._templates.get(key)
        if tpl is not None:
            return tpl
        D, n_val = len(self._directions), len(self._directions) + 24     # values per track, (x, y) each
        stamp = _field(1, b"\0" * ts_len)               # timestamp: field 1 of both annotation kinds
        stamp_head = len(stamp) - ts_len
        pb = _Pb.load()
        xy = pb.Point2.DESCRIPTOR.fields_by_name
        row = _point2_template(pb.PointsAnnotation.DESCRIPTOR.fields_by_name["points"].number,
                               xy["x"].number, xy["y"].number, 1)
        out, double_at, double_of, stamp_at = bytearray(), [], [], []

        def put(field: int, static: bytes, doubles: np.ndarray, rows: bool) -> None:
            """One annotation: ``doubles`` (m, 2) the indices of its x and y among the values
            (2 * value + coordinate), as Point2 rows or as a text position (m = 1)."""
            body_head = stamp + (b"" if rows else _text_position(0.0, 0.0))
            body_len = len(body_head) + len(static) + (20 * len(doubles) if rows else 0)
            start = len(out) + len(_varint(field << 3 | 2)) + len(_varint(body_len))
            stamp_at.append(start + stamp_head)
            if rows:
                first = start + len(body_head) + len(static)
                out.extend(_varint(field << 3 | 2) + _varint(body_len) + body_head + static + row.tobytes() * len(doubles))
                at = first + 20 * np.arange(len(doubles))[:, None] + [3, 12]
            else:
                out.extend(_varint(field << 3 | 2) + _varint(body_len) + body_head + static)
                at = start + len(stamp) + np.array([[3, 12]])
            double_at.append(at)
            double_of.append(doubles)

        points = lambda first, m: 2 * (first + np.arange(m))[:, None] + [0, 1]      # m values' x and y
        for k, ((tid, name), has_outline, has_box) in enumerate(zip(tracks, outline, box)):
            loop, edges, _ = self._static_parts(tid, name)
            if has_outline:
                put(_IA_POINTS, loop, points(k * n_val, D), True)
            if has_box:
                put(_IA_POINTS, edges, points(k * n_val + D, 24), True)
        for k, ((tid, name), has_outline) in enumerate(zip(tracks, outline)):
            if has_outline:             # the top left: the x of the point to the left, the y of the one to the top
                put(_IA_TEXTS, self._static_parts(tid, name)[2],
                    np.array([[2 * (k * n_val + D // 2), 2 * (k * n_val + 3 * D // 4) + 1]]), False)
        # a value (track k, its j-th: outline point j < D, box point j - D) is the frame's pixel
        # coordinate c of candidate i of track k, uv[k, c, i]: outline points take i from the
        # support found this frame (support[k * D + j]), box points are the corners of each edge
        pair = np.concatenate(double_of).ravel()
        value, coord = pair // 2, pair % 2
        k, j = value // n_val, value % n_val
        n_cand = n_out + 8
        box_i = n_out + _BOX_EDGE_INDEX[np.clip(j - D, 0, 23)]
        of = (2 * k + coord) * n_cand + np.where(j < D, 0, box_i)
        support_of = np.where(j < D, k * D + np.minimum(j, D - 1), len(tracks) * D)     # the last: a 0
        at = np.concatenate(double_at).ravel()
        tpl = _Template(np.frombuffer(bytes(out), np.uint8).copy(),
                        (at[:, None] + np.arange(8)).ravel(), of, support_of, np.zeros(len(tracks) * D + 1, np.intp),
                        (np.array(stamp_at, np.int64)[:, None] + np.arange(ts_len)).ravel(),
                        np.tile(np.arange(ts_len), len(stamp_at)))
        if len(self._templates) >= 32:                  # track sets come and go: keep the recent ones
            self._templates.clear()
        self._templates[key] = tpl
        return tpl


class _Template(NamedTuple):
    """An annotation message's bytes with the places of its doubles and stamp bytes: bytes
    ``double_at[8 i: 8 i + 8]`` take pixel coordinate ``uv.ravel()[double_of[i] +
    support[double_support[i]]]`` of the frame (``support``: the frame's (n, D) support point
    indices, then a 0 for the box corners), byte ``stamp_at[i]`` byte ``stamp_of[i]`` of its timestamp."""
    bytes: np.ndarray
    double_at: np.ndarray
    double_of: np.ndarray
    double_support: np.ndarray
    support: np.ndarray
    stamp_at: np.ndarray
    stamp_of: np.ndarray
