"""Semantic segmentation of the known objects: the inference API the pipeline uses and the
network's checkpoint (the network itself: :mod:`csa6d.segnet`; its training, ``csa6d
train-seg``: :mod:`csa6d.segmentation_train`).

    seg = Segmenter.from_checkpoint("models/demo/seg-small.pt", device="cpu")
    seg.names                    # object names; class k + 1 is names[k], 0 is background
    label = seg.predict(rgb)     # (H, W, 3) uint8 -> (H, W) uint8 class per pixel
    masks = seg.masks(rgb)       # {name: (H, W) bool} of the objects present

Checkpoint (``torch.load(..., weights_only=True)``: tensors and plain data only)::

    {"format": "csa6d-segmentation", "version": 1, "state_dict": {...},
     "config": {"widths": [...], "n_classes": int, "scale": float, "focal_px": float,
                "in_channels": 3 | 6}, "names": [...], "extra": {...}}
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import CheckpointError, InputError
from .segnet import SEG_FORMAT, SEG_VERSION, SegNet, depth_features, normalise, pad16

__all__ = ["Segmenter", "save_segmenter"]

log = logging.getLogger(__name__)


class Segmenter:
    """Inference wrapper: a trained :class:`SegNet` and its object names. ``channels_last``:
    the network's weights and input in NHWC layout (oneDNN's faster convolutions on CPU: the
    shipped networks' forward 1.1-1.6x faster on a 2-core test machine; the weights are changed
    in place, so :meth:`from_checkpoint` sets it on CPU, training's validation does not)."""

    def __init__(self, model, names: Sequence[str], scale: float = 1.0, device: str = "cpu", focal_px: float = 0.0,
                 channels_last: bool = False):
        self.model = model.to(device).eval()
        self.channels_last = bool(channels_last)
        if self.channels_last:
            import torch
            self.model.to(memory_format=torch.channels_last)
        self.names = list(names)
        self.scale = float(scale)
        self.focal_px = float(focal_px)     # fx the network was trained at; frames with K are resized to it
        self.bf16 = False                   # bfloat16 autocast (CPU AMX / AVX-512 BF16, CUDA)
        self.device = device
        if model.n_classes != len(self.names) + 1:
            raise CheckpointError(f"segmentation network has {model.n_classes} classes for {len(self.names)} names")

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu") -> "Segmenter":
        import torch
        try:
            ck = torch.load(path, map_location=device, weights_only=True)
        except FileNotFoundError:
            raise CheckpointError(f"{path}: no such segmentation checkpoint") from None
        except Exception as e:
            raise CheckpointError(f"{path}: not a readable weights-only checkpoint ({type(e).__name__}: {e})") from None
        if not isinstance(ck, dict) or ck.get("format") != SEG_FORMAT:
            raise CheckpointError(f"{path}: not a {SEG_FORMAT} file")
        if ck.get("version") != SEG_VERSION:
            raise CheckpointError(f"{path}: segmentation checkpoint version {ck.get('version')!r}, "
                                  f"this code reads {SEG_VERSION}")
        c = ck["config"]
        model = SegNet(c["widths"], int(c["n_classes"]), int(c.get("in_channels", 3)))
        try:
            model.load_state_dict(ck["state_dict"], strict=True)
        except RuntimeError as e:
            raise CheckpointError(f"{path}: weights do not match the config: {e}") from None
        return cls(model, ck["names"], float(c.get("scale", 1.0)), device, float(c.get("focal_px", 0.0)),
                   channels_last=torch.device(device).type == "cpu")

    def input_scale(self, K: Optional[np.ndarray] = None) -> float:
        """Resize factor for a frame with intrinsics ``K``: to the training focal length when
        both are known, else the configured ``scale``."""
        from .rescale import frame_scale
        if self.focal_px and K is not None:
            return frame_scale(self.focal_px, np.asarray(K, float))
        return self.scale

    @property
    def uses_depth(self) -> bool:
        """Whether the network also takes the depth image (trained with ``seg.depth``)."""
        return getattr(self.model, "in_channels", 3) > 3

    def logits(self, rgb: np.ndarray, K: Optional[np.ndarray] = None, depth: Optional[np.ndarray] = None,
               classes_innermost: bool = False, size: Optional[tuple] = None):
        """(H, W, 3) uint8 -> (n_classes, H, W) float tensor (torch); ``K`` (3x3) lets the
        frame be resized to the training focal length; ``depth`` (H, W) metres, required by a
        network that uses depth. ``classes_innermost``: stored channels-last, a pixel's classes
        side by side (what the per-pixel argmax wants: 10x faster than over planes at 640x480 and
        22 classes); else one contiguous plane per class (what the softmax over classes wants).
        ``size`` (h, w): the scores resized to it instead of the frame's (H, W)."""
        out_hw = None if size is None else (int(size[0]), int(size[1]))
        import cv2
        import torch
        import torch.nn.functional as F
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"rgb must be (H, W, 3), got {rgb.shape}")
        h, w = rgb.shape[:2]
        x = rgb
        if self.uses_depth:
            if depth is None:
                raise InputError("this segmentation network uses depth (trained with seg.depth = true): "
                                 "the frame has no depth image")
            depth = np.asarray(depth, np.float32)
            if depth.shape != (h, w):
                raise InputError(f"depth is {depth.shape}, the colour image {(h, w)}")
        scale = self.input_scale(K)
        if scale != 1.0:
            size = (max(16, int(round(w * scale))), max(16, int(round(h * scale))))
            x = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
            if self.uses_depth:
                depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        arr = normalise(x)
        if self.uses_depth:
            arr = np.concatenate([arr, depth_features(depth)])
        t = torch.from_numpy(arr)[None].to(self.device)
        ph, pw = pad16(*t.shape[2:])
        if ph or pw:
            t = F.pad(t, (0, pw, 0, ph), mode="replicate")
        import contextlib
        amp = torch.autocast(device_type=torch.device(self.device).type, dtype=torch.bfloat16) if self.bf16 \
            else contextlib.nullcontext()
        if self.channels_last:
            t = t.contiguous(memory_format=torch.channels_last)
        with torch.inference_mode(), amp:
            out = self.model(t)[:, :, :t.shape[2] - ph, :t.shape[3] - pw].float().contiguous(
                memory_format=torch.channels_last if classes_innermost else torch.contiguous_format)
            out_hw = out_hw or (h, w)
            if out.shape[2:] != out_hw:
                out = F.interpolate(out, size=out_hw, mode="bilinear", align_corners=False)
        return out[0]

    def probabilities(self, rgb: np.ndarray, K: Optional[np.ndarray] = None,
                      depth: Optional[np.ndarray] = None, size: Optional[tuple] = None) -> np.ndarray:
        """(n_classes, H, W) float32 class probabilities (softmax; class 0 background); ``size``
        (h, w): at that size instead."""
        import torch
        return torch.softmax(self.logits(rgb, K, depth, size=size), dim=0).cpu().numpy()

    def predict(self, rgb: np.ndarray, K: Optional[np.ndarray] = None,
                depth: Optional[np.ndarray] = None) -> np.ndarray:
        """(H, W, 3) uint8 RGB (+ depth, metres, for a network that uses it) -> (H, W) uint8:
        0 background, k = names[k - 1]."""
        logits = self.logits(rgb, K, depth, classes_innermost=True)
        return logits.argmax(dim=0).to(dtype=__import__("torch").uint8).cpu().numpy()

    def masks(self, rgb: np.ndarray, min_pixels: int = 1, K: Optional[np.ndarray] = None,
              depth: Optional[np.ndarray] = None) -> dict:
        """{name: (H, W) bool} for the objects with at least ``min_pixels`` predicted pixels."""
        label = self.predict(rgb, K, depth)
        counts = np.bincount(label.ravel(), minlength=len(self.names) + 1)
        return {n: label == k for k, n in enumerate(self.names, start=1) if counts[k] >= min_pixels}


def save_segmenter(path, model, names: Sequence[str], scale: float = 1.0, extra: Optional[dict] = None,
                   focal_px: float = 0.0) -> None:
    """Write a weights-only segmentation checkpoint (atomic replace)."""
    import torch
    payload = {"format": SEG_FORMAT, "version": SEG_VERSION,
               "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
               "config": {"widths": list(model.widths), "n_classes": int(model.n_classes), "scale": float(scale),
                          "focal_px": float(focal_px), "in_channels": int(getattr(model, "in_channels", 3))},
               "names": list(names), "extra": dict(extra or {})}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
