"""Per-frame inference: masks in, one pose per object out.

    est = Estimator.from_checkpoint("model.pt")
    for e in est.estimate(frame.rgb, frame.depth, frame.K, {"025_mug": mask}):
        if e.ok: print(e.name, e.T_cam_obj, e.confidence)

All objects of a frame go through one batched forward (crops grouped by size). Skipped objects
(too few mask pixels with valid depth) are returned in the same list, in the order of
``masks``, with ``T_cam_obj=None`` and the reason in ``skipped_reason``.
"""
from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from typing import Mapping, Optional, Sequence

import numpy as np

from .crops import SAMPLINGS, Box, ObjectCrop, prepare_crop, valid_depth
from .errors import InputError, TooFewPointsError, UnknownObjectError
from .rescale import frame_scale, rescale_images

__all__ = ["Estimate", "Estimator"]

log = logging.getLogger(__name__)


@dataclass
class Estimate:
    """One object's result.

    T_cam_obj: 4x4 float64, metres, maps model to camera coordinates (None when skipped);
    confidence: the network's confidence of the selected point, in (0, 1) (0.0 when skipped);
    n_points: mask pixels with valid depth (before sampling to the network's point count);
    skipped_reason: why no pose was estimated, else None; box: the crop box used;
    alternatives: with ``Estimator(hypotheses=k)``, up to k - 1 further per-point hypotheses,
    most confident first, each rotated at least 20 degrees from those before it (for
    verification against the depth, :func:`fitting.refine.best_fitting`).
    """
    name: str
    T_cam_obj: Optional[np.ndarray]
    confidence: float
    n_points: int
    skipped_reason: Optional[str] = None
    box: Optional[Box] = None
    alternatives: Optional[list] = None     # (T_cam_obj, confidence) of other, rotation-distinct hypotheses


    @property
    def ok(self) -> bool:
        return self.skipped_reason is None


