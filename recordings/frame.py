"""The synchronised RGB-D frame that every reader yields and every writer takes."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["ObjectPose", "GroundTruth", "Frame"]


@dataclass
class ObjectPose:
    """One object instance: ``T_cam_obj`` (4x4, metres) maps model to camera coordinates."""
    name: str
    T_cam_obj: np.ndarray
    instance_id: str = ""


@dataclass
class GroundTruth:
    """What a recording knows about a frame. ``label``: (H, W) uint8 catalogue index per
    pixel, 0 = background. ``T_world_cam``: 4x4 camera pose in the world frame."""
    objects: list[ObjectPose] = field(default_factory=list)
    label: Optional[np.ndarray] = None
    T_world_cam: Optional[np.ndarray] = None


@dataclass
class Frame:
    """A colour + depth pair. ``rgb``: (H, W, 3) uint8; ``depth``: (H, W) float32 metres
    (0 = no measurement); ``K``: 3x3 intrinsics of the colour camera (depth is registered to
    it); ``stamp_ns``: capture time in integer nanoseconds; ``index``: 0-based frame count."""
    index: int
    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    frame_id: str = "camera_color_optical_frame"
    gt: Optional[GroundTruth] = None

    @property
    def height(self) -> int:
        return self.rgb.shape[0]

    @property
    def width(self) -> int:
        return self.rgb.shape[1]
