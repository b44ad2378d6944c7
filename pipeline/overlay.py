"""Overlay pictures of results: the colour frames with the estimated and tracked poses drawn.

Each object is drawn as the outline of its projected mesh (the catalogue's mesh; its
evaluation points' convex hull where the catalogue has no mesh), its model axes (x red,
y green, z blue, 5 cm) and its name with the track id, in a colour per object (estimates)
or per track id (tracks). ``render_overlay`` writes an MP4 and/or PNG frames, estimates and
tracks side by side or one of them.
"""
from __future__ import annotations

import logging
import os
from typing import Iterable, Optional, Sequence

import cv2
import numpy as np

from geometry.camera import project
from recordings import topics as T
from recordings.catalogue import Catalogue
from recordings.reader import open_recording
from recordings.results import Detection, read_detections

__all__ = ["LAYOUTS", "draw_detections", "render_overlay"]

log = logging.getLogger(__name__)

LAYOUTS = ("side", "estimates", "tracks")
_AXIS_M = 0.05


def _colour(key: int) -> tuple[int, int, int]:
    """A distinct, saturated BGR colour per integer key (golden-angle hues)."""
    hue = int((key * 137.508) % 180)
    bgr = cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2BGR)[0, 0]
    return int(bgr[0]), int(bgr[1]), int(bgr[2])


def _outline(img: np.ndarray, T_cam_obj: np.ndarray, K: np.ndarray, obj, colour) -> None:
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    h, w = img.shape[:2]
    if obj.mesh_vertices is not None and obj.mesh_faces is not None and len(obj.mesh_faces):
        v = obj.mesh_vertices @ R.T + t
        if np.any(v[:, 2] <= 0.01):
            return
        uv = np.round(project(v, K) * 4).astype(np.int32)          # 2 bits of sub-pixel precision
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, list(uv[obj.mesh_faces]), 255, lineType=cv2.LINE_8, shift=2)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, colour, 2, cv2.LINE_AA)
    elif obj.points is not None and len(obj.points) >= 3:
        v = obj.points @ R.T + t
        if np.any(v[:, 2] <= 0.01):
            return
        hull = cv2.convexHull(np.round(project(v, K)).astype(np.int32))
        cv2.polylines(img, [hull], True, colour, 2, cv2.LINE_AA)


def _axes(img: np.ndarray, T_cam_obj: np.ndarray, K: np.ndarray) -> None:
    pts = np.vstack([np.zeros(3), np.eye(3) * _AXIS_M]) @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    if np.any(pts[:, 2] <= 0.01):
        return
    uv = np.round(project(pts, K)).astype(int)
    for k, c in enumerate(((0, 0, 255), (0, 200, 0), (255, 0, 0))):
        cv2.line(img, tuple(uv[0]), tuple(uv[k + 1]), c, 2, cv2.LINE_AA)


def draw_detections(rgb: np.ndarray, K: np.ndarray, dets: Sequence[Detection], catalogue: Catalogue,
                    title: str = "", by_track: bool = False) -> np.ndarray:
    """A BGR picture of ``rgb`` (H, W, 3 RGB uint8) with the detections drawn."""
    img = np.ascontiguousarray(rgb[:, :, ::-1])
    for d in dets:
        if d.name not in catalogue:
            continue
        obj = catalogue.by_name(d.name)
        key = int(d.id) if by_track and str(d.id).isdigit() else obj.index
        colour = _colour(key)
        _outline(img, d.T_cam_obj, K, obj, colour)
        _axes(img, d.T_cam_obj, K)
        c = project(d.T_cam_obj[:3, 3][None], K)[0]
        label = f"{d.name}" + (f" #{d.id}" if by_track and d.id else "") + f" {d.score:.2f}"
        org = (int(c[0]) + 6, int(c[1]) - 6)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1, cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(img, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _by_stamp(path: str, topic: str) -> dict[int, list[Detection]]:
    try:
        return dict(read_detections(path, topic))
    except Exception as e:                      # a result without that topic draws nothing for it
        log.warning("%s: %s", path, e)
        return {}


def render_overlay(result: str, input_path: str, out_video: Optional[str] = None, png_dir: Optional[str] = None,
                   frames: Optional[tuple[int, int]] = None, layout: str = "side", fps: Optional[float] = None,
                   progress: bool = True) -> int:
    """Draw the results of ``result`` over the frames of ``input_path``; returns frames written.

    frames: (first, last) frame indices, inclusive; layout: "side" | "estimates" | "tracks".
    """
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    if not out_video and not png_dir:
        raise ValueError("render: give an output video (-o) and/or --png DIR")
    est, trk = _by_stamp(result, T.ESTIMATES), _by_stamp(result, T.TRACKS)
    if not est and not trk:
        raise ValueError(f"{result}: no {T.ESTIMATES} or {T.TRACKS} messages: not a csa6d result")
    rec = open_recording(input_path)
    cat = rec.catalogue
    if cat is None:
        from recordings.catalogue import Catalogue as C
        cat = C([])
    start, stop = (frames[0], frames[1] + 1) if frames else (0, None)
    it: Iterable = rec.frames(start=start, stop=stop)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="render", unit="frame")
    if png_dir:
        os.makedirs(png_dir, exist_ok=True)
    writer, n = None, 0
    try:
        for f in it:
            panels = []
            if layout in ("side", "estimates"):
                panels.append(draw_detections(f.rgb, f.K, est.get(f.stamp_ns, []), cat, "estimates"))
            if layout in ("side", "tracks"):
                panels.append(draw_detections(f.rgb, f.K, trk.get(f.stamp_ns, []), cat, "tracks", by_track=True))
            img = np.concatenate(panels, axis=1)
            if out_video:
                if writer is None:
                    rate = fps or _rate(input_path) or 30.0
                    writer = cv2.VideoWriter(out_video, cv2.VideoWriter_fourcc(*"mp4v"), rate,
                                             (img.shape[1], img.shape[0]))
                    if not writer.isOpened():
                        raise OSError(f"{out_video}: cannot open an MP4 writer")
                writer.write(img)
            if png_dir:
                cv2.imwrite(os.path.join(png_dir, f"{f.index:06d}.png"), img)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


def _rate(path: str) -> Optional[float]:
    from recordings.mcap_io import scan_file
    s = scan_file(path, with_attachments=False)
    if s.start_ns is None or s.end_ns is None or s.end_ns <= s.start_ns:
        return None
    cols = [c.message_count for c in s.channels if c.topic == T.COLOR and c.message_count]
    return (cols[0] - 1) / ((s.end_ns - s.start_ns) * 1e-9) if cols and cols[0] > 1 else None
