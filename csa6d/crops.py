"""From a frame and an object mask to network inputs (numpy only).

Per object: a crop box around the mask (sides rounded up to multiples of 40 px and shifted to
stay inside the image, as the DenseFusion reference does), the mask pixels with valid depth
inside it, their back-projected 3-D points (metres, camera frame) and a fixed-size sample of
them — uniform random with wrap-padding (reference code) or farthest-point (paper).

Colour normalisation: ImageNet mean/std. With ``colour_range="0-255"`` it is applied to raw
0–255 values, exactly as the reference does (values of order ±1000); with ``"0-1"`` the
pixels are divided by 255 first (the usual torchvision convention, used by the small preset).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from geometry.camera import pixel_points

from .errors import InputError, TooFewPointsError

__all__ = ["IMAGENET_MEAN", "IMAGENET_STD", "SAMPLINGS", "Box", "ObjectCrop", "crop_box",
           "valid_depth", "sample_uniform", "sample_farthest", "normalise_rgb", "prepare_crop"]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
SAMPLINGS = ("uniform", "farthest")


@dataclass(frozen=True)
class Box:
    """Pixel box, half-open: rows top..bottom-1, columns left..right-1."""
    top: int
    bottom: int
    left: int
    right: int

    @property
    def height(self) -> int:
        return self.bottom - self.top

    @property
    def width(self) -> int:
        return self.right - self.left


@dataclass
class ObjectCrop:
    """Network inputs for one object.

    rgb: (3, h, w) float32 normalised crop; points: (N, 3) float32 metres, camera frame;
    choose: (N,) int64 indices into the crop's flattened h*w grid (row * w + col) of the
    sampled pixels, aligned with ``points``; n_valid: mask pixels with valid depth.
    """
    name: str
    box: Box
    rgb: np.ndarray
    points: np.ndarray
    choose: np.ndarray
    n_valid: int


def _side(extent: int, size: int, step: int) -> int:
    side = max(step, int(math.ceil(extent / step)) * step)
    if side > size:  # larger than the image: take the whole image, kept a multiple of 8
        side = size - size % 8
    return side


def _place(lo: int, hi: int, side: int, size: int) -> tuple[int, int]:
    """Centre an interval of length ``side`` on [lo, hi) and shift it inside [0, size)."""
    start = (lo + hi) // 2 - side // 2
    start = min(max(start, 0), size - side)
    return start, start + side


def crop_box(mask: np.ndarray, step: int = 40) -> Box:
    """Box around the True pixels of an (H, W) mask; sides rounded up to multiples of ``step``
    (a side longer than the image becomes the image size rounded down to a multiple of 8),
    centred on the mask and shifted to lie inside the image."""
    mask = np.asarray(mask, bool)
    if mask.ndim != 2:
        raise InputError(f"mask must be (H, W), got shape {mask.shape}")
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if len(rows) == 0:
        raise TooFewPointsError("empty mask")
    h, w = mask.shape
    r0, r1 = int(rows[0]), int(rows[-1]) + 1
    c0, c1 = int(cols[0]), int(cols[-1]) + 1
    top, bottom = _place(r0, r1, _side(r1 - r0, h, step), h)
    left, right = _place(c0, c1, _side(c1 - c0, w, step), w)
    return Box(top, bottom, left, right)


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """(H, W) bool: finite depth > 0 (0 means no measurement)."""
    depth = np.asarray(depth)
    return np.isfinite(depth) & (depth > 0)


def sample_uniform(n_available: int, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices (n_points,) into range(n_available): a random subset in ascending order, or all
    indices wrap-padded (0, 1, ..., n-1, 0, 1, ...) when there are fewer than n_points."""
    if n_available >= n_points:
        return np.sort(rng.choice(n_available, n_points, replace=False))
    return np.resize(np.arange(n_available), n_points)


def sample_farthest(points: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """Farthest-point sampling of (M, 3) points from a random start: indices (n_points,) in
    selection order; wrap-padded when M < n_points."""
    m = len(points)
    if m <= n_points:
        return np.resize(np.arange(m), n_points)
    pts = np.asarray(points, np.float64)
    chosen = np.empty(n_points, np.int64)
    chosen[0] = rng.integers(m)
    dist = np.sum((pts - pts[chosen[0]]) ** 2, axis=1)
    for k in range(1, n_points):
        chosen[k] = int(np.argmax(dist))
        np.minimum(dist, np.sum((pts - pts[chosen[k]]) ** 2, axis=1), out=dist)
    return chosen


def normalise_rgb(rgb: np.ndarray, colour_range: str = "0-255") -> np.ndarray:
    """(h, w, 3) uint8 RGB -> (3, h, w) float32 with the ImageNet mean/std applied to values in
    ``colour_range`` ("0-255": raw values, as the reference; "0-1": values / 255)."""
    x = np.asarray(rgb, np.float32)
    if colour_range == "0-1":
        x = x / 255.0
    elif colour_range != "0-255":
        raise InputError(f"colour_range {colour_range!r}: expected 0-255 or 0-1")
    return np.ascontiguousarray(((x - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1))


def prepare_crop(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray, *, n_points: int,
                 sampling: str = "uniform", colour_range: str = "0-255", min_pixels: int = 50,
                 rng: Optional[np.random.Generator] = None, name: str = "", step: int = 40) -> ObjectCrop:
    """Network inputs of one object from an (H, W, 3) uint8 RGB image, (H, W) depth in metres
    (0 or NaN = invalid), 3x3 intrinsics K and an (H, W) bool mask.

    Raises :class:`TooFewPointsError` (the reason in its message) when the mask has fewer
    than ``min_pixels`` pixels with valid depth inside its crop box.
    """
    if sampling not in SAMPLINGS:
        raise InputError(f"sampling {sampling!r}: expected one of {', '.join(SAMPLINGS)}")
    rgb = np.asarray(rgb)
    mask = np.asarray(mask, bool)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != mask.shape or np.shape(depth) != mask.shape:
        raise InputError(f"rgb {rgb.shape}, depth {np.shape(depth)} and mask {mask.shape} do not match (H, W[, 3])")
    rng = rng if rng is not None else np.random.default_rng(0)
    label = f"{name}: " if name else ""
    if not mask.any():
        raise TooFewPointsError(f"{label}empty mask")
    box = crop_box(mask, step)
    sub = (mask & valid_depth(depth))[box.top:box.bottom, box.left:box.right]
    flat = np.flatnonzero(sub)
    if len(flat) < min_pixels:
        raise TooFewPointsError(f"{label}{len(flat)} mask pixels with valid depth (need at least {min_pixels})")
    rows, cols = np.divmod(flat, box.width)
    points = pixel_points(depth, K, rows + box.top, cols + box.left)
    if sampling == "uniform":
        pick = sample_uniform(len(flat), n_points, rng)
    else:
        pick = sample_farthest(points, n_points, rng)
    crop = normalise_rgb(rgb[box.top:box.bottom, box.left:box.right], colour_range)
    return ObjectCrop(name, box, crop, points[pick].astype(np.float32), flat[pick].astype(np.int64), len(flat))
