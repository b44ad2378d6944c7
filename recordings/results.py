"""Reading pipeline results (Detection3DArray topics) back from an output MCAP."""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import topics as T
from .errors import RecordingError
from .mcap_io import Decoders, iter_raw, scan_file
from .reader import message_stamp_ns
from .ros2_msgs import pose_to_T

__all__ = ["Detection", "read_detections", "read_metadata"]


@dataclass
class Detection:
    """One Detection3D: object name, T_cam_obj (4x4, metres), score, id, covariance (6x6, ROS order)."""
    name: str
    T_cam_obj: np.ndarray
    score: float
    id: str
    covariance: np.ndarray


def read_detections(path: str | os.PathLike, topic: str = T.ESTIMATES) -> list[tuple[int, list[Detection]]]:
    """(stamp_ns, detections) per message of a Detection3DArray topic, in stamp order."""
    path = os.fspath(path)
    scan = scan_file(path, with_attachments=False)
    chans = scan.by_topic()
    if topic not in chans:
        raise RecordingError(f"{path}: no topic {topic} (found: {scan.describe_channels()})")
    if chans[topic].schema_name != "vision_msgs/msg/Detection3DArray":
        raise RecordingError(f"{path}: topic {topic} has type {chans[topic].schema_name}, "
                             "expected vision_msgs/msg/Detection3DArray")
    dec = Decoders()
    out = []
    for schema, channel, message in iter_raw(path, [topic], scan.indexed):
        msg = dec.decode(schema, channel, message)
        dets = []
        for d in msg.detections:
            if not d.results:
                continue
            r = d.results[0]
            dets.append(Detection(r.hypothesis.class_id, pose_to_T(r.pose.pose), float(r.hypothesis.score), str(d.id),
                                  np.asarray(r.pose.covariance, float).reshape(6, 6)))
        out.append((message_stamp_ns(msg, message.log_time), dets))
    out.sort(key=lambda x: x[0])
    return out


def read_metadata(path: str | os.PathLike, name: str) -> Optional[dict[str, str]]:
    return scan_file(os.fspath(path), with_attachments=False).metadata.get(name)
