"""Semantic segmentation of the known objects: a small encoder-decoder, its checkpoint, the
inference API the pipeline uses, and its training (``csa6d train-seg``).

    seg = Segmenter.from_checkpoint("models/demo/seg-small.pt", device="cpu")
    seg.names                    # object names; class k + 1 is names[k], 0 is background
    label = seg.predict(rgb)     # (H, W, 3) uint8 -> (H, W) uint8 class per pixel
    masks = seg.masks(rgb)       # {name: (H, W) bool} of the objects present

Network (:class:`SegNet`): four stride-2 encoder stages (conv3x3 s2 + GroupNorm + ReLU, then
conv3x3 + GroupNorm + ReLU; widths ``widths``), a U-Net decoder (bilinear x2, concatenation
with the skip, conv3x3 + GroupNorm + ReLU), logits at half resolution, bilinearly resized
to the input. Input: the frame (optionally resized by ``scale``), ImageNet-normalised 0-1
colours, and for a network trained with ``seg.depth = true`` three depth channels
(:func:`depth_features`).

Checkpoint (``torch.load(..., weights_only=True)``: tensors and plain data only)::

    {"format": "csa6d-segmentation", "version": 1, "state_dict": {...},
     "config": {"widths": [...], "n_classes": int, "scale": float, "focal_px": float,
                "in_channels": 3 | 6}, "names": [...], "extra": {...}}
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .errors import CheckpointError, InputError

__all__ = ["SEG_FORMAT", "SEG_VERSION", "SegNet", "depth_features", "Segmenter", "save_segmenter", "train_segmentation",
           "confusion", "iou_from_confusion"]

log = logging.getLogger(__name__)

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


def _normalise(rgb: np.ndarray) -> np.ndarray:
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


def _pad16(h: int, w: int) -> tuple[int, int]:
    return (-h) % 16, (-w) % 16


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
               classes_innermost: bool = False):
        """(H, W, 3) uint8 -> (n_classes, H, W) float tensor (torch); ``K`` (3x3) lets the
        frame be resized to the training focal length; ``depth`` (H, W) metres, required by a
        network that uses depth. ``classes_innermost``: stored channels-last, a pixel's classes
        side by side (what the per-pixel argmax wants: 10x faster than over planes at 640x480 and
        22 classes); else one contiguous plane per class (what the softmax over classes wants)."""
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
        arr = _normalise(x)
        if self.uses_depth:
            arr = np.concatenate([arr, depth_features(depth)])
        t = torch.from_numpy(arr)[None].to(self.device)
        ph, pw = _pad16(*t.shape[2:])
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
            if out.shape[2:] != (h, w):
                out = F.interpolate(out, size=(h, w), mode="bilinear", align_corners=False)
        return out[0]

    def probabilities(self, rgb: np.ndarray, K: Optional[np.ndarray] = None,
                      depth: Optional[np.ndarray] = None) -> np.ndarray:
        """(n_classes, H, W) float32 class probabilities (softmax; class 0 background)."""
        import torch
        return torch.softmax(self.logits(rgb, K, depth), dim=0).cpu().numpy()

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


# --- metrics ---------------------------------------------------------------------------------------

def confusion(pred: np.ndarray, gt: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes) int64 counts, rows = ground truth, columns = prediction."""
    idx = gt.astype(np.int64).ravel() * n_classes + pred.astype(np.int64).ravel()
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def iou_from_confusion(cm: np.ndarray) -> np.ndarray:
    """Per-class IoU; NaN for a class without ground-truth pixels (its false positives
    still lower the IoU of the classes they were taken from)."""
    tp = np.diag(cm).astype(np.float64)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cm.sum(1) > 0, tp / np.maximum(denom, 1), np.nan)


# --- training --------------------------------------------------------------------------------------

