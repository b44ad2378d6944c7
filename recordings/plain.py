"""A recording as a camera driver writes it: colour, depth and camera_info, nothing else.

    write_plain("scene.mcap", "plain.mcap", driver="realsense", color_encoding="bgr8", depth_encoding="16UC1")

No object catalogue, no label images, no ground truth, no attachments: what a user's own ROS 2
bag of a RealSense, Azure Kinect, ZED or Orbbec camera holds. The topic names, frame ids and
default encodings are those drivers' (:data:`DRIVERS`); with ``decoys`` the driver's other image
topics are written too (the unregistered depth at the depth sensor's own size, infrared), as a
bag recorded with ``ros2 bag record -a`` has them. Compressed encodings go to image_transport's
topics (``<topic>/compressed``, ``<topic>/compressedDepth``).
"""
from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from typing import Iterable, Optional

import cv2
import numpy as np

from . import ros2_msgs as M
from .errors import RecordingError
from .frame import Frame

__all__ = ["Driver", "DRIVERS", "COLOR_CHOICES", "DEPTH_CHOICES", "write_plain", "plain_messages"]


@dataclass(frozen=True)
class Driver:
    """A camera driver's topic names (ROS 2 defaults) and its colour/depth encodings."""
    color: str
    depth: str                     # depth registered to the colour camera
    camera_info: str
    color_frame: str
    color_encoding: str
    depth_encoding: str
    decoy_depth: str = ""          # the depth sensor's own (unregistered) depth, at its own size
    decoy_info: str = ""
    decoy_ir: str = ""             # infrared (mono8)


DRIVERS = {
    "realsense": Driver("/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                        "/camera/color/camera_info", "camera_color_optical_frame", "rgb8", "16UC1",
                        "/camera/depth/image_rect_raw", "/camera/depth/camera_info", "/camera/infra1/image_rect_raw"),
    # realsense-ros 4.x launches its node in the namespace /camera with the name camera
    "realsense4": Driver("/camera/camera/color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw",
                         "/camera/camera/color/camera_info", "camera_color_optical_frame", "rgb8", "16UC1",
                         "/camera/camera/depth/image_rect_raw", "/camera/camera/depth/camera_info"),
    "kinect": Driver("/rgb/image_raw", "/depth_to_rgb/image_raw", "/rgb/camera_info", "rgb_camera_link", "bgra8",
                     "16UC1", "/depth/image_raw", "/depth/camera_info", "/ir/image_raw"),
    "zed": Driver("/zed/zed_node/rgb/image_rect_color", "/zed/zed_node/depth/depth_registered",
                  "/zed/zed_node/rgb/camera_info", "zed_left_camera_optical_frame", "bgra8", "32FC1",
                  decoy_ir="/zed/zed_node/confidence/confidence_map"),
    "orbbec": Driver("/camera/color/image_raw", "/camera/depth/image_raw", "/camera/color/camera_info",
                     "camera_color_optical_frame", "rgb8", "16UC1", decoy_ir="/camera/ir/image_raw"),
}
COLOR_CHOICES = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "jpeg", "png")
DEPTH_CHOICES = ("16UC1", "32FC1", "compressedDepth")


