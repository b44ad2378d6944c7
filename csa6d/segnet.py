"""The segmentation network (:func:`SegNet`) and its input (:func:`depth_features`).

Four stride-2 encoder stages (conv3x3 s2 + GroupNorm + ReLU, then conv3x3 + GroupNorm + ReLU;
widths ``widths``), a U-Net decoder (bilinear x2, concatenation with the skip, conv3x3 +
GroupNorm + ReLU), logits at half resolution, bilinearly resized to the input. Input: the frame
(optionally resized by ``scale``), ImageNet-normalised 0-1 colours, and for a network trained
with ``seg.depth = true`` three depth channels (:func:`depth_features`). torch is imported when
the network is built. Inference: :mod:`csa6d.segmentation`; training: :mod:`csa6d.segmentation_train`.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["SEG_FORMAT", "SEG_VERSION", "SegNet", "depth_features", "normalise", "pad16"]

SEG_FORMAT = "csa6d-segmentation"
SEG_VERSION = 1
_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
_STD = np.array([0.229, 0.224, 0.225], np.float32)


def _groups(ch: int) -> int:
    for g in (8, 4, 2):
        if ch % g == 0:
            return g
    return 1


def SegNet(widths: Sequence[int] = (16, 32, 64, 96), n_classes: int = 7, in_channels: int = 3):
    """Build the encoder-decoder (a torch module; torch imported here); ``in_channels`` 3 (RGB)
    or 6 (RGB + :func:`depth_features`)."""
    return _segnet_class()(tuple(widths), n_classes, in_channels)


_SEGNET = None


def _segnet_class():
    global _SEGNET
    if _SEGNET is not None:
        return _SEGNET
    import torch
    import torch.nn.functional as F
    from torch import nn

    def block(cin, cout, stride):
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.GroupNorm(_groups(cout), cout), nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.GroupNorm(_groups(cout), cout), nn.ReLU(inplace=True))

    class _SegNet(nn.Module):
        """(B, C, H, W) normalised -> (B, n_classes, H, W) logits; H, W multiples of 16."""

        def __init__(self, widths: tuple, n_classes: int, in_channels: int = 3):
            super().__init__()
            self.widths, self.n_classes, self.in_channels = widths, n_classes, in_channels
            chans = (in_channels,) + widths
            self.down = nn.ModuleList(block(chans[i], chans[i + 1], 2) for i in range(len(widths)))
            self.up = nn.ModuleList()
            for i in range(len(widths) - 1, 0, -1):
                cin = (widths[i] if i == len(widths) - 1 else widths[i]) + widths[i - 1]
                self.up.append(nn.Sequential(nn.Conv2d(cin, widths[i - 1], 3, 1, 1, bias=False),
                                             nn.GroupNorm(_groups(widths[i - 1]), widths[i - 1]), nn.ReLU(inplace=True)))
            self.head = nn.Conv2d(widths[0], n_classes, 1)

        def forward(self, x):
            size = x.shape[2:]
            skips = []
            for stage in self.down:
                x = stage(x)
                skips.append(x)
            x = skips.pop()
            for conv in self.up:
                s = skips.pop()
                x = F.interpolate(x, size=s.shape[2:], mode="bilinear", align_corners=False)
                x = conv(torch.cat([x, s], dim=1))
            return F.interpolate(self.head(x), size=size, mode="bilinear", align_corners=False)

    _SEGNET = _SegNet
    return _SEGNET


def normalise(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, H, W) float32 ImageNet-normalised 0-1 colours."""
    x = (np.asarray(rgb, np.float32) / 255.0 - _MEAN) / _STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def depth_features(depth_m: np.ndarray, relief_range: float = 0.15, window_px: int = 120) -> np.ndarray:
    """(H, W) depth in metres (0 or non-finite = none) -> (3, H, W) float32 network input:

    * relief: how far each pixel stands out of its surroundings, (median depth over a window of
      about ``window_px`` pixels) - depth, clipped to +-``relief_range`` metres and scaled to
      [-1, 1]; objects on a table stand out, walls and tables do not;
    * disparity: 0.5 m / depth, clipped to [0, 2] (near = large);
    * valid: 1 where there is depth.

    Holes take the relief 0 and disparity 0. Computed at 1/8 size, resized back (nearest)."""
    import cv2
    from scipy.ndimage import grey_dilation, median_filter
    d = np.asarray(depth_m, np.float32)
    valid = np.isfinite(d) & (d > 0)
    d = np.where(valid, d, 0.0).astype(np.float32)
    h, w = d.shape
    f = 8
    small = cv2.resize(d, (max(1, w // f), max(1, h // f)), interpolation=cv2.INTER_NEAREST)
    for _ in range(3):                                     # fill holes from valid neighbours (farthest)
        hole = small <= 0
        if not hole.any():
            break
        small = np.where(hole, grey_dilation(small, size=3), small)
    if (small <= 0).any():
        small[small <= 0] = float(np.median(small[small > 0])) if (small > 0).any() else 1.0
    k = max(3, (window_px // f) | 1)
    back = cv2.resize(median_filter(small, size=k, mode="nearest"), (w, h), interpolation=cv2.INTER_LINEAR)
    relief = np.where(valid, np.clip((back - d) / relief_range, -1.0, 1.0), 0.0)
    disp = np.where(valid, np.clip(0.5 / np.maximum(d, 1e-3), 0.0, 2.0), 0.0)
    return np.stack([relief, disp, valid.astype(np.float32)]).astype(np.float32)


def pad16(h: int, w: int) -> tuple[int, int]:
    return (-h) % 16, (-w) % 16
