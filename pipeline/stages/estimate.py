"""Estimate stage: per-frame 6D poses of the masked objects, by CSA6D (default) or the oracle.

Output: the packet with ``meta["estimates"]`` = [{name, T (16 floats, T_cam_obj, metres),
confidence, n_points}]; objects the network skipped appear in ``meta["skipped"]``.
"""
from __future__ import annotations

import os
import time

import numpy as np

from recordings.catalogue import Catalogue

from ..config import PipelineConfig
from ..errors import PipelineError
from ..model_choice import resolve_checkpoint
from ..oracle import OracleEstimator
from ..wire import Packet

__all__ = ["EstimateStage"]


class EstimateStage:
    name = "estimate"

    def __init__(self, cfg: PipelineConfig, catalogue: Catalogue | None):
        self.cfg = cfg
        self.kind = cfg.estimate.estimator
        self.frames = 0
        if self.kind == "oracle":
            self.oracle = OracleEstimator(cfg.estimate.oracle)
            self.estimator = None
        else:
            from csa6d.inference import Estimator
            c = cfg.estimate.csa6d
            path = resolve_checkpoint(c.checkpoint, "pose", cfg.base_dir, catalogue.names if catalogue else None)
            kw = {} if c.refine_iterations < 0 else {"refine_iterations": c.refine_iterations}
            self.estimator = Estimator.from_checkpoint(path, device=c.device, min_pixels=cfg.segment.min_pixels,
                                                       bf16=c.precision == "bf16", hypotheses=c.hypotheses, **kw)
            if catalogue is not None:
                unknown = [n for n in catalogue.names if n not in self.estimator.names]
                if len(unknown) == len(catalogue.names):
                    raise PipelineError(f"estimate: checkpoint {path} knows objects {', '.join(self.estimator.names)} "
                                        f"but the recording's catalogue has {', '.join(catalogue.names)}")
            self.known = set(self.estimator.names)
            base = os.path.abspath(cfg.base_dir)
            self.checkpoint = os.path.relpath(path, base) if os.path.abspath(path).startswith(base + os.sep) else path
        from tracking.config import RefineConfig
        self.refine_cfg = RefineConfig.from_dict(cfg.estimate.icp_refine, "estimate.icp_refine")
        self.catalogue = catalogue
        self.label = "oracle" if self.kind == "oracle" else f"csa6d:{self.checkpoint}"

    def step(self, p: Packet) -> list[Packet]:
        if p.is_eos:
            return [p]
        t0 = time.perf_counter()
        masks = p.meta.get("masks", [])
        if self.kind == "oracle":
            gt = p.meta.get("gt", {}).get("objects")
            if gt is None and self.frames == 0:
                raise PipelineError("estimate: the oracle needs ground truth (/ground_truth/objects) in the recording")
            ests = self.oracle.estimate(p.seq, gt or [], {m["name"]: m["pixels"] for m in masks})
            skipped = []
        else:
            mask_img = np.asarray(p.arrays["mask"])
            sel = {m["name"]: mask_img == m["index"] for m in masks if m["name"] in self.known}
            K = np.asarray(p.meta["K"], float).reshape(3, 3)
            results = self.estimator.estimate(np.asarray(p.arrays["rgb"]), np.asarray(p.arrays["depth"]), K, sel)
            if self.estimator.hypotheses > 1:
                self._verify(results, np.asarray(p.arrays["depth"], np.float32), K, sel)
            ests = [{"name": r.name, "T": [float(v) for v in r.T_cam_obj.ravel()], "confidence": float(r.confidence),
                     "n_points": int(r.n_points)} for r in results if r.ok]
            skipped = [{"name": r.name, "reason": r.skipped_reason} for r in results if not r.ok]
        if self.refine_cfg.enabled and ests and self.kind != "oracle":   # the oracle's noise is what it is set to
            self._refine(p, ests)
        self.frames += 1
        if not self.cfg.sink.copy_input:
            p.arrays.pop("rgb", None)         # nothing downstream needs colour unless the sink copies it
        p.meta["estimates"] = ests
        p.meta["skipped"] = skipped
        p.meta.setdefault("stage_ms", {})["estimate"] = (time.perf_counter() - t0) * 1e3
        return [p]

    def _verify(self, results, depth: np.ndarray, K: np.ndarray, masks: dict) -> None:
        """Keep, per object, the network hypothesis whose visible model points fit the depth best."""
        from tracking.refine import keep_best_fitting
        cat = self.catalogue
        keep_best_fitting(results, depth, K, masks,
                          lambda n: cat.by_name(n).points if cat is not None and n in cat else None)

    def _refine(self, p: Packet, ests: list[dict]) -> None:
        """ICP refinement of each estimate against the depth inside its mask; kept only if it improves the fit."""
        from tracking.refine import refine_from_depth
        mask_img = np.asarray(p.arrays["mask"])
        index = {m["name"]: m["index"] for m in p.meta.get("masks", [])}
        K = np.asarray(p.meta["K"], float).reshape(3, 3)
        depth = np.asarray(p.arrays["depth"], np.float32)
        for e in ests:
            obj = self.catalogue.by_name(e["name"]) if self.catalogue is not None and e["name"] in self.catalogue else None
            if obj is None or obj.points is None or e["name"] not in index:
                continue
            r = refine_from_depth(np.asarray(e["T"], float).reshape(4, 4), depth, K, mask_img == index[e["name"]],
                                  obj.points, self.refine_cfg)
            e["icp"] = {"accepted": bool(r.accepted), "median_before_mm": float(r.median_before) * 1e3,
                        "median_after_mm": float(r.median_after) * 1e3}
            if r.accepted:
                e["T"] = [float(v) for v in np.asarray(r.T_cam_obj).ravel()]

    def close(self) -> None:
        pass