def _frames_to_arrays(sources, names: Sequence[str], max_frames: int = 0, progress: bool = False,
                      focal_px: float = 0.0, depth: bool = False):
    """All frames of the sources as (rgb uint8 list, label uint8 list in class ids, depth
    float16 metres list or None), resized to ``focal_px`` when it is set."""
    from .rescale import frame_scale, rescale_images
    rgbs, labels, depths = [], [], []
    for src in sources:
        lut = np.zeros(256, np.uint8)
        for k, n in enumerate(names, start=1):
            if n in src.catalogue:
                lut[src.catalogue.by_name(n).index] = k
        frames = src.frames()
        if progress:
            from tqdm import tqdm
            frames = tqdm(frames, desc=f"load {src!r}", unit="frame", leave=False)
        for f in frames:
            if f.gt is None or f.gt.label is None:
                continue
            rgb, label = f.rgb, np.asarray(f.gt.label)
            dep = np.asarray(f.depth, np.float32) if depth else np.zeros(label.shape, np.float32)
            s = frame_scale(focal_px, np.asarray(f.K, float))
            if s != 1.0:
                rgb, dep, _, label, _ = rescale_images(s, rgb, dep, f.K, label=label)
            rgbs.append(np.ascontiguousarray(rgb))
            labels.append(lut[label])
            if depth:
                depths.append(np.asarray(dep, np.float16))
            if max_frames and len(rgbs) >= max_frames:
                break
    return rgbs, labels, (depths if depth else None)


def _augment(rgb: np.ndarray, label: np.ndarray, rng: np.random.Generator, acfg, crop, depth=None):
    """Flip, crop and colour augmentation; returns (rgb, label) or (rgb, label, depth) when
    ``depth`` is given (flipped and cropped with the image)."""
    from . import augment as A
    if rng.random() < 0.5:
        rgb, label = rgb[:, ::-1], label[:, ::-1]
        depth = depth[:, ::-1] if depth is not None else None
    ch, cw = crop
    h, w = label.shape
    if ch and cw and (ch < h or cw < w):
        top, left = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        rgb, label = rgb[top:top + ch, left:left + cw], label[top:top + ch, left:left + cw]
        depth = depth[top:top + ch, left:left + cw] if depth is not None else None
    rgb = np.ascontiguousarray(rgb)
    if acfg.enabled:
        if acfg.background_p > 0 and rng.random() < acfg.background_p:
            rgb = A.random_background(rgb, label > 0, rng)     # unknown surroundings: clutter is background
        if acfg.blur_p > 0 and rng.random() < acfg.blur_p:
            import cv2
            rgb = cv2.GaussianBlur(rgb, (0, 0), float(rng.uniform(0.5, 1.5)))
        rgb = A.colour_jitter(rgb, rng, acfg.colour_jitter)
        if acfg.pixel_noise > 0:
            rgb = A.pixel_noise(rgb, rng, float(rng.uniform(0, acfg.pixel_noise)))
    if depth is not None:
        return rgb, np.ascontiguousarray(label), np.ascontiguousarray(depth, np.float32)
    return rgb, np.ascontiguousarray(label)


def evaluate_segmenter(seg: Segmenter, rgbs, labels, depths=None) -> dict:
    """Per-class IoU and mean IoU (objects only, and with background) over frames."""
    n = len(seg.names) + 1
    cm = np.zeros((n, n), np.int64)
    for i, (rgb, lab) in enumerate(zip(rgbs, labels)):
        d = np.asarray(depths[i], np.float32) if depths is not None else None
        cm += confusion(seg.predict(rgb, depth=d), lab, n)
    iou = iou_from_confusion(cm)
    return {"iou": {name: float(iou[k]) for k, name in enumerate(["background"] + seg.names)},
            "false_positive_px": {name: int(cm[:, k].sum()) for k, name in enumerate(["background"] + seg.names)
                                  if cm[k].sum() == 0 and cm[:, k].sum() > 0},
            "miou_objects": float(np.nanmean(iou[1:])), "miou_all": float(np.nanmean(iou))}


def train_segmentation(cfg, resume: bool = False) -> dict:
    """Train the segmentation network on the label images of ``cfg.data.train`` (validation on
    ``cfg.data.val``); writes ``cfg.seg.out`` each epoch (best validation mIoU), the state for
    ``resume`` and a CSV log next to it. Returns {"epochs", "val_miou", "checkpoint"}."""
    import torch

    run = cfg.run
    threads = torch.get_num_threads()
    if run.threads:
        torch.set_num_threads(run.threads)
    try:
        return _train_segmentation(cfg, resume)
    finally:
        torch.set_num_threads(threads)