def _depth_mm(depth_m: np.ndarray) -> np.ndarray:
    d = np.nan_to_num(np.asarray(depth_m, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)


def _color_message(rgb: np.ndarray, encoding: str, stamp: int, frame_id: str, jpeg_quality: int):
    """(type, message) of the colour image in ``encoding`` (raw or image_transport compressed)."""
    if encoding in ("jpeg", "png"):
        ext, params = (".jpg", [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]) if encoding == "jpeg" else (".png", [])
        ok, buf = cv2.imencode(ext, np.ascontiguousarray(rgb[..., ::-1]), params)
        if not ok:
            raise RecordingError(f"colour image could not be encoded as {encoding}")
        return M.COMPRESSED_IMAGE, {"header": M.header(stamp, frame_id), "format": f"rgb8; {encoding} compressed bgr8",
                                    "data": buf.tobytes()}
    if encoding == "rgb8":
        a = rgb
    elif encoding == "bgr8":
        a = rgb[..., ::-1]
    elif encoding == "rgba8":
        a = np.concatenate([rgb, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif encoding == "bgra8":
        a = np.concatenate([rgb[..., ::-1], np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    elif encoding == "mono8":
        a = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    else:
        raise RecordingError(f"colour encoding {encoding!r}: expected one of {', '.join(COLOR_CHOICES)}")
    return M.IMAGE, M.image_msg(a, encoding, stamp, frame_id)


def _depth_message(depth_m: np.ndarray, encoding: str, stamp: int, frame_id: str):
    """(type, message): 16UC1 millimetres, 32FC1 metres (of the millimetre values, as a driver
    that measures millimetres publishes them), or image_transport's compressedDepth (its 12-byte
    configuration header, then a 16-bit PNG of millimetres)."""
    mm = _depth_mm(depth_m)
    if encoding == "16UC1":
        return M.IMAGE, M.image_msg(mm, "16UC1", stamp, frame_id)
    if encoding == "32FC1":
        m = mm.astype(np.float32) * np.float32(0.001)
        m[mm == 0] = np.nan                    # drivers publish no measurement as NaN in 32FC1
        return M.IMAGE, M.image_msg(m, "32FC1", stamp, frame_id)
    if encoding == "compressedDepth":
        ok, buf = cv2.imencode(".png", mm)
        if not ok:
            raise RecordingError("depth image could not be encoded as PNG")
        head = struct.pack("<iff", 0, 0.0, 0.0)       # compressionFormat 0 (INV_DEPTH), no quantisation for 16UC1
        return M.COMPRESSED_IMAGE, {"header": M.header(stamp, frame_id), "format": "16UC1; compressedDepth png",
                                    "data": head + buf.tobytes()}
    raise RecordingError(f"depth encoding {encoding!r}: expected one of {', '.join(DEPTH_CHOICES)}")


def _topic(base: str, typ: str, depth: bool) -> str:
    return base if typ == M.IMAGE else base + ("/compressedDepth" if depth else "/compressed")


def plain_messages(frame: Frame, driver: Driver, color_encoding: str, depth_encoding: str, decoys: bool = False,
                   jpeg_quality: int = 95) -> Iterable[tuple[str, str, dict]]:
    """(topic, type, message) of one frame as ``driver`` publishes it."""
    st, h, w = frame.stamp_ns, frame.rgb.shape[0], frame.rgb.shape[1]
    ct, cm = _color_message(frame.rgb, color_encoding, st, driver.color_frame, jpeg_quality)
    dt, dm = _depth_message(frame.depth, depth_encoding, st, driver.color_frame)
    yield _topic(driver.color, ct, False), ct, cm
    yield _topic(driver.depth, dt, True), dt, dm
    yield driver.camera_info, M.CAMERA_INFO, M.camera_info_msg(frame.K, w, h, st, driver.color_frame)
    if decoys and driver.decoy_depth:            # the depth sensor's own image: another size, another camera
        small = np.ascontiguousarray(frame.depth[::2, ::2])
        yield driver.decoy_depth, M.IMAGE, M.image_msg(_depth_mm(small), "16UC1", st, "camera_depth_optical_frame")
        K = np.asarray(frame.K, float).copy()
        K[:2] *= 0.5
        yield driver.decoy_info, M.CAMERA_INFO, M.camera_info_msg(K, w // 2, h // 2, st, "camera_depth_optical_frame")
    if decoys and driver.decoy_ir:
        ir = cv2.cvtColor(np.ascontiguousarray(frame.rgb), cv2.COLOR_RGB2GRAY)
        yield driver.decoy_ir, M.IMAGE, M.image_msg(ir, "mono8", st, "camera_infra1_optical_frame")


def write_plain(in_path: str | os.PathLike, out_path: str | os.PathLike, driver: str = "realsense",
                color_encoding: Optional[str] = None, depth_encoding: Optional[str] = None, decoys: bool = False,
                compression: str = "zstd", max_frames: int = 0) -> int:
    """Re-record ``in_path``'s RGB-D frames as ``driver`` would have (no catalogue, labels, ground
    truth or attachments); encodings default to the driver's. Returns the frames written."""
    from .reader import open_recording
    from .writer import RecordingWriter
    if driver not in DRIVERS:
        raise RecordingError(f"driver {driver!r}: expected one of {', '.join(DRIVERS)}")
    d = DRIVERS[driver]
    ce, de = color_encoding or d.color_encoding, depth_encoding or d.depth_encoding
    if ce not in COLOR_CHOICES:
        raise RecordingError(f"colour encoding {ce!r}: expected one of {', '.join(COLOR_CHOICES)}")
    if de not in DEPTH_CHOICES:
        raise RecordingError(f"depth encoding {de!r}: expected one of {', '.join(DEPTH_CHOICES)}")
    n = 0
    with RecordingWriter(out_path, None, compression=compression, write_ground_truth=False) as w:
        for frame in open_recording(in_path).frames(stop=max_frames or None):
            for topic, typ, msg in plain_messages(frame, d, ce, de, decoys):
                w.write(topic, typ, msg, frame.stamp_ns)
            n += 1
    return n
