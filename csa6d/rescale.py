"""Frames resized to the focal length a network was trained at.

A network learns objects at the pixel size its training frames showed them; what sets that
size is the focal length in pixels, not the image size. A checkpoint that records
``focal_px`` (the training frames' fx) sees every frame resized by ``focal_px / fx`` first,
so a model trained on 320x240 renders of the YCB-Video camera (fx 533 px) runs on the
640x480 recordings (fx 1067 px) and on any other camera alike.
"""
from __future__ import annotations

from typing import Mapping, Optional

import cv2
import numpy as np

__all__ = ["frame_scale", "scale_intrinsics", "rescale_images"]

_TOLERANCE = 0.02     # scales within 2 % of 1 leave the frame as it is


def frame_scale(focal_px: float, K: np.ndarray) -> float:
    """Resize factor for a frame with intrinsics ``K`` (3x3) for a network trained at
    ``focal_px`` pixels (0 = no preference: 1.0)."""
    if not focal_px:
        return 1.0
    s = float(focal_px) / float(K[0, 0])
    return 1.0 if abs(s - 1.0) < _TOLERANCE else s


def _size(shape, s: float) -> tuple[int, int]:
    h, w = shape[:2]
    return max(8, int(round(w * s))), max(8, int(round(h * s)))


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """Intrinsics of the image resized by (sx, sy) (pixel centres at integer coordinates)."""
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 1] *= sx
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return K2


def rescale_images(s: float, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray,
                   label: Optional[np.ndarray] = None, masks: Optional[Mapping[str, np.ndarray]] = None):
    """(rgb, depth, K, label, masks) resized by ``s``: colour by area averaging, depth, label
    and masks by nearest neighbour (no mixed depths at edges). Unchanged when ``s`` is 1."""
    if s == 1.0:
        return rgb, depth, K, label, masks
    W, H = _size(np.shape(rgb), s)
    h, w = np.shape(rgb)[:2]
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    rgb2 = cv2.resize(np.ascontiguousarray(rgb), (W, H), interpolation=interp)
    depth2 = cv2.resize(np.ascontiguousarray(depth, dtype=np.float32), (W, H), interpolation=cv2.INTER_NEAREST)
    K2 = scale_intrinsics(K, W / w, H / h)
    label2 = None if label is None else cv2.resize(np.ascontiguousarray(label), (W, H),
                                                    interpolation=cv2.INTER_NEAREST)
    masks2 = None if masks is None else {
        k: cv2.resize(np.asarray(m, np.uint8), (W, H), interpolation=cv2.INTER_NEAREST).astype(bool)
        for k, m in masks.items()}
    return rgb2, depth2, K2, label2, masks2
