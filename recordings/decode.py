"""Decoding image and calibration messages into numpy arrays.

Accepts decoded ROS 2 messages (sensor_msgs Image / CompressedImage / CameraInfo), Foxglove
messages (RawImage / CompressedImage / CameraCalibration, protobuf objects or JSON dicts).
Colour comes out as (H, W, 3) uint8 RGB; depth as (H, W) float32 metres (0 = invalid).
"""
from __future__ import annotations

import base64
import struct

import cv2
import numpy as np

from .errors import BadMessageError, UnsupportedEncodingError

__all__ = ["COLOR_ENCODINGS", "DEPTH_ENCODINGS", "decode_color", "decode_depth", "decode_label",
           "decode_compressed_color", "decode_compressed_depth", "camera_matrix", "field"]

COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def field(msg, name, default=None):
    """Attribute or dict access (decoded ROS 2 / protobuf objects and JSON dicts alike)."""
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


def _data_bytes(msg) -> bytes:
    data = field(msg, "data", b"")
    if isinstance(data, str):  # JSON encoding: base64
        return base64.b64decode(data)
    if isinstance(data, (list, tuple)):
        return bytes(data)
    return bytes(data) if not isinstance(data, bytes) else data


def _raw_array(msg, dtype, channels: int, where: str) -> np.ndarray:
    h, w = int(field(msg, "height")), int(field(msg, "width"))
    step = int(field(msg, "step", 0) or 0)
    data = _data_bytes(msg)
    itemsize = np.dtype(dtype).itemsize
    row = w * channels * itemsize
    step = step or row
    if len(data) < step * (h - 1) + row:
        raise BadMessageError(f"{where}: image data has {len(data)} bytes, expected {step * h} "
                              f"for {w}x{h} step {step}")
    big = bool(field(msg, "is_bigendian", 0))
    dt = np.dtype(dtype).newbyteorder(">" if big else "<") if itemsize > 1 else np.dtype(dtype)
    buf = np.frombuffer(data, dtype=np.uint8, count=step * (h - 1) + row)
    if step == row:
        a = np.frombuffer(data, dtype=dt, count=h * w * channels)
    else:
        rows = np.lib.stride_tricks.as_strided(buf, shape=(h, row), strides=(step, 1))
        a = np.ascontiguousarray(rows).view(dt)
    a = a.reshape(h, w, channels) if channels > 1 else a.reshape(h, w)
    return a.astype(dt.newbyteorder("="), copy=False) if itemsize > 1 else a


def decode_color(msg, where: str = "colour image") -> np.ndarray:
    """Raw image message -> (H, W, 3) uint8 RGB."""
    enc = str(field(msg, "encoding", "")).lower()
    if enc == "rgb8":
        return _raw_array(msg, np.uint8, 3, where)
    if enc == "bgr8":
        return _raw_array(msg, np.uint8, 3, where)[..., ::-1].copy()
    if enc == "rgba8":
        return np.ascontiguousarray(_raw_array(msg, np.uint8, 4, where)[..., :3])
    if enc == "bgra8":
        return _raw_array(msg, np.uint8, 4, where)[..., 2::-1].copy()
    if enc in ("mono8", "8uc1"):
        g = _raw_array(msg, np.uint8, 1, where)
        return np.repeat(g[..., None], 3, axis=2)
    raise UnsupportedEncodingError(f"{where}: encoding {enc!r} is not a supported colour encoding "
                                   f"(expected one of {', '.join(COLOR_ENCODINGS)})")


def decode_depth(msg, where: str = "depth image") -> np.ndarray:
    """Raw depth image message -> (H, W) float32 metres; 16UC1 is millimetres, 32FC1 metres."""
    raw_enc = str(field(msg, "encoding", ""))
    enc = raw_enc.upper()
    if enc in ("16UC1", "MONO16"):
        return _raw_array(msg, np.uint16, 1, where).astype(np.float32) * np.float32(0.001)
    if enc == "32FC1":
        d = _raw_array(msg, np.float32, 1, where).astype(np.float32, copy=True)
        d[~np.isfinite(d)] = 0.0
        return d
    raise UnsupportedEncodingError(f"{where}: encoding {raw_enc!r} is not a supported depth encoding "
                                   f"(expected one of {', '.join(DEPTH_ENCODINGS)})")


def decode_label(msg, where: str = "label image") -> np.ndarray:
    enc = str(field(msg, "encoding", "")).lower()
    if enc not in ("mono8", "8uc1"):
        raise UnsupportedEncodingError(f"{where}: encoding {enc!r}, expected mono8")
    return _raw_array(msg, np.uint8, 1, where).copy()


def decode_compressed_color(msg, where: str = "compressed colour image") -> np.ndarray:
    data = np.frombuffer(_data_bytes(msg), np.uint8)
    fmt = str(field(msg, "format", "")).lower()
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise BadMessageError(f"{where}: format {fmt!r} could not be decoded (expected png or jpeg)")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8:
        raise UnsupportedEncodingError(f"{where}: compressed colour has dtype {img.dtype}, expected 8 bit")
    # OpenCV decodes to BGR(A); a ROS "rgb8; png compressed rgb8" payload was written from RGB.
    if "compressed rgb" in fmt:
        return np.ascontiguousarray(img[..., :3])
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def decode_compressed_depth(msg, where: str = "compressed depth image") -> np.ndarray:
    """ROS compressedDepth (12-byte config header + PNG) or a plain 16-bit PNG -> metres."""
    fmt = str(field(msg, "format", ""))
    data = _data_bytes(msg)
    if "compresseddepth" in fmt.lower():
        if "rvl" in fmt.lower():
            raise UnsupportedEncodingError(f"{where}: compressedDepth RVL is not supported (format {fmt!r}); "
                                           "record with png compression")
        if len(data) < 12:
            raise BadMessageError(f"{where}: compressedDepth payload of {len(data)} bytes is too short")
        _, qa, qb = struct.unpack("<iff", data[:12])
        img = cv2.imdecode(np.frombuffer(data[12:], np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise BadMessageError(f"{where}: compressedDepth PNG could not be decoded")
        if fmt.split(";")[0].strip().upper() == "32FC1":
            inv = img.astype(np.float32)
            out = np.zeros_like(inv)
            valid = inv > 0
            out[valid] = qa / (inv[valid] - qb)
            return out.astype(np.float32)
        return img.astype(np.float32) * np.float32(0.001)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise UnsupportedEncodingError(f"{where}: format {fmt!r}: expected a 16-bit single-channel PNG "
                                       "(millimetres) or ROS compressedDepth")
    return img.astype(np.float32) * np.float32(0.001)


def camera_matrix(msg, where: str = "camera info") -> tuple[np.ndarray, int, int]:
    """CameraInfo (ROS: ``k``) or Foxglove CameraCalibration (``K``) -> (K 3x3, width, height)."""
    k = field(msg, "k", None)
    if k is None or len(list(k)) == 0:
        k = field(msg, "K", None)
    if k is None or len(list(k)) != 9:
        raise UnsupportedEncodingError(f"{where}: no 9-element intrinsic matrix k/K")
    K = np.asarray(list(k), float).reshape(3, 3)
    if not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise BadMessageError(f"{where}: intrinsics k = {K.ravel().tolist()} are zero or not finite (expected "
                              "fx = k[0] > 0, fy = k[4] > 0, all finite: an uncalibrated camera_info)")
    return K, int(field(msg, "width", 0)), int(field(msg, "height", 0))
