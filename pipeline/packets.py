"""Conversions between recordings' Frames / Catalogues and wire Packets."""
from __future__ import annotations

import numpy as np

from recordings.catalogue import Catalogue
from recordings.frame import Frame, GroundTruth, ObjectPose

from .wire import Packet

__all__ = ["frame_to_packet", "packet_to_frame", "catalogue_to_packet", "packet_to_catalogue", "T_to_list",
           "list_to_T"]


def T_to_list(T: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(T, float).ravel()]


def list_to_T(v) -> np.ndarray:
    return np.asarray(v, float).reshape(4, 4)


def frame_to_packet(frame: Frame) -> Packet:
    meta: dict = {"K": [float(v) for v in np.asarray(frame.K).ravel()], "index": frame.index,
                  "width": int(np.shape(frame.rgb)[1]), "height": int(np.shape(frame.rgb)[0])}
    arrays = {"rgb": frame.rgb, "depth": frame.depth}
    if frame.gt is not None:
        gt: dict = {"objects": [{"name": o.name, "id": o.instance_id, "T": T_to_list(o.T_cam_obj)}
                                for o in frame.gt.objects]}
        if frame.gt.T_world_cam is not None:
            gt["T_world_cam"] = T_to_list(frame.gt.T_world_cam)
        meta["gt"] = gt
        if frame.gt.label is not None:
            arrays["gt_label"] = frame.gt.label
    return Packet("frame", frame.index, frame.stamp_ns, frame.frame_id, meta, arrays)


def packet_to_frame(p: Packet) -> Frame:
    gt = None
    g = p.meta.get("gt")
    if g is not None or "gt_label" in p.arrays:
        g = g or {}
        gt = GroundTruth([ObjectPose(o["name"], list_to_T(o["T"]), o.get("id", "")) for o in g.get("objects", [])],
                         p.arrays.get("gt_label"),
                         list_to_T(g["T_world_cam"]) if "T_world_cam" in g else None)
    return Frame(int(p.meta.get("index", p.seq)), p.stamp_ns, p.arrays["rgb"], p.arrays["depth"],
                 np.asarray(p.meta["K"], float).reshape(3, 3), p.frame_id, gt)


def catalogue_to_packet(cat: Catalogue | None) -> Packet:
    if cat is None:
        return Packet("catalogue", 0, meta={"present": False})
    arrays = {f"att:{name}": np.frombuffer(data, np.uint8) for name, data in cat.attachments().items()}
    return Packet("catalogue", 0, meta={"present": True, "metadata": cat.metadata()}, arrays=arrays)


def packet_to_catalogue(p: Packet) -> Catalogue | None:
    if not p.meta.get("present"):
        return None
    atts = {k[4:]: a.tobytes() for k, a in p.arrays.items() if k.startswith("att:")}
    return Catalogue.from_metadata(p.meta["metadata"], atts)
