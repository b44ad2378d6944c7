"""Conversion of the official YCB-Video layout into the project's MCAP schema.

A video folder holds NNNNNN-color.png (RGB8), -depth.png (uint16, metres = value /
factor_depth), -label.png (class id per pixel), -meta.mat (poses 3x4xN object->camera in
metres, cls_indexes 1-based, intrinsic_matrix, factor_depth, rotation_translation_matrix
= world->camera). The dataset root (two levels up from the video) holds classes.txt and
models/<name>/points.xyz. YCB-Video has no time stamps: frame n gets stamp
``base + (n - 1) / 30 s`` so frame numbers can be recovered from stamps.
"""
from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from typing import Iterator, Optional

import cv2
import numpy as np

from .catalogue import Catalogue, ObjectInfo, Symmetry, read_xyz
from .errors import ConversionError
from .ycbv import SYMMETRIC_BOP, SYMMETRIC_POSECNN
from .frame import Frame, GroundTruth, ObjectPose
from .symmetry_fit import fit_symmetry
from geometry.transforms import invert_T
from .writer import RecordingWriter

__all__ = ["SYMMETRIC_POSECNN", "SYMMETRIC_BOP", "YCBV_FPS", "YCBV_BASE_STAMP_NS", "ycbv_catalogue",
           "iter_ycbv_frames", "read_ycbv_frame", "convert_ycbv", "find_dataset_root", "ycbv_frame_numbers"]

log = logging.getLogger(__name__)

YCBV_FPS = 30.0
YCBV_BASE_STAMP_NS = 1_500_000_000_000_000_000


def find_dataset_root(video_dir: str) -> str:
    """The folder with classes.txt: the video's grandparent (root/data/NNNN) or its parent."""
    v = os.path.abspath(video_dir)
    for cand in (os.path.dirname(os.path.dirname(v)), os.path.dirname(v), v):
        if os.path.isfile(os.path.join(cand, "classes.txt")):
            return cand
    raise ConversionError(f"{video_dir}: no classes.txt found in the dataset root (looked two levels up)")


def ycbv_frame_numbers(video_dir: str) -> list[int]:
    if not os.path.isdir(video_dir):
        raise ConversionError(f"{video_dir}: not a folder")
    nums = sorted(int(m.group(1)) for f in os.listdir(video_dir) if (m := re.fullmatch(r"(\d{6})-color\.png", f)))
    if not nums:
        raise ConversionError(f"{video_dir}: no NNNNNN-color.png files (expected the YCB-Video layout)")
    return nums


def _load_obj(path: str):
    """(vertices (V, 3) m, faces (F, 3), colours (V, 3) uint8 from the folder's texture or None)."""
    import trimesh
    from .synth.meshes import textured_vertex_colours
    m = trimesh.load(path, force="mesh", process=False, skip_materials=True)
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), \
        textured_vertex_colours(os.path.dirname(path), m)