def _init_segnet(model, path: str, names, device) -> None:
    """Start from a segmentation checkpoint (e.g. to continue with a new schedule): weights of
    matching shape are copied; the class layer only when the class names are the same."""
    import torch
    from .training_config import TrainConfigError
    try:
        ck = torch.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise TrainConfigError(f"seg.init: no checkpoint {path}") from None
    if not isinstance(ck, dict) or ck.get("format") != SEG_FORMAT:
        raise TrainConfigError(f"seg.init: {path} is not a {SEG_FORMAT} file")
    own = model.state_dict()
    same_classes = list(ck.get("names", [])) == list(names)
    take = {k: v for k, v in ck["state_dict"].items() if k in own and own[k].shape == v.shape
            and (same_classes or own[k].shape[0] != model.n_classes)}
    first = "down.0.0.weight"       # an RGB network starting an RGB-D one: its colour filters, depth filters 0
    if first in own and first in ck["state_dict"] and first not in take:
        w, w0 = own[first], ck["state_dict"][first]
        if w.shape[0] == w0.shape[0] and w.shape[2:] == w0.shape[2:] and w0.shape[1] < w.shape[1]:
            w = torch.zeros_like(w)
            w[:, :w0.shape[1]] = w0
            take[first] = w
    if not take:
        raise TrainConfigError(f"seg.init: {path} has no weights matching this network")
    own.update(take)
    model.load_state_dict(own)
    log.info("seg: initialised %d of %d tensors from %s", len(take), len(own), path)


