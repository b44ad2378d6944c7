"""Finding the RGB-D streams of a recording by message type, with overrides."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from . import topics as T
from .errors import MissingCameraInfoError, NoRgbdStreamError
from .mcap_io import ChannelInfo, FileScan

__all__ = ["StreamConfig", "Streams", "detect_streams", "choose_rgbd", "RAW_IMAGE_TYPES", "COMPRESSED_IMAGE_TYPES",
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
    why: str = ""                                  # why these topics were taken (choose_rgbd)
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


# Depth registered to the colour camera, by the names common drivers give it (RealSense,
# Azure Kinect, ZED, Orbbec / Astra, openni2): preferred over the sensor's own depth geometry.
REGISTERED_DEPTH = ("aligned_depth_to_color", "aligned_depth_to_rgb", "depth_to_rgb", "depth_to_color",
                    "depth_registered", "depth/registered", "registered_depth")
# Colour re-projected into the depth camera (Azure Kinect rgb_to_depth): colour, but of the depth geometry.
COLOR_IN_DEPTH = ("rgb_to_depth", "color_to_depth")
_INFRARED = ("infra", "/ir/", "/ir", "ir_", "confidence", "disparity")


def _parts(topic: str) -> list[str]:
    return [p for p in topic.lower().split("/") if p]


def _is_depth(topic: str) -> bool:
    t = topic.lower()
    return "depth" in t and not any(k in t for k in COLOR_IN_DEPTH)


_TRANSPORTS = ("compressed", "compresseddepth", "theora", "zstd")     # image_transport's topic suffixes


def _image_parts(topic: str) -> list[str]:
    """The topic's parts without image_transport's suffix."""
    parts = _parts(topic)
    while parts and parts[-1] in _TRANSPORTS:
        parts.pop()
    return parts


def _stream_folder(topic: str) -> tuple:
    """The image's folder: ``/camera/color`` for ``/camera/color/image_raw/compressed``."""
    return tuple(_image_parts(topic)[:-1])


def _camera_root(topic: str) -> tuple:
    """The camera's namespace: the topic's parts before the stream's own folder (``color``,
    ``rgb``, ``aligned_depth_to_color``, ``depth``, ...)."""
    parts = _image_parts(topic)
    if parts and (parts[-1].startswith("image") or parts[-1] in ("depth_registered", "depth_raw")):
        parts.pop()
    return tuple(parts[:-1])


def _common(a, b) -> int:
    """Length of the common prefix of two part sequences."""
    n = 0
    for x, y in zip(a, b):
        if x != y:
            break
        n += 1
    return n


def _color_rank(c: ChannelInfo) -> tuple:
    t = c.topic.lower()
    folder = "/".join(_stream_folder(t))
    named = "color" in t or "rgb" in t
    return (0 if named and not any(k in t for k in COLOR_IN_DEPTH) else 1 if named else 2,
            0 if "color" in folder or "rgb" in folder else 1,       # ZED: rgb/image_rect_color before left/...
            1 if any(k in t for k in _INFRARED) else 0,
            0 if "rect" in t or "image_raw" in t else 1,
            0 if c.schema_name in RAW_IMAGE_TYPES else 1, c.topic)


def _pair_rank(color: ChannelInfo, depth: ChannelInfo) -> tuple:
    """Lower is better: depth registered to this colour camera, the same camera, raw before
    compressed, then names."""
    t = depth.topic.lower()
    registered = any(k in t for k in REGISTERED_DEPTH)
    cr, dr = _camera_root(color.topic), _camera_root(depth.topic)
    return (0 if registered else 1, 0 if cr == dr else 1, -_common(cr, dr), _color_rank(color),
            0 if depth.schema_name in RAW_IMAGE_TYPES else 1, depth.topic)