def ycbv_catalogue(root: str, models_dir: Optional[str] = None, symmetry: str = "posecnn",
                   meshes_for: Optional[set[str]] = None) -> Catalogue:
    """Catalogue of the 21 classes; eval points from points.xyz; meshes for ``meshes_for``."""
    if symmetry not in ("posecnn", "bop"):
        raise ConversionError(f"--symmetry {symmetry!r}: expected posecnn or bop")
    sym_names = SYMMETRIC_POSECNN if symmetry == "posecnn" else SYMMETRIC_BOP
    models_dir = models_dir or os.path.join(root, "models")
    classes_file = os.path.join(root, "classes.txt")
    try:
        names = [l.strip() for l in open(classes_file) if l.strip()]
    except OSError as e:
        raise ConversionError(f"{classes_file}: {e}") from None
    objs = []
    for i, name in enumerate(names, start=1):
        pfile = os.path.join(models_dir, name, "points.xyz")
        if not os.path.isfile(pfile):
            raise ConversionError(f"{pfile}: missing (models folder {models_dir} should hold <name>/points.xyz)")
        pts = read_xyz(pfile, ConversionError)
        from scipy.spatial.distance import pdist
        diameter = float(pdist(pts[:: max(1, len(pts) // 1500)]).max())
        sym = fit_symmetry(pts) if name in sym_names else Symmetry("none")
        if name in sym_names and sym.kind == "none":
            log.warning("%s is declared symmetric but no symmetry axis was found in its points; "
                        "it counts as symmetric for ADD-S only", name)
            sym = Symmetry("discrete", ())
        o = ObjectInfo(i, name, diameter, sym, points=pts)
        mfile = os.path.join(models_dir, name, "textured_simple.obj")
        if meshes_for is not None and name in meshes_for and os.path.isfile(mfile):
            o.mesh_vertices, o.mesh_faces, o.mesh_colors = _load_obj(mfile)
        objs.append(o)
    return Catalogue(objs)


def _parse_range(frames: Optional[str], nums: list[int]) -> list[int]:
    if not frames:
        return nums
    m = re.fullmatch(r"(\d*):(\d*)", frames.strip())
    if not m:
        raise ConversionError(f"--frames {frames!r}: expected FIRST:LAST (frame numbers, inclusive)")
    lo = int(m.group(1)) if m.group(1) else nums[0]
    hi = int(m.group(2)) if m.group(2) else nums[-1]
    sel = [n for n in nums if lo <= n <= hi]
    if not sel:
        raise ConversionError(f"--frames {frames}: no frames in that range (video has {nums[0]}..{nums[-1]})")
    return sel


@dataclass
class _Meta:
    poses: np.ndarray
    cls: np.ndarray
    K: np.ndarray
    factor: float
    T_cam_world: Optional[np.ndarray]


def _read_meta(path: str) -> _Meta:
    import scipy.io
    try:
        m = scipy.io.loadmat(path)
    except (OSError, ValueError) as e:
        raise ConversionError(f"{path}: cannot read ({e})") from None
    for key in ("poses", "cls_indexes", "intrinsic_matrix", "factor_depth"):
        if key not in m:
            raise ConversionError(f"{path}: key {key!r} missing")
    poses = np.asarray(m["poses"], float)
    if poses.ndim == 2:
        poses = poses[:, :, None]
    Tcw = None
    if "rotation_translation_matrix" in m:
        Tcw = np.eye(4)
        Tcw[:3, :] = np.asarray(m["rotation_translation_matrix"], float)
    return _Meta(poses, np.asarray(m["cls_indexes"]).ravel().astype(int), np.asarray(m["intrinsic_matrix"], float),
                 float(np.asarray(m["factor_depth"]).ravel()[0]), Tcw)


def _imread(path: str, flags: int) -> np.ndarray:
    img = cv2.imread(path, flags)
    if img is None:
        raise ConversionError(f"{path}: missing or unreadable")
    return img


def read_ycbv_frame(base: str, catalogue: Catalogue, index: int = 0, stamp_ns: int = 0) -> Frame:
    """One frame from its path prefix (``.../000001`` of 000001-color.png, -depth.png, -label.png,
    -meta.mat): colour RGB, depth in metres, label, object poses and the camera pose."""
    meta = _read_meta(base + "-meta.mat")
    rgb = cv2.cvtColor(_imread(base + "-color.png", cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    draw = _imread(base + "-depth.png", cv2.IMREAD_UNCHANGED)
    if draw.dtype != np.uint16:
        raise ConversionError(f"{base}-depth.png: expected 16-bit depth, got {draw.dtype}")
    depth = (draw.astype(np.float64) / meta.factor).astype(np.float32)
    label = _imread(base + "-label.png", cv2.IMREAD_UNCHANGED).astype(np.uint8)
    objs = []
    for k, c in enumerate(meta.cls):
        T = np.eye(4)
        T[:3, :] = meta.poses[:, :, k]
        name = catalogue.by_index(int(c)).name
        objs.append(ObjectPose(name, T, name))
    gt = GroundTruth(objs, label, invert_T(meta.T_cam_world) if meta.T_cam_world is not None else None)
    return Frame(index, stamp_ns, rgb, depth, meta.K, "camera_color_optical_frame", gt)


def iter_ycbv_frames(video_dir: str, catalogue: Catalogue, frames: Optional[str] = None) -> Iterator[Frame]:
    """Frames of one video; ``frames`` = "FIRST:LAST" frame numbers, inclusive."""
    nums = _parse_range(frames, ycbv_frame_numbers(video_dir))
    for i, n in enumerate(nums):
        stamp = YCBV_BASE_STAMP_NS + int(round((n - 1) * 1e9 / YCBV_FPS))
        yield read_ycbv_frame(os.path.join(video_dir, f"{n:06d}"), catalogue, i, stamp)


def convert_ycbv(video_dir: str, out_path: str, models_dir: Optional[str] = None, frames: Optional[str] = None,
                 symmetry: str = "posecnn", compression: str = "lz4") -> int:
    """Convert one YCB-Video video folder; returns the number of frames written."""
    root = find_dataset_root(video_dir)
    nums = _parse_range(frames, ycbv_frame_numbers(video_dir))
    present = set()
    names = [l.strip() for l in open(os.path.join(root, "classes.txt")) if l.strip()]
    for c in _read_meta(os.path.join(video_dir, f"{nums[0]:06d}-meta.mat")).cls:
        present.add(names[int(c) - 1])
    cat = ycbv_catalogue(root, models_dir, symmetry, meshes_for=present)
    with RecordingWriter(out_path, cat, compression=compression, depth_encoding="32FC1") as w:
        w.write_metadata("csa6d.source", {"dataset": "ycbv", "video": os.path.basename(os.path.abspath(video_dir)),
                                          "first_frame": str(nums[0]), "fps": str(YCBV_FPS),
                                          "symmetry_convention": symmetry})
        for f in iter_ycbv_frames(video_dir, cat, frames):
            w.write_frame(f)
    return w.frames_written