def _train_segmentation(cfg, resume: bool) -> dict:
    import csv
    import torch
    import torch.nn.functional as F
    from tqdm import tqdm
    from .datasets import build_source, merge_catalogues
    from .training_config import TrainConfigError

    sc, run = cfg.seg, cfg.run
    if not cfg.data.train:
        raise TrainConfigError("data.train: no training source configured ([[data.train]])")
    out = Path(sc.out)
    state_path = out.with_name(out.stem + "-state.pt")
    log_path = out.with_name(out.stem + "-log.csv")
    if resume and not state_path.is_file():
        from .train import TrainError
        raise TrainError(f"--resume: no {state_path} to resume from")
    train_src = [build_source(s) for s in cfg.data.train]
    val_src = [build_source(s) for s in cfg.data.val]
    catalogue = merge_catalogues([s.catalogue for s in train_src], cfg.data.objects)
    names = catalogue.names
    device = torch.device("cuda" if run.device == "cuda" or (run.device == "auto" and torch.cuda.is_available())
                          else "cpu")
    torch.manual_seed(run.seed)
    rgbs, labels, depths = _frames_to_arrays(train_src, names, progress=run.progress, focal_px=sc.focal_px,
                                             depth=sc.depth)
    vrgb, vlab, vdep = _frames_to_arrays(val_src, names, sc.val_frames, progress=run.progress, focal_px=sc.focal_px,
                                         depth=sc.depth)
    if not rgbs:
        raise TrainConfigError("data.train: the sources have no frames with label images")
    n_classes = len(names) + 1
    model = SegNet(sc.widths, n_classes, 6 if sc.depth else 3).to(device)
    if sc.init and not resume:
        _init_segnet(model, sc.init, names, device)
    opt = torch.optim.AdamW(model.parameters(), lr=sc.lr, weight_decay=1e-4)
    # class weights: inverse square root of pixel frequency, normalised to background 1
    counts = np.zeros(n_classes, np.float64)
    for lab in labels[:: max(1, len(labels) // 200)]:
        counts += np.bincount(lab.ravel(), minlength=n_classes)
    weights = np.sqrt(counts[0] / np.maximum(counts, 1.0))
    weights = np.clip(weights, 1.0, 10.0)
    class_w = torch.tensor(weights, dtype=torch.float32, device=device)
    total_steps_per_epoch = math.ceil((sc.epoch_frames or len(rgbs)) / sc.batch_size)
    st = {"epoch": 0, "best": -1.0}
    if resume:
        saved = torch.load(state_path, map_location=device, weights_only=True)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["opt"])
        st.update(saved["train"])
        torch.set_rng_state(saved["torch_rng"])
    if not (resume and log_path.exists()):
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(log_path, "w", newline="") as fh:
            csv.writer(fh).writerow(["epoch", "lr", "train_loss", "val_miou_objects", "val_miou_all", "seconds", "utc"])
    scale = float(sc.scale)
    miou = float("nan")
    for epoch in range(st["epoch"] + 1, sc.epochs + 1):
        t0 = time.time()
        rng = np.random.default_rng(np.random.SeedSequence(run.seed, spawn_key=(epoch, 7)))
        order = rng.permutation(len(rgbs))
        if sc.epoch_frames:
            order = order[:sc.epoch_frames]
        # cosine schedule over all epochs
        model.train()
        tot, nb = 0.0, 0
        bar = tqdm(range(0, len(order), sc.batch_size), desc=f"seg epoch {epoch}/{sc.epochs}", unit="batch",
                   disable=not run.progress, dynamic_ncols=True)
        for step, k in enumerate(bar):
            frac = ((epoch - 1) + step / max(1, total_steps_per_epoch)) / sc.epochs
            for g in opt.param_groups:
                g["lr"] = sc.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, frac)))
            xs, ys = [], []
            for i in order[k:k + sc.batch_size]:
                d = None
                if depths is not None:
                    r, l, d = _augment(rgbs[i], labels[i], rng, cfg.augment, sc.crop, np.asarray(depths[i], np.float32))
                else:
                    r, l = _augment(rgbs[i], labels[i], rng, cfg.augment, sc.crop)
                if scale != 1.0:
                    import cv2
                    hh, ww = l.shape
                    size = (int(round(ww * scale)), int(round(hh * scale)))
                    r = cv2.resize(r, size, interpolation=cv2.INTER_AREA)
                    l = cv2.resize(l, size, interpolation=cv2.INTER_NEAREST)
                    d = cv2.resize(d, size, interpolation=cv2.INTER_NEAREST) if d is not None else None
                xs.append(_normalise(r) if d is None else np.concatenate([_normalise(r), depth_features(d)]))
                ys.append(l.astype(np.int64))
            x = torch.from_numpy(np.stack(xs)).to(device)
            y = torch.from_numpy(np.stack(ys)).to(device)
            ph, pw = _pad16(*x.shape[2:])
            if ph or pw:
                x = F.pad(x, (0, pw, 0, ph), mode="replicate")
                y = F.pad(y, (0, pw, 0, ph), value=-100)
            logits = model(x)
            loss = F.cross_entropy(logits, y, weight=class_w, ignore_index=-100)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss.detach())
            nb += 1
            bar.set_postfix(loss=f"{tot / nb:.4f}", miou=f"{miou:.3f}")
        bar.close()
        seg = Segmenter(model, names, scale, str(device))
        res = evaluate_segmenter(seg, vrgb, vlab, vdep) if vrgb else {"miou_objects": float("nan"), "miou_all": float("nan"),
                                                               "iou": {}}
        model.train()
        miou = res["miou_objects"]
        improved = not (miou <= st["best"])   # NaN (no validation data) counts as improved
        extra = {"trained_by": "csa6d train-seg", "epoch": epoch, "val_miou_objects": res["miou_objects"],
                 "val_miou_all": res["miou_all"], "val_iou": res["iou"], "config_toml": cfg.to_toml()}
        save_segmenter(out.with_name(out.stem + "-last.pt"), model, names, scale, extra, sc.focal_px)
        if improved:
            st["best"] = miou if not math.isnan(miou) else st["best"]
            save_segmenter(out, model, names, scale, extra, sc.focal_px)
            if sc.export:
                save_segmenter(sc.export, model, names, scale, extra, sc.focal_px)
        st["epoch"] = epoch
        torch.save({"model": {k: v.detach().cpu() for k, v in model.state_dict().items()}, "opt": opt.state_dict(),
                    "train": dict(st), "torch_rng": torch.get_rng_state()}, state_path)
        with open(log_path, "a", newline="") as fh:
            csv.writer(fh).writerow([epoch, opt.param_groups[0]["lr"], tot / max(1, nb), res["miou_objects"],
                                     res["miou_all"], round(time.time() - t0, 1),
                                     time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())])
        log.info("seg epoch %d: loss %.4f val mIoU %.3f (objects) %.3f (all)", epoch, tot / max(1, nb),
                 res["miou_objects"], res["miou_all"])
    return {"epochs": st["epoch"], "val_miou": st["best"], "checkpoint": str(out)}
