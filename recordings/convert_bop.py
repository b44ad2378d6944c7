"""Conversion of one BOP scene (https://bop.felk.cvut.cz format) into the project's MCAP schema.

SCENE_DIR holds rgb/ (or gray/) and depth/ PNGs named NNNNNN.png, scene_camera.json
(cam_K row-major, depth_scale: raw x scale = millimetres), scene_gt.json (per image: obj_id,
cam_R_m2c row-major, cam_t_m2c in mm) and optionally mask_visib/NNNNNN_KKKKKK.png. The
models folder holds models_info.json (diameter, symmetries_discrete as flattened 4x4 with
translation in mm, symmetries_continuous {axis, offset}) and obj_NNNNNN.ply in mm.
Everything is converted to metres. BOP has no time stamps: image id n gets
``base + n / fps``.
"""
from __future__ import annotations

import json
import os
from typing import Iterator, Optional

import cv2
import numpy as np

from .catalogue import Catalogue, ObjectInfo, Symmetry
from .errors import ConversionError
from .frame import Frame, GroundTruth, ObjectPose
from .writer import RecordingWriter

__all__ = ["bop_catalogue", "iter_bop_frames", "convert_bop", "bop_object_name"]

BOP_BASE_STAMP_NS = 1_600_000_000_000_000_000


def bop_object_name(obj_id: int) -> str:
    return f"obj_{int(obj_id):06d}"


def _load_json(path: str) -> dict:
    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise ConversionError(f"{path}: missing or unreadable ({e.strerror})") from None
    except json.JSONDecodeError as e:
        raise ConversionError(f"{path}: invalid JSON ({e})") from None


def _symmetry(info: dict, where: str) -> Symmetry:
    if info.get("symmetries_continuous"):
        s = info["symmetries_continuous"][0]
        try:
            return Symmetry("continuous", axis=tuple(float(v) for v in s["axis"]),
                            offset=tuple(float(v) / 1000.0 for v in s.get("offset", (0, 0, 0))))
        except (KeyError, TypeError) as e:
            raise ConversionError(f"{where}: bad symmetries_continuous entry ({e})") from None
    if info.get("symmetries_discrete"):
        Ts = []
        for flat in info["symmetries_discrete"]:
            T = np.asarray(flat, float).reshape(4, 4).copy()
            T[:3, 3] /= 1000.0
            Ts.append(tuple(map(tuple, T)))
        return Symmetry("discrete", tuple(Ts))
    return Symmetry("none")


def bop_catalogue(models_dir: str, obj_ids: Optional[set[int]] = None, max_points: int = 2620,
                  with_meshes: bool = True) -> Catalogue:
    info_path = os.path.join(models_dir, "models_info.json")
    infos = _load_json(info_path)
    objs = []
    rng = np.random.default_rng(0)
    for key, info in sorted(infos.items(), key=lambda kv: int(kv[0])):
        oid = int(key)
        if obj_ids is not None and oid not in obj_ids:
            continue
        if "diameter" not in info:
            raise ConversionError(f"{info_path}: object {key} has no 'diameter'")
        o = ObjectInfo(oid, bop_object_name(oid), float(info["diameter"]) / 1000.0,
                       _symmetry(info, f"{info_path}: object {key}"))
        ply = os.path.join(models_dir, f"obj_{oid:06d}.ply")
        if os.path.isfile(ply):
            import trimesh
            m = trimesh.load(ply, force="mesh", process=False)
            v = np.asarray(m.vertices, float) / 1000.0
            sel = v if len(v) <= max_points else v[np.sort(rng.choice(len(v), max_points, replace=False))]
            o.points = sel
            if with_meshes:
                o.mesh_vertices, o.mesh_faces = v, np.asarray(m.faces, np.int64)
        objs.append(o)
    if not objs:
        raise ConversionError(f"{info_path}: no objects")
    return Catalogue(objs)


def _image_path(scene_dir: str, sub: tuple[str, ...], im_id: int) -> str:
    for s in sub:
        for ext in (".png", ".jpg", ".tif"):
            p = os.path.join(scene_dir, s, f"{im_id:06d}{ext}")
            if os.path.isfile(p):
                return p
    raise ConversionError(f"{scene_dir}: no image {im_id:06d} in {' or '.join(sub)}/")


def iter_bop_frames(scene_dir: str, catalogue: Catalogue, fps: float = 30.0) -> Iterator[Frame]:
    cams = _load_json(os.path.join(scene_dir, "scene_camera.json"))
    gts = _load_json(os.path.join(scene_dir, "scene_gt.json"))
    for i, key in enumerate(sorted(cams, key=int)):
        im_id = int(key)
        cam = cams[key]
        try:
            K = np.asarray(cam["cam_K"], float).reshape(3, 3)
        except (KeyError, ValueError):
            raise ConversionError(f"{scene_dir}/scene_camera.json: image {key}: cam_K missing or not 9 values") from None
        scale = float(cam.get("depth_scale", 1.0))
        bgr = cv2.imread(_image_path(scene_dir, ("rgb", "gray"), im_id), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        draw = cv2.imread(_image_path(scene_dir, ("depth",), im_id), cv2.IMREAD_UNCHANGED)
        depth = (draw.astype(np.float64) * scale / 1000.0).astype(np.float32)
        label = np.zeros(depth.shape, np.uint8)
        objs = []
        for k, g in enumerate(gts.get(key, [])):
            oid = int(g["obj_id"])
            T = np.eye(4)
            T[:3, :3] = np.asarray(g["cam_R_m2c"], float).reshape(3, 3)
            T[:3, 3] = np.asarray(g["cam_t_m2c"], float).reshape(3) / 1000.0
            name = bop_object_name(oid)
            if name not in catalogue:
                continue
            objs.append(ObjectPose(name, T, f"{name}#{k}"))
            mpath = os.path.join(scene_dir, "mask_visib", f"{im_id:06d}_{k:06d}.png")
            if os.path.isfile(mpath):
                m = cv2.imread(mpath, cv2.IMREAD_GRAYSCALE)
                label[m > 0] = oid if oid < 256 else 0
        stamp = BOP_BASE_STAMP_NS + int(round(im_id * 1e9 / fps))
        yield Frame(i, stamp, rgb, depth, K, "camera_color_optical_frame", GroundTruth(objs, label, None))


def convert_bop(scene_dir: str, out_path: str, models_dir: str, compression: str = "lz4") -> int:
    if not os.path.isdir(scene_dir):
        raise ConversionError(f"{scene_dir}: not a folder")
    gts = _load_json(os.path.join(scene_dir, "scene_gt.json"))
    ids = {int(g["obj_id"]) for v in gts.values() for g in v}
    cat = bop_catalogue(models_dir, ids)
    with RecordingWriter(out_path, cat, compression=compression) as w:
        w.write_metadata("csa6d.source", {"dataset": "bop", "scene": os.path.basename(os.path.abspath(scene_dir))})
        for f in iter_bop_frames(scene_dir, cat):
            w.write_frame(f)
    return w.frames_written
