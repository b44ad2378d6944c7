"""Finding the RGB-D streams of a recording by message type, with overrides."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from . import topics as T
from .errors import MissingCameraInfoError, NoRgbdStreamError
from .mcap_io import ChannelInfo, FileScan

__all__ = ["StreamConfig", "Streams", "detect_streams", "RAW_IMAGE_TYPES", "COMPRESSED_IMAGE_TYPES",
           "CAMERA_INFO_TYPES"]

RAW_IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/Image", "foxglove.RawImage")
COMPRESSED_IMAGE_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/CompressedImage",
                          "foxglove.CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo", "sensor_msgs/CameraInfo", "foxglove.CameraCalibration")
DETECTION_TYPES = ("vision_msgs/msg/Detection3DArray",)
POSE_TYPES = ("geometry_msgs/msg/PoseStamped",)


@dataclass(frozen=True)
class StreamConfig:
    """Topic overrides (empty = found by type), colour/depth pairing tolerance, and the share of
    undecodable frames a recording may have before reading it fails."""
    color_topic: str = ""
    depth_topic: str = ""
    camera_info_topic: str = ""
    sync_tolerance_ms: float = 10.0
    max_pending: int = 64
    max_bad_fraction: float = 0.5     # reading fails once more frames than this share are undecodable
    reorder_window_s: float = 0.5     # log order may differ from header-stamp order by this much

    def __post_init__(self):
        if self.sync_tolerance_ms < 0:
            raise ValueError("sync_tolerance_ms must be >= 0")
        if self.reorder_window_s < 0:
            raise ValueError("reorder_window_s must be >= 0")
        if not 0.0 <= self.max_bad_fraction <= 1.0:
            raise ValueError("max_bad_fraction must be within [0, 1]")
        if self.max_pending < 1:
            raise ValueError("max_pending must be >= 1")


@dataclass(frozen=True)
class Streams:
    color: ChannelInfo
    color_compressed: bool
    depth: ChannelInfo
    depth_compressed: bool
    camera_info: ChannelInfo
    gt_objects: Optional[ChannelInfo] = None
    gt_label: Optional[ChannelInfo] = None
    gt_camera_pose: Optional[ChannelInfo] = None

    @property
    def topics(self) -> list[str]:
        ts = [self.color.topic, self.depth.topic, self.camera_info.topic]
        ts += [c.topic for c in (self.gt_objects, self.gt_label, self.gt_camera_pose) if c is not None]
        return ts


def _is_gt_or_output(topic: str) -> bool:
    return topic.startswith("/ground_truth/") or topic.startswith("/csa6d/")


def _rank_color(c: ChannelInfo) -> tuple:
    t = c.topic.lower()
    return (0 if ("color" in t or "rgb" in t) else 1, 0 if c.schema_name in RAW_IMAGE_TYPES else 1, c.topic)


def _namespace(topic: str) -> str:
    return topic.rsplit("/", 1)[0] if "/" in topic.strip("/") else ""


def detect_streams(scan: FileScan, cfg: StreamConfig = StreamConfig()) -> Streams:
    """Choose colour, depth and camera-info channels; raise a clear error when missing."""
    by_topic = scan.by_topic()
    found = scan.describe_channels()

    def pick_override(topic: str, types: tuple, what: str) -> ChannelInfo:
        c = by_topic.get(topic)
        if c is None:
            raise NoRgbdStreamError(f"{scan.path}: {what} topic {topic!r} (from config) is not in the file; "
                                    f"found: {found}")
        if c.schema_name not in types:
            raise NoRgbdStreamError(f"{scan.path}: {what} topic {topic} has type {c.schema_name!r}, "
                                    f"expected one of {', '.join(types)}")
        return c

    images = [c for c in scan.channels if not _is_gt_or_output(c.topic)
              and c.schema_name in RAW_IMAGE_TYPES + COMPRESSED_IMAGE_TYPES]
    depth_like = [c for c in images if "depth" in c.topic.lower()]
    color_like = [c for c in images if c not in depth_like]
    img_types = RAW_IMAGE_TYPES + COMPRESSED_IMAGE_TYPES

    color = pick_override(cfg.color_topic, img_types, "colour") if cfg.color_topic else (
        sorted(color_like, key=_rank_color)[0] if color_like else None)
    depth = pick_override(cfg.depth_topic, img_types, "depth") if cfg.depth_topic else (
        sorted(depth_like, key=lambda c: (0 if c.schema_name in RAW_IMAGE_TYPES else 1, c.topic))[0]
        if depth_like else None)
    if color is None or depth is None:
        missing = " and ".join(w for w, c in (("colour", color), ("depth", depth)) if c is None)
        raise NoRgbdStreamError(
            f"{scan.path}: no RGB-D stream: found no {missing} image topic (image types "
            f"{', '.join(RAW_IMAGE_TYPES + COMPRESSED_IMAGE_TYPES)}; depth topics need 'depth' in the name "
            f"or source.depth_topic set); the file has: {found}")
    if cfg.camera_info_topic:
        info = pick_override(cfg.camera_info_topic, CAMERA_INFO_TYPES, "camera info")
    else:
        infos = [c for c in scan.channels if c.schema_name in CAMERA_INFO_TYPES]
        ns = _namespace(color.topic)
        infos.sort(key=lambda c: (0 if _namespace(c.topic) == ns else 1, 0 if "depth" not in c.topic else 1, c.topic))
        if not infos:
            raise MissingCameraInfoError(
                f"{scan.path}: colour {color.topic} and depth {depth.topic} found but no camera info "
                f"(types {', '.join(CAMERA_INFO_TYPES)}); the file has: {found}")
        info = infos[0]

    def gt(topic, types):
        c = by_topic.get(topic)
        return c if c is not None and c.schema_name in types else None

    return Streams(color=color, color_compressed=color.schema_name in COMPRESSED_IMAGE_TYPES,
                   depth=depth, depth_compressed=depth.schema_name in COMPRESSED_IMAGE_TYPES,
                   camera_info=info, gt_objects=gt(T.GT_OBJECTS, DETECTION_TYPES),
                   gt_label=gt(T.GT_LABEL, RAW_IMAGE_TYPES), gt_camera_pose=gt(T.GT_CAMERA_POSE, POSE_TYPES))
