"""Segment stage: per-object masks from the recorded label topic or the segmentation network.

Output: the packet with ``arrays["mask"]`` ((H, W) uint8, catalogue index per pixel, objects
under ``min_pixels`` removed) and ``meta["masks"]`` = [{name, index, pixels}]; with the network's
depth regions also ``alternatives``: the objects the region may be instead, best first. With
``segment.every`` N > 1 (the network, refine mode) only every N-th frame is segmented; the
others carry no masks and ``masks_by = "tracks"``: the estimate stage follows the objects posed.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from recordings.catalogue import Catalogue

from ..config import PipelineConfig
from ..errors import PipelineError
from ..wire import Packet

__all__ = ["SegmentStage", "masks_from_label"]

log = logging.getLogger(__name__)


def masks_from_label(label: np.ndarray, catalogue: Catalogue, min_pixels: int) -> tuple[np.ndarray, list[dict]]:
    counts = np.bincount(label.ravel(), minlength=256)
    mask = label.copy()
    masks = []
    for idx in np.nonzero(counts)[0]:
        if idx == 0:
            continue
        name = catalogue.by_index(int(idx)).name if int(idx) in {o.index for o in catalogue} else None
        if name is None or counts[idx] < min_pixels:
            mask[label == idx] = 0
            continue
        masks.append({"name": name, "index": int(idx), "pixels": int(counts[idx])})
    return mask, masks


class SegmentStage:
    name = "segment"

    def __init__(self, cfg: PipelineConfig, catalogue: Catalogue | None):
        if catalogue is None:
            raise PipelineError("segment: the recording has no object catalogue (metadata csa6d.objects); name its "
                                "objects with csa6d run --objects SET|NAME,NAME (source.objects)")
        self.catalogue = catalogue
        self.cfg = cfg.segment
        self.every = cfg.segment.every if cfg.refine_tracking else 1
        self.reinit = cfg.track.reinit_every        # its full frames are segmented too
        self.base_dir = cfg.base_dir
        self.network = None
        self.frames = 0
        self.missing_label = 0
        # "auto" (a stage started by hand; `csa6d run` resolves it before the stages start): the
        # first frame decides -- its label image where it has one, else the network
        self.segmenter = None if self.cfg.segmenter == "auto" else self.cfg.segmenter
        if self.segmenter == "network":
            self._load_network()

    def _load_network(self) -> None:
        from csa6d.segmentation import Segmenter
        from ..model_choice import resolve_checkpoint
        catalogue = self.catalogue
        path = resolve_checkpoint(self.cfg.checkpoint, "segmentation", self.base_dir, catalogue.names)
        self.network = Segmenter.from_checkpoint(path, device=self.cfg.device)
        self.network.bf16 = self.cfg.precision == "bf16"
        self._index_of = {}
        for name in self.network.names:
            if name in catalogue:
                self._index_of[name] = catalogue.by_name(name).index
        self._catalogue_index = np.zeros(256, np.uint8)        # network class -> catalogue index (0: none)
        for k, name in enumerate(self.network.names, start=1):
            self._catalogue_index[k] = self._index_of.get(name, 0)
        unknown = [n for n in self.cfg.objects if n not in self._index_of]
        if unknown:
            raise PipelineError(f"segment.objects: {', '.join(unknown)} not among the objects that both the "
                                f"recording's catalogue and the segmentation network {path} know "
                                f"({', '.join(self._index_of) or 'none'})")
        known = set(self.cfg.objects) or set(self._index_of)
        self._allowed = [k for k, n in enumerate(self.network.names, start=1) if n in known]
        from csa6d.regions import model_extents, model_resting_heights
        import scipy.ndimage  # noqa: F401  (csa6d.regions' per-frame scoring uses it: loaded before the first frame)
        self._extents = model_extents(self.network.names, catalogue)
        self._resting = model_resting_heights(self.network.names, catalogue) if self.cfg.regions.enabled else None

    def step(self, p: Packet) -> list[Packet]:
        if p.is_eos:
            return [p]
        t0 = time.perf_counter()
        alts: dict = {}
        if self.segmenter is None:
            self.segmenter = "label" if "gt_label" in p.arrays else "network"
            log.info("segment: segmenter auto -> %s (the first frame %s a label image)", self.segmenter,
                     "has" if self.segmenter == "label" else "has no")
            if self.segmenter == "network":
                self._load_network()
        if self.network is not None and self._skips(p.seq):
            label = np.zeros(np.shape(p.arrays["depth"]), np.uint8)     # the estimate stage follows the posed objects
        elif self.network is not None:
            K = np.asarray(p.meta["K"], float).reshape(3, 3) if "K" in p.meta else None
            depth = np.asarray(p.arrays["depth"], np.float32)
            net_depth = depth if self.network.uses_depth else None
            if self.cfg.regions.enabled and K is not None:       # (H, W): index into network.names (1-based)
                from csa6d.regions import region_labels, scores_size
                size = scores_size(depth.shape, self.cfg.regions)     # the scores' grid (stride x sample)
                pred = region_labels(self.network.probabilities(np.asarray(p.arrays["rgb"]), K, net_depth, size=size),
                                     depth, K, self._extents, self._allowed, self.cfg.regions, self._resting, alts)
            elif self.cfg.objects:
                from csa6d.regions import restricted_argmax
                pred = restricted_argmax(self.network.probabilities(np.asarray(p.arrays["rgb"]), K, net_depth),
                                         self._allowed)
            else:
                pred = self.network.predict(np.asarray(p.arrays["rgb"]), K, net_depth)
            label = self._catalogue_index[pred]
        elif "gt_label" not in p.arrays:
            if self.frames == 0:
                raise PipelineError("segment: the recording has no label image (/ground_truth/label) "
                                    "for its first frame; use --segmenter network")
            self.missing_label += 1
            if self.missing_label == 1:
                log.warning("segment: frame %d has no label image; it gets no masks", p.seq)
            label = np.zeros(np.shape(p.arrays["depth"]), np.uint8)
        else:
            label = np.asarray(p.arrays["gt_label"])
        self.frames += 1
        mask, masks = masks_from_label(label, self.catalogue, self.cfg.min_pixels)
        if self.network is not None and alts:      # what each region may be instead (the estimate stage's second tries)
            names = self.network.names
            by_name = {names[k - 1]: [names[c - 1] for c in v if names[c - 1] in self._index_of] for k, v in alts.items()}
            for m in masks:
                if by_name.get(m["name"]):
                    m["alternatives"] = by_name[m["name"]]
        p.arrays["mask"] = mask
        p.arrays.pop("gt_label", None)        # replaced by the mask: less to send downstream
        p.meta["masks"] = masks
        p.meta["masks_by"] = "tracks" if self.network is not None and self._skips(p.seq) else self.segmenter
        p.meta.setdefault("stage_ms", {})["segment"] = (time.perf_counter() - t0) * 1e3
        return [p]

    def _skips(self, seq: int) -> bool:
        """Whether the network leaves frame ``seq`` out (``segment.every``, refine mode only: the
        estimate stage then follows the objects it has posed, ``masks_by = "tracks"``); the full
        frames of ``track.reinit_every`` are segmented."""
        return self.every > 1 and seq % self.every != 0 and not (self.reinit and seq % self.reinit == 0)

    def close(self) -> None:
        pass