def _info_rank(info: ChannelInfo, color: ChannelInfo) -> tuple:
    """The colour stream's own camera_info first (``/camera/color/camera_info`` for
    ``/camera/color/image_raw``), then that of depth registered to it (the same intrinsics), then
    the longest common namespace; a depth camera's own last."""
    folder, cfolder = _parts(info.topic)[:-1], list(_stream_folder(color.topic))
    t = info.topic.lower()
    return (0 if folder == cfolder else 1 if any(k in t for k in REGISTERED_DEPTH) else 2, -_common(folder, cfolder),
            1 if _is_depth(t) else 0, info.topic)


def choose_rgbd(images: list[ChannelInfo], color_topic: str = "", depth_topic: str = "") \
        -> tuple[Optional[ChannelInfo], Optional[ChannelInfo], str]:
    """The colour and depth channels among ``images`` (pinned ones kept) and why: depth registered
    to the colour camera by the drivers' names (:data:`REGISTERED_DEPTH`), the same camera's
    namespace, raw before compressed."""
    depth_like = [c for c in images if _is_depth(c.topic)]
    color_like = [c for c in images if c not in depth_like]
    colors = [c for c in color_like if c.topic == color_topic] if color_topic else color_like
    depths = [c for c in depth_like + color_like if c.topic == depth_topic] if depth_topic else depth_like
    if not colors or not depths:
        return (colors[0] if colors else None), (depths[0] if depths else None), ""
    color, depth = min(((c, d) for c in colors for d in depths if c is not d), key=lambda cd: _pair_rank(*cd),
                       default=(colors[0], depths[0]))
    why = []
    if color_topic or depth_topic:
        why.append("given by --color/--depth (source.color_topic/depth_topic)")
    if any(k in depth.topic.lower() for k in REGISTERED_DEPTH):
        why.append("depth registered to the colour camera by its name")
    elif len(depth_like) > 1:
        why.append("no depth topic named as registered to the colour camera: the one of the same camera")
    if _camera_root(color.topic) == _camera_root(depth.topic) and len(colors) > 1:
        why.append("colour of the same camera")
    if depth.schema_name in COMPRESSED_IMAGE_TYPES or color.schema_name in COMPRESSED_IMAGE_TYPES:
        why.append("compressed (no raw topic of that camera)")
    others = [c.topic for c in images if c is not color and c is not depth]
    if others:
        why.append("not taken: " + ", ".join(others))
    return color, depth, "; ".join(why) or "the only colour and depth image topics"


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

    img_types = RAW_IMAGE_TYPES + COMPRESSED_IMAGE_TYPES
    if cfg.color_topic:
        pick_override(cfg.color_topic, img_types, "colour")
    if cfg.depth_topic:
        pick_override(cfg.depth_topic, img_types, "depth")
    images = [c for c in scan.channels if not _is_gt_or_output(c.topic) and c.schema_name in img_types]
    color, depth, why = choose_rgbd(images, cfg.color_topic, cfg.depth_topic)
    if color is None or depth is None:
        missing = " and ".join(w for w, c in (("colour", color), ("depth", depth)) if c is None)
        raise NoRgbdStreamError(
            f"{scan.path}: no RGB-D stream: found no {missing} image topic (image types "
            f"{', '.join(RAW_IMAGE_TYPES + COMPRESSED_IMAGE_TYPES)}; depth topics need 'depth' in the name "
            f"or --depth TOPIC (source.depth_topic)); the file has: {found}")
    if cfg.camera_info_topic:
        info = pick_override(cfg.camera_info_topic, CAMERA_INFO_TYPES, "camera info")
    else:
        infos = [c for c in scan.channels if c.schema_name in CAMERA_INFO_TYPES]
        infos.sort(key=lambda c: _info_rank(c, color))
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
                   camera_info=info, why=why, gt_objects=gt(T.GT_OBJECTS, DETECTION_TYPES),
                   gt_label=gt(T.GT_LABEL, RAW_IMAGE_TYPES), gt_camera_pose=gt(T.GT_CAMERA_POSE, POSE_TYPES))
