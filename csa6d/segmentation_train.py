"""Training of the segmentation network (``csa6d train-seg``, :func:`train_segmentation`):
frames from recordings or renders, augmentation, cross-entropy, per-epoch evaluation (mean IoU,
:func:`evaluate_segmenter`), checkpoints that resume."""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from evaluation.metrics import confusion, iou_from_confusion
from .segmentation import Segmenter, save_segmenter
from .segnet import SEG_FORMAT, SegNet, depth_features, normalise, pad16

__all__ = ["train_segmentation", "evaluate_segmenter"]

log = logging.getLogger(__name__)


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
                xs.append(normalise(r) if d is None else np.concatenate([normalise(r), depth_features(d)]))
                ys.append(l.astype(np.int64))
            x = torch.from_numpy(np.stack(xs)).to(device)
            y = torch.from_numpy(np.stack(ys)).to(device)
            ph, pw = pad16(*x.shape[2:])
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
