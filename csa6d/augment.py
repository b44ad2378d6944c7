"""Training-time augmentation of the parent design (numpy / OpenCV, no torch).

All functions take an explicit ``numpy.random.Generator`` so that a seed reproduces them.

* :func:`colour_jitter` — brightness, contrast, saturation (factors in [1-a, 1+a]) and hue
  (shift in [-h, h] of a full turn), applied in random order like torchvision's ColorJitter;
  parent values (0.2, 0.2, 0.2, 0.05).
* :func:`translation_noise` — one uniform ±a metre offset per sample, added to the
  observed cloud and the target points alike (parent: 3 cm).
* :func:`random_background` — replaces the non-object pixels of a synthetic crop by a random
  texture (noise, gradient, stripes or a patch of another crop).
* :func:`pixel_noise` — additive Gaussian pixel noise.
* :func:`paste_occluder` — pastes another object's pixels over the crop and removes them
  from the target's mask.
"""
from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np

__all__ = ["colour_jitter", "translation_noise", "random_background", "pixel_noise", "paste_occluder",
           "random_texture"]


def _blend(a: np.ndarray, b: np.ndarray, f: float) -> np.ndarray:
    return np.clip(f * a + (1.0 - f) * b, 0.0, 255.0)


def colour_jitter(rgb: np.ndarray, rng: np.random.Generator,
                  strength: Sequence[float] = (0.2, 0.2, 0.2, 0.05)) -> np.ndarray:
    """(h, w, 3) uint8 RGB -> jittered uint8 RGB."""
    b, c, s, h = (float(x) for x in strength)
    x = rgb.astype(np.float32)
    for op in rng.permutation(4):
        if op == 0 and b > 0:
            x = np.clip(x * rng.uniform(1 - b, 1 + b), 0, 255)
        elif op == 1 and c > 0:
            grey = float((x @ np.array([0.299, 0.587, 0.114], np.float32)).mean())
            x = _blend(x, np.full_like(x, grey), rng.uniform(1 - c, 1 + c))
        elif op == 2 and s > 0:
            grey = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
            x = _blend(x, np.broadcast_to(grey, x.shape), rng.uniform(1 - s, 1 + s))
        elif op == 3 and h > 0:
            hsv = cv2.cvtColor(np.clip(x, 0, 255).astype(np.uint8), cv2.COLOR_RGB2HSV_FULL)
            shift = int(round(rng.uniform(-h, h) * 256)) % 256
            hsv[..., 0] = (hsv[..., 0].astype(np.int32) + shift).astype(np.uint8)
            x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


def translation_noise(rng: np.random.Generator, amplitude_m: float = 0.03) -> np.ndarray:
    """A (3,) float32 offset, uniform in [-a, a] per axis, metres."""
    return rng.uniform(-amplitude_m, amplitude_m, 3).astype(np.float32)


def random_texture(shape: tuple[int, int], rng: np.random.Generator,
                   patches: Optional[Sequence[np.ndarray]] = None) -> np.ndarray:
    """An (h, w, 3) uint8 random background: smooth noise, a colour gradient, stripes, or a
    resized patch from ``patches`` (other crops)."""
    h, w = shape
    kind = int(rng.integers(4 if patches else 3))
    if kind == 0:
        small = rng.integers(0, 256, (max(2, h // 8), max(2, w // 8), 3), dtype=np.uint8)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    if kind == 1:
        c0, c1 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
        t = np.linspace(0, 1, w if rng.random() < 0.5 else h, dtype=np.float32)
        g = (c0[None] * (1 - t[:, None]) + c1[None] * t[:, None]).astype(np.uint8)
        return np.broadcast_to(g[None] if len(t) == w else g[:, None], (h, w, 3)).copy()
    if kind == 2:
        period = rng.uniform(4, 24)
        ang = rng.uniform(0, np.pi)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        m = (np.sin((xx * np.cos(ang) + yy * np.sin(ang)) * 2 * np.pi / period) > 0)[..., None]
        c0, c1 = rng.integers(0, 256, 3).astype(np.uint8), rng.integers(0, 256, 3).astype(np.uint8)
        return np.where(m, c0, c1).astype(np.uint8)
    p = patches[int(rng.integers(len(patches)))]
    return cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR)


def random_background(rgb: np.ndarray, keep: np.ndarray, rng: np.random.Generator,
                      patches: Optional[Sequence[np.ndarray]] = None) -> np.ndarray:
    """Replace the pixels of an (h, w, 3) uint8 crop outside the (h, w) bool ``keep`` mask."""
    bg = random_texture(rgb.shape[:2], rng, patches)
    return np.where(keep[..., None], rgb, bg)


def pixel_noise(rgb: np.ndarray, rng: np.random.Generator, sigma: float) -> np.ndarray:
    """Additive Gaussian noise of standard deviation ``sigma`` (0-255 units), uint8 out."""
    if sigma <= 0:
        return rgb
    noisy = rgb.astype(np.float32) + rng.normal(0.0, sigma, rgb.shape).astype(np.float32)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def paste_occluder(rgb: np.ndarray, mask: np.ndarray, occ_rgb: np.ndarray, occ_mask: np.ndarray,
                   rng: np.random.Generator, max_hidden: float = 0.5,
                   min_left: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Paste the masked pixels of another crop (occ_rgb (h2, w2, 3), occ_mask (h2, w2) bool)
    at a random place over an (h, w, 3) crop; the covered pixels leave ``mask``.

    Placement is retried a few times so that at most ``max_hidden`` of the mask is hidden
    and at least ``min_left`` pixels stay; returns the inputs unchanged if no placement
    qualifies. Returns (rgb, mask) copies.
    """
    h, w = mask.shape
    n0 = int(mask.sum())
    if n0 == 0 or not occ_mask.any():
        return rgb, mask
    oh, ow = occ_mask.shape
    scale = float(rng.uniform(0.5, 1.0)) * min(1.0, h / oh, w / ow)
    if scale < 1.0:
        nh, nw = max(1, int(oh * scale)), max(1, int(ow * scale))
        occ_rgb = cv2.resize(occ_rgb, (nw, nh), interpolation=cv2.INTER_LINEAR)
        occ_mask = cv2.resize(occ_mask.astype(np.uint8), (nw, nh), interpolation=cv2.INTER_NEAREST) > 0
        oh, ow = nh, nw
    for _ in range(5):
        top = int(rng.integers(-oh // 2, h - oh // 2))
        left = int(rng.integers(-ow // 2, w - ow // 2))
        r0, r1 = max(0, top), min(h, top + oh)
        c0, c1 = max(0, left), min(w, left + ow)
        if r1 <= r0 or c1 <= c0:
            continue
        cover = np.zeros((h, w), bool)
        cover[r0:r1, c0:c1] = occ_mask[r0 - top:r1 - top, c0 - left:c1 - left]
        left_px = int((mask & ~cover).sum())
        if left_px < min_left or left_px < (1.0 - max_hidden) * n0 or left_px == n0:
            continue
        out = rgb.copy()
        out[r0:r1, c0:c1][cover[r0:r1, c0:c1]] = occ_rgb[r0 - top:r1 - top, c0 - left:c1 - left][
            occ_mask[r0 - top:r1 - top, c0 - left:c1 - left]]
        return out, mask & ~cover
    return rgb, mask