class Estimator:
    """Holds a model (eval mode) and turns masks of a frame into :class:`Estimate` s.

    catalogue_names: object names in model-slot order. n_points / colour range default to
    the model's config; ``refine_iterations`` defaults to 2 when the model has a refiner
    (0 otherwise); ``sampling`` is "uniform" (reference) or "farthest" (paper). ``bf16`` runs
    the network under CPU/GPU bfloat16 autocast. Point sampling is seeded (``seed``) and
    reproducible per call sequence. ``freeze`` (float32 on CPU): the appearance branch runs as
    frozen TorchScript (:meth:`csa6d.backbone.PSPNet.freeze_for_inference`; the same poses,
    11 % less time per frame for the demo network). ``batch_objects``: a frame's crops go through
    one batched forward (faster, on a GPU above all); False: one forward per object, so that an
    object's pose does not depend on which other objects the frame holds, to the bit (a batch's
    float32 sums differ in the last bits with its size: 2e-7 m in the 3-object real scenes).
    """

    def __init__(self, model, catalogue_names: Sequence[str], *, n_points: Optional[int] = None,
                 sampling: str = "uniform", refine_iterations: Optional[int] = None, min_pixels: int = 50,
                 seed: int = 0, device: str = "cpu", bf16: bool = False, catalogue=None, hypotheses: int = 1,
                 freeze: bool = True, batch_objects: bool = True):
        cfg = model.config
        if len(catalogue_names) != cfg.n_objects:
            raise InputError(f"{len(catalogue_names)} catalogue names for a model with {cfg.n_objects} objects")
        if sampling not in SAMPLINGS:
            raise InputError(f"sampling {sampling!r}: expected one of {', '.join(SAMPLINGS)}")
        self.model = model.to(device).eval()
        self.config = cfg
        self.names = list(catalogue_names)
        self.slots = {n: i for i, n in enumerate(self.names)}
        self.catalogue = catalogue
        self.n_points = n_points or cfg.n_points
        self.sampling = sampling
        has_refiner = getattr(model, "refiner", None) is not None
        self.refine_iterations = (2 if has_refiner else 0) if refine_iterations is None else refine_iterations
        if self.refine_iterations and not has_refiner:
            raise InputError("refine_iterations > 0 but the model has no refiner")
        self.min_pixels = min_pixels
        self.device = device
        self.bf16 = bf16
        if int(hypotheses) < 1:
            raise InputError(f"hypotheses must be >= 1, got {hypotheses}")
        self.hypotheses = int(hypotheses)
        self.batch_objects = bool(batch_objects)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._frame: Optional[int] = None       # the frame being estimated (seeds each object's sampling)
        self._draw = 0
        if freeze and not bf16:
            import torch
            if torch.device(device).type == "cpu":      # the appearance branch as frozen TorchScript
                self.model.pose.appearance.freeze_for_inference(torch.zeros(1, 3, 64, 64, device=device))

    @classmethod
    def from_checkpoint(cls, path, device: str = "cpu", **kwargs) -> "Estimator":
        """Load a checkpoint once (see :func:`csa6d.checkpoint.load_checkpoint`)."""
        from .checkpoint import load_checkpoint
        ck = load_checkpoint(path, device=device)
        return cls(ck.model, ck.catalogue.names, device=device, catalogue=ck.catalogue, **kwargs)

    def warm_up(self, sides: Sequence[int] = (120, 160)) -> None:
        """One forward on blank crops of these sides (pixels, square; one crop each), so that
        the first frame does not pay the one-time costs of the first call (TorchScript's
        profiling run, oneDNN's kernel choice: 133 ms against 62 for the demo network's first
        frame on one thread). Touches neither the point sampling's random state nor anything
        a later result depends on."""
        n = self.n_points
        crops = [ObjectCrop(self.names[0], Box(0, s, 0, s), np.zeros((3, s, s), np.float32),
                            np.tile(np.array([[0.0, 0.0, 0.5]], np.float32), (n, 1)),
                            (np.arange(n) * 7919) % (s * s), n) for s in sides]
        self._run(crops)

    def prepare(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, name: str, mask: np.ndarray,
                rng: Optional[np.random.Generator] = None) -> ObjectCrop:
        """Network inputs of one object; raises TooFewPointsError to skip it. ``rng``: the point
        sampling's random state (default: the estimator's, drawn on from object to object)."""
        return prepare_crop(rgb, depth, K, mask, n_points=self.n_points, sampling=self.sampling,
                            colour_range=self.config.colour_range, min_pixels=self.min_pixels,
                            rng=self.rng if rng is None else rng, name=name)

    def estimate(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray,
                 masks: Mapping[str, np.ndarray], frame: Optional[int] = None, draw: int = 0) -> list[Estimate]:
        """Poses of the masked objects of one frame.

        rgb: (H, W, 3) uint8; depth: (H, W) float metres (0 / NaN = invalid); K: 3x3;
        masks: name -> (H, W) bool. Returns one :class:`Estimate` per mask, in order.
        ``frame``: the frame's number; each object's point sampling is then seeded by (seed,
        frame, the object's slot), so its result depends neither on which frames this estimator saw
        before nor on which other objects the frame holds (estimate replicas share frames or objects).
        ``draw`` > 0 (with ``frame``): another draw of the same frame's points, (seed, frame, object, draw).
        """
        self._frame = None if frame is None else int(frame)
        self._draw = int(draw)
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise InputError(f"rgb must be (H, W, 3), got {rgb.shape}")
        if np.shape(depth) != rgb.shape[:2]:
            raise InputError(f"depth {np.shape(depth)} does not match rgb {rgb.shape[:2]}")
        if np.shape(K) != (3, 3):
            raise InputError(f"K must be 3x3, got {np.shape(K)}")
        for name in masks:
            if name not in self.slots:
                raise UnknownObjectError(f"object {name!r} is not in the model's catalogue "
                                         f"({', '.join(self.names)})")
        s = frame_scale(self.config.focal_px, K)
        if s != 1.0:                               # to the focal length the network was trained at
            h0, w0 = rgb.shape[:2]
            rgb, depth, K, _, masks = rescale_images(s, rgb, depth, K, masks=masks)
            results = self._estimate(rgb, depth, K, masks)
            sy, sx = h0 / rgb.shape[0], w0 / rgb.shape[1]
            for e in results:
                if e.box is not None:
                    e.box = Box(int(e.box.top * sy), min(h0, int(np.ceil(e.box.bottom * sy))), int(e.box.left * sx),
                                min(w0, int(np.ceil(e.box.right * sx))))
                if e.skipped_reason is None:
                    e.n_points = int(round(e.n_points / (s * s)))
            return results
        return self._estimate(rgb, depth, K, masks)

    def _estimate(self, rgb, depth, K, masks) -> list[Estimate]:
        results: list[Optional[Estimate]] = []
        crops: list[tuple[int, ObjectCrop]] = []
        for name, mask in masks.items():
            key = (self.seed, self._frame, self.slots[name]) + ((self._draw,) if self._draw else ())
            rng = None if self._frame is None else np.random.default_rng(key)
            try:
                crop = self.prepare(rgb, depth, K, name, mask, rng=rng)
            except TooFewPointsError as e:
                log.debug("skipping %s: %s", name, e)
                n_valid = int(np.count_nonzero(np.asarray(mask, bool) & valid_depth(depth)))
                results.append(Estimate(name, None, 0.0, n_valid, str(e)))
                continue
            crops.append((len(results), crop))
            results.append(None)
        groups = [crops] if self.batch_objects else [[c] for c in crops]
        for group in (g for g in groups if g):
            poses, confs, alts = self._run([c for _, c in group])
            for (k, crop), T, c, a in zip(group, poses, confs, alts):
                results[k] = Estimate(crop.name, T, float(c), crop.n_valid, None, crop.box, a)
        return results  # type: ignore[return-value]

    def _run(self, crops: list[ObjectCrop]) -> tuple[np.ndarray, np.ndarray, list]:
        """One batched forward (+ refiner iterations) -> T_cam_obj (B, 4, 4) float64, conf (B,),
        alternative hypotheses per crop (None unless ``hypotheses`` > 1)."""
        import torch
        from .loss import select_best
        from .rotations import quat_wxyz_to_matrix
        dev = self.device
        rgb = [torch.from_numpy(c.rgb).to(dev) for c in crops]
        points = torch.from_numpy(np.stack([c.points for c in crops])).to(dev)
        choose = torch.from_numpy(np.stack([c.choose for c in crops])).to(dev)
        obj = torch.tensor([self.slots[c.name] for c in crops], dtype=torch.long, device=dev)
        amp = torch.autocast(device_type=torch.device(dev).type, dtype=torch.bfloat16) if self.bf16 \
            else contextlib.nullcontext()
        with torch.inference_mode(), amp:
            out = self.model.pose(rgb, points, choose, obj)
            q, t, conf, _ = select_best(out.quat_wxyz.float(), out.trans.float(), out.conf.float())
            R = quat_wxyz_to_matrix(q.double())
            t = t.double()
            for _ in range(self.refine_iterations):
                p_est = ((points.double() - t.unsqueeze(1)) @ R).float()   # R^T (p - t)
                dq, dt = self.model.refine(p_est, out.emb, obj)
                dR = quat_wxyz_to_matrix(dq.double())
                t = (R @ dt.double().unsqueeze(2)).squeeze(2) + t
                R = R @ dR
        T = np.tile(np.eye(4), (len(crops), 1, 1))
        T[:, :3, :3] = R.cpu().numpy()
        T[:, :3, 3] = t.cpu().numpy()
        alts: list = [None] * len(crops)
        if self.hypotheses > 1:
            Rq = quat_wxyz_to_matrix(out.quat_wxyz.float().reshape(-1, 4).double()).reshape(len(crops), -1, 3, 3)
            alts = [_distinct(Rq[b].cpu().numpy(), out.trans[b].float().cpu().numpy(), out.conf[b].float().cpu().numpy(),
                              T[b], self.hypotheses - 1) for b in range(len(crops))]
        return T, conf.float().cpu().numpy(), alts


def _distinct(R: np.ndarray, t: np.ndarray, conf: np.ndarray, T_best: np.ndarray, k: int,
              min_angle_deg: float = 20.0) -> list:
    """Up to ``k`` per-point hypotheses (R (N, 3, 3), t (N, 3), conf (N,)), most confident first,
    each at least ``min_angle_deg`` from the best and from each other."""
    cos_min = np.cos(np.radians(min_angle_deg))
    chosen = [T_best[:3, :3]]
    out = []
    for i in np.argsort(-conf):
        if len(out) >= k:
            break
        # rotation angle between R_i and each chosen: trace(R_a^T R_b) = 1 + 2 cos(angle)
        if all((np.trace(c.T @ R[i]) - 1) / 2 < cos_min for c in chosen):
            chosen.append(R[i])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R[i], t[i]
            out.append((T, float(conf[i])))
    return out
