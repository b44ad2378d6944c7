"""Per-object training samples cut from frames with ground truth.

:class:`ObjectDataset` reads its sources once and keeps, per visible object instance, the
crop of colour, depth and mask inside the inference crop box (:func:`csa6d.crops.crop_box`,
so training sees the crop sizes inference will) plus the pose. ``sample(i, rng)`` builds an
augmented :class:`TrainSample` from instance ``i``: the same inputs
:func:`csa6d.crops.prepare_crop` makes at inference, plus model points and the target.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Iterable, Protocol, Sequence

import numpy as np

from recordings.catalogue import Catalogue

from .. import augment as A
from ..crops import crop_box, normalise_rgb, sample_farthest, sample_uniform
from ..rescale import frame_scale, rescale_images
from .sources import DatasetError

__all__ = ["TrainSample", "Instance", "PoseDataset", "ObjectDataset", "merge_catalogues"]

log = logging.getLogger(__name__)

_DEPTH_UNIT = 1e-4      # stored depth: uint16 in 0.1 mm


@dataclass
class TrainSample:
    """One object's network inputs and supervision.

    rgb (3, h, w) float32 normalised crop; points (N, 3) float32 metres, camera frame;
    choose (N,) int64 into the crop's h*w grid; model_points (M, 3) float32 model frame;
    target (M, 3) float32 = model_points posed by the ground truth (plus the same
    translation noise as ``points``); obj: model slot; symmetric: nearest-point loss;
    T_cam_obj: 4x4 ground truth (without noise); name: object name.
    """
    rgb: np.ndarray
    points: np.ndarray
    choose: np.ndarray
    model_points: np.ndarray
    target: np.ndarray
    obj: int
    symmetric: bool
    T_cam_obj: np.ndarray
    name: str


class PoseDataset(Protocol):
    """What the trainer needs from a dataset of per-object samples."""
    catalogue: Catalogue

    def __len__(self) -> int: ...

    def crop_shape(self, i: int) -> tuple[int, int]: ...

    def sample(self, i: int, rng: np.random.Generator, augment: bool = True) -> TrainSample: ...


@dataclass
class Instance:
    """One visible object of one frame, cropped to its inference box."""
    name: str
    slot: int
    top: int
    left: int
    rgb: np.ndarray          # (h, w, 3) uint8
    depth: np.ndarray        # (h, w) uint16, 0.1 mm
    mask: np.ndarray         # (h, w) bool, the object's label pixels
    K: np.ndarray            # (3, 3)
    T_cam_obj: np.ndarray    # (4, 4)
    synthetic: bool


def merge_catalogues(catalogues: Iterable[Catalogue], only: Sequence[str] = ()) -> Catalogue:
    """Union of catalogues by name (same name must have the same index); ``only`` restricts."""
    objs = {}
    for cat in catalogues:
        for o in cat:
            prev = objs.get(o.name)
            if prev is not None and prev.index != o.index:
                raise DatasetError(f"object {o.name} has index {o.index} in one source and {prev.index} in another")
            if prev is None or (prev.points is None and o.points is not None):
                objs[o.name] = o
    if only:
        missing = [n for n in only if n not in objs]
        if missing:
            raise DatasetError(f"data.objects: {', '.join(missing)} not in the sources' catalogues "
                               f"({', '.join(objs)})")
        objs = {n: objs[n] for n in only}
    if not objs:
        raise DatasetError("the data sources have no objects")
    for o in objs.values():
        if o.points is None or len(o.points) == 0:
            raise DatasetError(f"object {o.name} has no model points (needed for the loss)")
    return Catalogue(objs.values())


class ObjectDataset:
    """Per-object samples from frame sources (see the module doc).

    catalogue: the model's objects (slot k = k-th object in index order); objects of the
    frames not in it are ignored. n_points: observed points per sample; n_model_points:
    model points per sample; min_pixels: mask pixels with valid depth an object needs.
    """

    def __init__(self, sources: Sequence, catalogue: Catalogue, *, n_points: int, n_model_points: int = 500,
                 min_pixels: int = 50, colour_range: str = "0-1", sampling: str = "uniform", step: int = 40,
                 augment=None, max_frames: int = 0, progress: bool = False, desc: str = "load",
                 focal_px: float = 0.0):
        self.catalogue = catalogue
        self.focal_px = focal_px
        self.slots = {n: k for k, n in enumerate(catalogue.names)}
        self.points = {o.name: np.asarray(o.points, np.float32) for o in catalogue}
        self.symmetric = {o.name: o.symmetry.symmetric for o in catalogue}
        self.n_points, self.n_model_points, self.min_pixels = n_points, n_model_points, min_pixels
        self.colour_range, self.sampling, self.step = colour_range, sampling, step
        self.augment = augment
        self.instances: list[Instance] = []
        self.n_frames = 0
        for src in sources:
            frames = src.frames()
            if progress:
                from tqdm import tqdm
                frames = tqdm(frames, desc=f"{desc} {src!r}", unit="frame", leave=False)
            for frame in frames:
                self._add_frame(frame, src.catalogue, bool(getattr(src, "synthetic", False)))
                self.n_frames += 1
                if max_frames and self.n_frames >= max_frames:
                    break
        if not self.instances:
            raise DatasetError(f"no object with at least {min_pixels} valid pixels in {self.n_frames} frames of "
                               f"{', '.join(map(repr, sources))}")
        self._occluders = np.arange(len(self.instances))

    # --- building ---------------------------------------------------------------------------------
    def _add_frame(self, frame, src_catalogue: Catalogue, synthetic: bool) -> None:
        gt = frame.gt
        if gt is None or gt.label is None:
            return
        label = np.asarray(gt.label)
        depth = np.asarray(frame.depth, np.float32)
        rgb, K = frame.rgb, np.asarray(frame.K, np.float64)
        s = frame_scale(self.focal_px, K)
        if s != 1.0:                    # to the network's focal length, as inference does
            rgb, depth, K, label, _ = rescale_images(s, rgb, depth, K, label=label)
        valid = np.isfinite(depth) & (depth > 0)
        seen = set()
        for obj in gt.objects:
            if obj.name not in self.slots or obj.name in seen or obj.name not in src_catalogue:
                continue
            seen.add(obj.name)   # several instances of one class share a label value
            mask = label == src_catalogue.by_name(obj.name).index
            if int(np.count_nonzero(mask & valid)) < self.min_pixels:
                continue
            box = crop_box(mask, self.step)
            sl = (slice(box.top, box.bottom), slice(box.left, box.right))
            m = mask[sl]
            if int(np.count_nonzero(m & valid[sl])) < self.min_pixels:
                continue
            d = np.where(valid[sl], depth[sl], 0.0)
            self.instances.append(Instance(
                obj.name, self.slots[obj.name], box.top, box.left, np.ascontiguousarray(rgb[sl]),
                np.clip(np.round(d / _DEPTH_UNIT), 0, 65535).astype(np.uint16), m.copy(),
                K, np.asarray(obj.T_cam_obj, np.float64), synthetic))

    # --- access -----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.instances)

    def crop_shape(self, i: int) -> tuple[int, int]:
        return self.instances[i].mask.shape

    def counts(self) -> dict[str, int]:
        out = {n: 0 for n in self.catalogue.names}
        for inst in self.instances:
            out[inst.name] += 1
        return out

    def sample(self, i: int, rng: np.random.Generator, augment: bool = True) -> TrainSample:
        """Instance ``i`` as network inputs; augmented when ``augment`` and augmentation is
        configured (colour jitter, occluders, backgrounds, pixel noise, translation noise)."""
        inst = self.instances[i]
        aug = self.augment if (augment and self.augment is not None and self.augment.enabled) else None
        rgb, mask = inst.rgb, inst.mask
        depth = inst.depth.astype(np.float32) * _DEPTH_UNIT
        valid = depth > 0
        if aug is not None:
            if aug.occluder_p > 0 and rng.random() < aug.occluder_p and len(self.instances) > 1:
                j = int(rng.integers(len(self.instances)))
                if j != i:
                    o = self.instances[j]
                    rgb, mask = A.paste_occluder(rgb, mask, o.rgb, o.mask, rng, aug.max_occlusion, self.min_pixels)
                    if int(np.count_nonzero(mask & valid)) < self.min_pixels:
                        rgb, mask = inst.rgb, inst.mask
            if inst.synthetic and aug.background_p > 0 and rng.random() < aug.background_p:
                patches = [self.instances[int(rng.integers(len(self.instances)))].rgb]
                rgb = A.random_background(rgb, mask, rng, patches)
            rgb = A.colour_jitter(rgb, rng, aug.colour_jitter)
            if inst.synthetic and aug.pixel_noise > 0:
                rgb = A.pixel_noise(rgb, rng, float(rng.uniform(0, aug.pixel_noise)))
        flat = np.flatnonzero(mask & valid)
        h, w = mask.shape
        rows, cols = np.divmod(flat, w)
        pts = _backproject_shifted(depth, inst.K, rows, cols, inst.top, inst.left)
        if self.sampling == "uniform":
            pick = sample_uniform(len(flat), self.n_points, rng)
        else:
            pick = sample_farthest(pts, self.n_points, rng)
        points = pts[pick].astype(np.float32)
        choose = flat[pick].astype(np.int64)
        model = self.points[inst.name]
        m_pick = rng.choice(len(model), self.n_model_points, replace=len(model) < self.n_model_points)
        model_points = model[np.sort(m_pick)]
        R, t = inst.T_cam_obj[:3, :3], inst.T_cam_obj[:3, 3]
        target = (model_points.astype(np.float64) @ R.T + t).astype(np.float32)
        if aug is not None and aug.translation_noise_m > 0:
            noise = A.translation_noise(rng, aug.translation_noise_m)
            points = points + noise
            target = target + noise
        return TrainSample(normalise_rgb(rgb, self.colour_range), points, choose, model_points, target,
                           inst.slot, self.symmetric[inst.name], inst.T_cam_obj, inst.name)


def _backproject_shifted(depth: np.ndarray, K: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                         top: int, left: int) -> np.ndarray:
    """Back-project crop pixels (rows, cols) of a crop whose corner is (top, left) in the image."""
    z = depth[rows, cols].astype(np.float64)
    u = cols + left
    v = rows + top
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], axis=1)
