"""Estimate stage: per-frame 6D poses of the masked objects, by CSA6D (default) or the oracle.

Output: the packet with ``meta["estimates"]`` = [{name, T (16 floats, T_cam_obj, metres),
confidence, n_points}]; objects the network skipped appear in ``meta["skipped"]``. A verified
estimate carries ``verify`` = {score, index, icp, by_colour, supersedes}: ``supersedes`` when
the verification, weighing it against the object's pose of the previous frame, turned more than
``SUPERSEDE_RAD`` away from that pose (the track stage then re-seeds the object's track with it).

Live, in refine mode (``estimate.live_search = "background"``), the stream never waits for the
full search while objects are tracked: each frame refines the tracked objects from the track
stage's prediction (ICP of ``track.live_refine_max_observed`` points, at most
``track.live_refine_iterations`` iterations), and the search of new or lost ones runs in a thread
on the frame they appeared in, its verification in one worker process (``fitting.pool``: the
refinement keeps the GIL); when it lands, its poses are refined onto the current frame (``searched_in``: the
frame searched), or supersede the tracked pose where they fit it better. When nothing is tracked
yet, the objects of label masks get quick poses at once (the network's best-fitting hypothesis,
ICP-refined; ``quick``) and the search follows behind; those of the segmentation network's masks,
which may hold no object at all, get the verified search on that frame (the stream waits once).
Until the track stage's first prediction arrives, the stage refines from its own last poses.
One search runs at a time (objects that find one running are counted as ``searches_deferred``;
an object whose search gave no pose waits ``estimate.live_retry_frames`` before the next); live
runs skip ``track.reinit_every``'s full frames.

Estimate replicas that share the objects (``part`` = (k, N), :mod:`pipeline.replicas`): every
replica takes every frame and estimates the objects it owns; a region the segmentation network
named otherwise is refined as a tracked object by the replica that owns the tracked object
(every replica decides it alike, from the poor fits of the previous frame that the track stage's
feedback carries), and an object another replica owns in this frame is not searched for as an
alternative. The output packet carries ``poor_fit``: the objects dropped as poor fits.
"""
from __future__ import annotations

import dataclasses
import time
from typing import Optional

import numpy as np

from fitting.search import SUPERSEDE_RAD
from recordings.catalogue import Catalogue

from ..config import PipelineConfig
from ..errors import PipelineError
from ..model_choice import resolve_checkpoint
from ..oracle import OracleEstimator
from ..replicas import in_order, owner
from ..wire import Packet

__all__ = ["EstimateStage", "SUPERSEDE_RAD"]


def _warm_up_fitting() -> None:
    """Import the depth fitting (scipy.spatial, kiss-icp: about 1 s) and run one ICP on a small
    synthetic cloud, so that the first frame with objects does not pay for them (live: frame 0
    took 2-3.5 s on the demo and the stream behind it was dropped)."""
    import importlib
    from fitting.config import RefineConfig
    from fitting.refine import refine_pose
    importlib.import_module("fitting.search")          # the verification search and its imports
    g = np.linspace(-0.02, 0.02, 8)
    pts = np.stack(np.meshgrid(g, g, [0.0]), -1).reshape(-1, 3)
    T = np.eye(4)
    T[2, 3] = 0.5
    for visibility in ("zbuffer", "hpr"):
        refine_pose(T, pts + T[:3, 3], pts, RefineConfig(visibility=visibility), stages=1)


@dataclasses.dataclass
class Dropped:
    """A region of the segmentation network dropped as a poor fit, or held unsearched since."""
    mask: np.ndarray        # (H, W) bool, in frame ``seq``
    seq: int                # the last frame it was dropped or held in
    searched: int           # the frame it was last searched (and dropped) in
    flat: bool = False      # thinner than estimate.verify.reject_flat_m
    drops: int = 1          # searches in a row that dropped it: each doubles its hold
    name: str = ""          # the object it was last dropped or held as
    searched_mask: Optional[np.ndarray] = None     # (H, W) bool in frame ``searched`` (None: ``mask``)
    before: tuple = ()      # the masks it was held at before ``mask``, the latest first (at most HELD_BEFORE)

    def matches(self, mask: np.ndarray, iou_min: float) -> float:
        """:func:`_same_region` of ``mask`` and this region, where it was last held, in the frames
        before, or where it was searched, whichever is highest (a patch held on over frames drifts
        from where it was, and shrinks to half in one frame and grows back in the next)."""
        seen = [self.mask, *self.before]
        if self.searched_mask is not None and not any(self.searched_mask is m for m in seen):
            seen.append(self.searched_mask)
        return max(_same_region(mask, m, iou_min) for m in seen)

    def hold(self, c) -> int:
        """Frames after its last search that it is held for: reject_memory (flat:
        reject_flat_frames), doubled for each drop before, up to reject_memory_max (0: never
        doubled)."""
        return _doubled(c.reject_flat_frames if self.flat else c.reject_memory, self.drops, c.reject_memory_max)


def _doubled(first: int, times: int, cap: int) -> int:
    """``first`` doubled for each of ``times`` after the first, up to ``cap`` (``cap`` <=
    ``first``: never doubled)."""
    if cap <= first:
        return first
    return min(first << min(times - 1, 20), cap)


def _fed_poses(fb: dict) -> dict:
    """name -> T_cam_obj (4, 4) of the track stage's feedback poses (the first of each name)."""
    out = {}
    for e in fb.get("poses", []):
        out.setdefault(e["name"], np.asarray(e["T"], float).reshape(4, 4))
    return out


COLOUR_BELOW = 0.5      # network masks: a best pose scoring under this x min_score (dropped) gets no colour check
SWAP_COVERAGE = 0.3     # a tracked object refines in a region named otherwise with at least this share of it there
JOIN_COVERAGE = 0.15    # ... and in its own region joined with one another tracked object gave up holding this share
                        # (the real 0000 plain bag, frame 14: the mug's region cut in two, 0.21 and 0.28 of it)
CONFIRM_IOU = 0.3       # a region overlapping one of the frames before by this much is not new (confirm_new)
GAP_FRAMES = 2      # a dropped region missing from this many frames in a row is still held where it reappears
CONTAINED = 0.8     # a region with this share of the smaller of it and a dropped one inside the other ...
SIZE_RATIO = 2.0    # ... and at most this many times larger or smaller is that dropped region
HELD_BEFORE = 2     # a held region is also matched where it was held in this many frames before the last


def _same_region(a: np.ndarray, b: np.ndarray, iou_min: float) -> float:
    """How well region ``a`` matches a dropped region ``b`` (bool masks): their IoU where it is at
    least ``iou_min``, or where at least ``CONTAINED`` of the smaller lies in the larger and the
    two differ in size by at most ``SIZE_RATIO`` (a small patch of clutter shifts and halves
    from frame to frame: IoU 0.36-0.48 with itself, 0.80-0.86 of the smaller inside); else 0."""
    inter = np.count_nonzero(a & b)
    if inter == 0:
        return 0.0
    na, nb = np.count_nonzero(a), np.count_nonzero(b)
    iou = inter / (na + nb - inter)
    if iou >= iou_min or (inter >= CONTAINED * min(na, nb) and max(na, nb) <= SIZE_RATIO * min(na, nb)):
        return iou
    return 0.0


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks (0 when both are empty)."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


class EstimateStage:
    name = "estimate"

    def __init__(self, cfg: PipelineConfig, catalogue: Catalogue | None, realtime: bool = False,
                 standalone: bool = False, part: Optional[tuple[int, int]] = None):
        self.cfg = cfg
        self.part = part            # (k, N): replica k of N sharing the objects (pipeline.replicas.owner)
        self.cfg_realtime = realtime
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
                                                       bf16=c.precision == "bf16", hypotheses=c.hypotheses,
                                                       batch_objects=c.batch_objects, seed=c.seed, freeze=c.freeze,
                                                       **kw)
            self.estimator.warm_up()        # before the stage reports ready: live, the first frames are not lost to it
            _warm_up_fitting()
            if catalogue is not None:
                unknown = [n for n in catalogue.names if n not in self.estimator.names]
                if len(unknown) == len(catalogue.names):
                    raise PipelineError(f"estimate: checkpoint {path} knows objects {', '.join(self.estimator.names)} "
                                        f"but the recording's catalogue has {', '.join(catalogue.names)}")
            self.known = set(self.estimator.names)
            from ..model_choice import shown_path
            self.checkpoint = shown_path(path, cfg.base_dir)
        self._order = list(catalogue.names) if catalogue is not None else list(getattr(self.estimator, "names", ()))
        self._rank = {n: i for i, n in enumerate(self._order)}       # the output's object order
        self.refine_cfg = cfg.estimate.icp_refine
        # tracking by refinement starts next to the pose: cheaper visibility and fewer points than the search's ICP
        self.refine_stages = cfg.track.live_refine_stages if realtime else cfg.track.refine_stages
        t = cfg.track
        observed = (t.live_refine_max_observed if realtime else 0) or t.refine_max_observed or self.refine_cfg.max_observed
        iterations = (t.live_refine_iterations if realtime else 0) or self.refine_cfg.max_num_iterations
        self.track_refine_cfg = dataclasses.replace(self.refine_cfg, visibility=t.refine_visibility,
                                                    max_observed=observed, max_num_iterations=iterations)
        self.verify_cfg = cfg.estimate.verify
        if self.verify_cfg.scoring_device == "auto":     # torch on the network's GPU, else numpy
            gpu = self.kind != "oracle" and cfg.estimate.csa6d.device.startswith("cuda")
            self.verify_cfg = dataclasses.replace(self.verify_cfg,
                                                  scoring_device=cfg.estimate.csa6d.device if gpu else "numpy")
        self.catalogue = catalogue
        self.label = "oracle" if self.kind == "oracle" else f"csa6d:{self.checkpoint}"
        # tracking by refinement (track.mode = "refine"): poses predicted by the track stage
        self.refine_mode = cfg.refine_tracking
        self.segment_every = cfg.segment.every if self.refine_mode else 1     # frames from one segmented frame to the next
        self.last_seq = -1
        self._feedback = None
        self._colour_cache: dict = {}
        self._spacing: dict[str, float] = {}        # name -> fitting.verify.point_spacing of its model points
        self._kept: dict = {}       # name -> T_cam_obj kept in frame _kept_seq (verification hysteresis)
        self._kept_seq = -2
        self.counts = {"network": 0, "refined": 0, "refine_failed": 0, "feedback_stale": 0, "poor_fit": 0,
                       "poor_fit_held": 0, "searches_behind": 0, "searches_deferred": 0, "quick": 0,
                       "superseded": 0, "by_alternative": 0, "redrawn": 0, "displaced": 0, "unconfirmed": 0, "joined": 0}
        self._background = None     # live: (seq, names, future) of the search running behind the stream
        self._executor = None
        self._search_failed: dict = {}      # name -> frame whose search behind gave it no pose
        self._redraw_failed: dict = {}      # name -> frame whose redraws all fitted it poorly
        self._instead: dict[str, tuple] = {}    # name -> (the last frame its region was reported as another object, times in a row, that object)
        self._rejected: list[Dropped] = []        # the regions of the network's masks dropped (or held) lately
        self._regions_before: list = []           # (seq, [coarse masks]) of the last segmented frames (confirm_new)
        self._flat_of: dict = {}                  # id(mask) -> (mask, flat) of this frame's regions (_flat)
        from fitting.pool import VerifyPool, verify_workers
        # a replica started by hand (``standalone``: csa6d stage estimate --replica K/N) counts on
        # its machine's cores, as its threads do (pipeline.replicas.stage_threads)
        share = 1 if standalone else cfg.estimate.replicas
        workers = verify_workers(cfg.estimate.verify_workers, share) if self.kind != "oracle" and self.verify_cfg.enabled else 1
        offload = False
        if realtime and self.refine_mode and cfg.estimate.live_search == "background" and not cfg.estimate.verify_workers:
            # live, the search runs behind the stream: in one worker process, not in a thread of this
            # one (the refinement of the tracked objects and the search would take turns at the GIL),
            # and in one only: more would take the cores the refinement needs on every frame
            workers, offload = 1, self.kind != "oracle" and self.verify_cfg.enabled
        self.verify_pool = VerifyPool(workers, offload=offload)   # its worker starts with the first search

    def feedback(self, fb: dict, replace: bool = False) -> None:
        """Refine mode: the track stage's predicted poses after frame ``fb["seq"]`` (see
        TrackStage._feedback). Used for frame ``seq + 1`` only (live: for any later frame);
        anything else is dropped and counted, never applied to the wrong frame. ``replace``:
        offline, the runner hands over exactly the poses the next frame needs (also when the
        stream is replayed from its start)."""
        seq = int(fb.get("seq", -1))
        if not replace and self._feedback is not None and seq <= int(self._feedback["seq"]):
            self.counts["feedback_stale"] += 1
            return
        self._feedback = fb

    def _predicted(self, p: Packet, following: bool = False) -> dict:
        """name -> predicted T_cam_obj for this frame (refine mode), {} on a full frame.
        ``following`` (a frame the segmentation network left out): never a full frame, and only
        the objects this stage posed in the previous frame, at the track stage's prediction where
        it has one (else at that pose): a track that lost its object waits for the next segmented
        frame, where it may be found again, rather than take another object's place."""
        fb = self._feedback
        if not self.refine_mode:
            return {}
        if following:
            own = self._kept if self._kept_seq == p.seq - 1 else {}
            fresh = fb is not None and (int(fb["seq"]) == p.seq - 1 or (self.cfg_realtime and int(fb["seq"]) < p.seq))
            track = {e["name"]: np.asarray(e["T"], float).reshape(4, 4) for e in fb.get("poses", [])} if fresh else {}
            return {name: track.get(name, T) for name, T in own.items()}
        live_behind = self.cfg_realtime and self.cfg.estimate.live_search == "background"
        # live: the poses this stage gave a later frame than the track stage has answered yet
        # (the frames that queued up while the first objects were searched) are the prediction
        # of the objects the track stage has none for, rather than a second quick search
        own = self._kept if live_behind and self._kept_seq < p.seq and (fb is None or int(fb["seq"]) < self._kept_seq) \
            else {}
        if fb is None:
            return dict(own)
        if self._full_frame(p.seq):
            return {}
        if int(fb["seq"]) != p.seq - 1 and not (self.cfg_realtime and int(fb["seq"]) < p.seq):
            self.counts["feedback_stale"] += 1
            return {}
        out = _fed_poses(fb)
        for name, T in own.items():
            out.setdefault(name, T)
        return out

    def _full_frame(self, seq: int) -> bool:
        """Whether ``seq`` is a full frame of ``track.reinit_every`` (refine mode; not live with the
        search behind the stream, where a full frame would stall it): every object searched."""
        every = self.cfg.track.reinit_every
        live_behind = self.cfg_realtime and self.cfg.estimate.live_search == "background"
        return bool(self.refine_mode and every and seq % every == 0 and not live_behind)

    def _tracked_alternatives(self, p: Packet, sel: dict, alts: dict, K: np.ndarray) -> None:
        """A full frame: each region's alternatives (``alts``, name -> names, changed in place)
        led by the objects tracked into this frame (the track stage's prediction) with at least
        ``SWAP_COVERAGE`` of them in the region, the best covered first: the region the
        segmentation names otherwise is searched as the tracked object when its own fits no pose."""
        fb = self._feedback
        if fb is None or int(fb["seq"]) != p.seq - 1:
            return
        poses = _fed_poses(fb)
        for q, mask in sel.items():
            cover = {n: self._coverage(n, T, mask, K) for n, T in poses.items() if n != q and n in self.known}
            lead = sorted((n for n, c in cover.items() if c >= SWAP_COVERAGE), key=lambda n: -cover[n])
            if lead:
                alts[q] = lead + [a for a in alts.get(q, []) if a not in lead]

    def _follow(self, predicted: dict, depth: np.ndarray, K: np.ndarray, p: Packet) -> dict:
        """A frame the segmentation network left out: name -> the mask of each predicted object
        this stage estimates (:func:`fitting.refine.mask_near_pose`: the depth within
        ``track.follow_distance_m`` of its model at the predicted pose), at least
        ``segment.min_pixels``; the packet gets them as its mask image and masks."""
        from fitting.refine import mask_near_pose
        sel = {}
        label = np.zeros(depth.shape, np.uint8)
        for name, T in predicted.items():
            pts = self._points(name)
            if pts is None or not self._owns(name):
                continue
            m = mask_near_pose(T, pts, depth, K, self.cfg.track.follow_distance_m, self._spacing_of(name, pts)) & (label == 0)
            if np.count_nonzero(m) >= self.cfg.segment.min_pixels:
                sel[name] = m
                label[m] = self.catalogue.by_name(name).index
        p.arrays["mask"] = label
        p.meta["masks"] = [{"name": n, "index": self.catalogue.by_name(n).index, "pixels": int(np.count_nonzero(m))}
                           for n, m in sel.items()]
        return sel

    def _joined(self, name: str, T_pred: np.ndarray, mask: np.ndarray, spare: list, K: np.ndarray):
        """A tracked object whose refinement in its region fitted poorly: that region joined with
        the ``spare`` regions (named as another tracked object, which took a region it fills
        better) holding at least JOIN_COVERAGE of the object at its predicted pose -- the two
        parts of one object's region that a crease or the network's names cut apart; None when
        none does."""
        parts = [m for m in spare if self._coverage(name, T_pred, m, K) >= JOIN_COVERAGE]
        return np.logical_or.reduce([mask, *parts]) if parts else None

    def _coverage(self, name: str, T_cam_obj: np.ndarray, mask: np.ndarray, K: np.ndarray) -> float:
        """fitting.refine.mask_coverage of the object at ``T_cam_obj`` by ``mask``."""
        from fitting.refine import mask_coverage
        pts = self._points(name)
        return 0.0 if pts is None else mask_coverage(pts, T_cam_obj, mask, K)

    def _spacing_of(self, name: str, pts: np.ndarray) -> float:
        """fitting.visibility.point_spacing of the object's model points: a KD-tree, once per object."""
        if name not in self._spacing:
            from fitting.visibility import point_spacing
            self._spacing[name] = point_spacing(pts)
        return self._spacing[name]

    def _refined(self, name: str, T_pred: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray):
        """ICP from the predicted pose; the entry if its fit scores at least track.refine_min_score."""
        from fitting.refine import masked_points, refine_pose
        from fitting.verify import pose_score
        pts = self._points(name)
        if pts is None:
            return None
        spacing = self._spacing_of(name, pts)
        vc = self.verify_cfg
        obs = masked_points(depth, K, mask, vc.max_observed)
        if len(obs) < self.refine_cfg.min_points:
            return None
        r = refine_pose(T_pred, obs, pts, self.track_refine_cfg, stages=self.refine_stages, spacing=spacing)
        s = pose_score(r.T_cam_obj, obs, depth, K, mask, pts, vc.tau, spacing)
        if s.score < self.cfg.track.refine_min_score:
            return None
        return {"name": name, "T": [float(v) for v in r.T_cam_obj.ravel()], "confidence": float(s.score),
                "n_points": int(mask.sum()), "refined": {"score": round(float(s.score), 4), "icp": bool(r.accepted)}}

    def step(self, p: Packet) -> list[Packet]:
        if p.is_eos:
            if self.refine_mode:
                p.meta["estimate_counts"] = dict(self.counts)
            return [p]
        t0 = time.perf_counter()
        masks = p.meta.get("masks", [])
        self._flat_of = {}
        if self.kind == "oracle":
            gt = p.meta.get("gt", {}).get("objects")
            if gt is None and self.frames == 0:
                raise PipelineError("estimate: the oracle needs ground truth (/ground_truth/objects) in the recording")
            ests = self.oracle.estimate(p.seq, gt or [], {m["name"]: m["pixels"] for m in masks if self._owns(m["name"])})
            skipped = []
        else:
            mask_img = np.asarray(p.arrays["mask"])
            sel = {m["name"]: mask_img == m["index"] for m in masks if m["name"] in self.known}
            K = np.asarray(p.meta["K"], float).reshape(3, 3)
            depth = np.asarray(p.arrays["depth"], np.float32)
            alts = {m["name"]: [a for a in m.get("alternatives", []) if a in self.known] for m in masks
                    if m["name"] in sel}
            following = p.meta.get("masks_by") == "tracks"      # a frame the segmentation network left out
            predicted = self._predicted(p, following)
            by_network = p.meta.get("masks_by") == "network"
            if following:
                sel = self._follow(predicted, depth, K, p)
            poor_before = self._poor_before(p.seq) if predicted else set()
            if by_network and self._full_frame(p.seq):
                self._tracked_alternatives(p, sel, alts, K)
            lent = {}                                # tracked object -> the name of the region it refines in, lost its own
            spare = []                               # the own-named regions of tracked objects that took another
            for name in predicted:
                # a tracked object whose region the segmentation named otherwise, with it among the
                # region's alternatives (or found there lately), and at least SWAP_COVERAGE of the
                # object at its predicted pose in the region: the region is refined as the tracked
                # object where the object has no region of its own name (a region that fits it not
                # is then searched under its own name), or where the region's own object was a poor
                # fit in the previous segmented frame (or explained there as another) -- also where
                # a region bears its name, when more of the object falls in the other (the name
                # given to a patch of clutter; its own-named region is then not searched)
                cover = {q: self._coverage(name, predicted[name], sel[q], K) for q in sel
                         if q not in predicted and (q in poor_before or name not in sel)
                         and (name in alts.get(q, ()) or self._instead.get(q, (0, 0, ""))[2] == name)}
                primary = max(cover, key=cover.get, default=None)
                if primary is None or cover[primary] < SWAP_COVERAGE:
                    continue
                if name in sel:
                    if self._coverage(name, predicted[name], sel[name], K) >= cover[primary]:
                        continue
                    spare.append(sel.pop(name))
                    self.counts["displaced"] += 1
                elif primary not in poor_before:
                    lent[name] = primary
                sel[name] = sel.pop(primary)
                self.counts["by_alternative"] += self._owns(name)
            elsewhere = {n for n in sel if not self._owns(n)}      # objects another replica estimates
            if elsewhere:
                sel = {n: m for n, m in sel.items() if n not in elsewhere}
                predicted = {n: T for n, T in predicted.items() if self._owns(n)}
            by_mask = dict(sel)                      # every object's mask, also once it leaves sel
            refined = []
            for name, T_pred in predicted.items():
                if name in sel:
                    e = self._refined(name, T_pred, depth, K, sel[name])
                    if e is not None:
                        refined.append(e)
                        del sel[name]
                        continue
                    joined = None if name in lent else self._joined(name, T_pred, sel[name], spare, K)
                    e = None if joined is None else self._refined(name, T_pred, depth, K, joined)
                    if e is not None:               # its region cut in two, the other part given up by another
                        refined.append(e)
                        del sel[name]
                        by_mask[name] = joined
                        spare = [m for m in spare if not np.any(m & joined)]
                        self.counts["joined"] += 1
                        continue
                    self.counts["refine_failed"] += 1
                    if name in lent:                # searched under its own name, the object among its alternatives
                        sel[lent[name]] = sel.pop(name)
                        by_mask[lent[name]] = by_mask.pop(name)
                        self.counts["by_alternative"] -= self._owns(name)
            rgb = np.asarray(p.arrays["rgb"])
            if self._background is not None:          # live: a search of earlier frames has landed
                refined = self._landed(depth, K, sel, refined, {e["name"]: by_mask[e["name"]] for e in refined})
            self.counts["refined"] += len(refined)
            if following:                             # no search: the next segmented frame finds what is new
                sel = {}
            held = self._held_rejections(sel, p) if by_network else {}
            for name in held:
                del sel[name]
            if by_network and not following:
                new = self._unconfirmed(sel, p.seq, mask_img, masks)
                for name in new:
                    del sel[name]
                held.update(new)
            # live: the search behind the stream while objects are tracked; with nothing tracked, label
            # masks get quick poses at once, network masks (which may hold no object) the verified search inline
            if sel and self.cfg_realtime and self.cfg.estimate.live_search == "background" and (refined or not by_network):
                if not refined:                       # nothing tracked yet: quick poses now, the search behind
                    refined = self._quick(rgb, depth, K, sel, p.seq)
                self._search_behind(rgb, depth, K, sel, p.seq, by_network, alts, elsewhere)
                sel = {}
            self.counts["network"] += len(sel)
            posed = elsewhere | {e["name"] for e in refined}      # not searched for as a region's alternative
            ests, skipped, poor = self._full_search(rgb, depth, K, sel, p.seq, by_network, alts=alts, elsewhere=posed)
            if not following:
                self._remember_rejections(poor, by_mask, p.seq, depth, K)
            if self.part is not None:                # the track stage hands them to every replica
                p.meta["poor_fit"] = sorted({d.name for d in self._rejected if d.seq == p.seq}
                                            | {n for n, (s, _, _) in self._instead.items() if s == p.seq})
            ests = ests + refined
            skipped += [{"name": n, "reason": why} for n, why in held.items()]
        ests, skipped = in_order(ests, self._rank), in_order(skipped, self._rank)   # as replicas' parts are joined
        if self.kind != "oracle":
            self._keep(ests, p.seq)
        self.frames += 1
        self.last_seq = p.seq
        if not (self.cfg.sink.copy_input or self.cfg.sink.live_view):
            p.arrays.pop("rgb", None)         # nothing downstream needs colour unless the sink copies or serves it
            if not self._odometry_needs_depth(p):
                p.arrays.pop("depth", None)   # nor depth and masks, unless the track stage runs odometry on them
                p.arrays.pop("mask", None)
        p.meta["estimates"] = ests
        p.meta["skipped"] = skipped
        p.meta.setdefault("stage_ms", {})["estimate"] = (time.perf_counter() - t0) * 1e3
        return [p]

    def _full_search(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, sel: dict, seq: int, by_network: bool,
                     hold: bool = True, alts: Optional[dict] = None, elsewhere=frozenset()) -> tuple[list, list, dict]:
        """The network and the verification search for the objects of ``sel`` (name -> mask) in
        frame ``seq``: (estimates, skipped, poor fits name -> reason). ``hold``: the
        verification's hysteresis about the previous frame's poses (not for a search behind).
        ``alts``: name -> the objects its region may be instead (the segmentation network's
        regions); a region whose object fits no pose is searched as those (a flat one not, unless
        ``estimate.verify.flat_alternatives``), and the best of them
        that fits is reported in its place (``instead_of``); not as an object of ``elsewhere`` (in
        this frame, another replica's, or posed already). A region found as another object within
        its :meth:`_instead_window` is searched as that object first, its own name then the first
        of its alternatives (the same search, one fewer where the network keeps the wrong name)."""
        if not sel:
            return [], [], {}
        alts = dict(alts or {})
        named = {}                              # the object searched first -> the network's name of its region
        if by_network:
            for name in list(sel):
                other = self._recent_instead(name, seq)
                if other and other not in sel and other not in named and other not in elsewhere and other in self.known:
                    named[other] = name
                    alts[other] = [name] + [a for a in alts.get(name, ()) if a != other]
            first = {n: o for o, n in named.items()}     # the network's name -> the object searched first
            sel = {first.get(name, name): m for name, m in sel.items()}
        ests, skipped, poor = self._search_once(rgb, depth, K, sel, seq, by_network, hold)
        for e in ests:
            if e["name"] in named:
                e["instead_of"] = named[e["name"]]
                self._found_instead(named[e["name"]], seq, e["name"])
                self.counts["by_alternative"] += 1
        taken = set(sel) | set(named.values()) | {e["name"] for e in ests} | set(elsewhere)
        for name in [n for n in poor if alts.get(n)]:
            tries = {a: sel[name] for a in alts[name] if a not in taken or a == named.get(name)}
            if not tries or (not self.verify_cfg.flat_alternatives and self._flat(sel[name], depth, K)):
                continue
            found, _, _ = self._search_once(rgb, depth, K, tries, seq, by_network, False)
            if found:
                best = max(found, key=lambda e: (e.get("verify") or {}).get("score", e["confidence"]))
                own = named.get(name, name)     # the network's name of the region
                if best["name"] != own:
                    best["instead_of"] = own
                    self._found_instead(own, seq, best["name"])
                    self.counts["by_alternative"] += 1
                ests.append(best)
                taken.add(best["name"])
                del poor[name]                  # the region is explained: not a poor fit to hold
                skipped = [k for k in skipped if k["name"] != name]
        poor = {named.get(n, n): why for n, why in poor.items()}      # under the network's names, as its masks
        for k in skipped:
            k["name"] = named.get(k["name"], k["name"])
        return ests, skipped, poor

    def _recent_instead(self, name: str, seq: int) -> str:
        """The object the region named ``name`` was reported as (``instead_of``) within its
        :meth:`_instead_window` before frame ``seq``; "" if none."""
        last = self._instead.get(name)
        if last is None or not (seq - self._instead_window(last[1]) <= last[0] < seq):
            return ""
        return last[2]

    def _search_once(self, rgb, depth, K, sel: dict, seq: int, by_network: bool, hold: bool) -> tuple[list, list, dict]:
        """:meth:`_full_search` without the alternatives."""
        from fitting.search import settle, verify_record
        results = self.estimator.estimate(rgb, depth, K, sel, frame=seq)
        previous = self._kept if hold and self._kept_seq == seq - 1 and self.verify_cfg.hold_margin > 0 else {}
        fitted = settle(results, depth, K, sel, self._points, self.verify_cfg, self.refine_cfg, self.estimator.hypotheses,
                        rgb=rgb, colours_of=self._colours, previous_of=previous.get, pool=self.verify_pool,
                        colour_below=COLOUR_BELOW * self.verify_cfg.min_score if by_network else 0.0)
        if not by_network and self.verify_cfg.enabled:
            self._redraw(results, fitted, rgb, depth, K, sel, seq, previous)
        ests = [{"name": r.name, "T": [float(v) for v in r.T_cam_obj.ravel()], "confidence": float(r.confidence),
                 "n_points": int(r.n_points)} for r in results if r.ok]
        for e in ests:
            f = fitted.get(e["name"])
            if f is not None and self.verify_cfg.enabled:
                e["verify"] = verify_record(f, previous.get(e["name"]))
            elif f is not None:             # ICP alone (verification off)
                e["icp"] = {"accepted": bool(f.accepted), "median_before_mm": float(f.median_before) * 1e3,
                            "median_after_mm": float(f.median_after) * 1e3}
        if by_network and self.verify_cfg.min_support > 0:
            from fitting.verify import mask_support
            for e in ests:
                if "verify" in e:
                    pts = self._points(e["name"])
                    e["verify"]["support"] = round(mask_support(np.asarray(e["T"], float).reshape(4, 4), sel[e["name"]], K,
                                                                pts, self._spacing_of(e["name"], pts)), 3)
        # masks of the segmentation network (not the recording's labels, which name objects that are
        # there): an object no pose of which explains the depth is most likely not there
        poor = {e["name"]: why for e in ests if (why := self._poor_fit(e, by_network))}
        if poor:
            self.counts["poor_fit"] += len(poor)
            ests = [e for e in ests if e["name"] not in poor]
        skipped = [{"name": r.name, "reason": r.skipped_reason} for r in results if not r.ok]
        skipped += [{"name": n, "reason": why} for n, why in poor.items()]
        return ests, skipped, poor

    def _redraw(self, results: list, fitted: dict, rgb, depth, K, sel: dict, seq: int, previous: dict) -> None:
        """Label masks: an object whose best pose scores below ``estimate.csa6d.redraw_below`` is
        estimated again on other draws of its points (``redraws``), and the best-fitting search
        kept (``results`` and ``fitted`` updated in place). The network's hypotheses hinge on the
        sampled points: an object none of whose hypotheses lead to a pose that explains the depth
        is often found on another draw (the real ycbv-sample 0001's mustard bottle). An object
        whose redraws all fit poorly gets none for ``redraw_wait`` frames (a mostly hidden
        object, searched on every frame, would pay for them on every frame)."""
        from fitting.search import settle
        c = self.cfg.estimate.csa6d
        tried = set()
        for draw in range(1, c.redraws + 1):
            low = {r.name: k for k, r in enumerate(results)
                   if r.ok and r.name in fitted and fitted[r.name].score.score < c.redraw_below
                   and seq - self._redraw_failed.get(r.name, -(1 << 30)) > c.redraw_wait}
            if not low:
                break
            tried |= set(low)
            again = self.estimator.estimate(rgb, depth, K, {n: sel[n] for n in low}, frame=seq, draw=draw)
            refit = settle(again, depth, K, sel, self._points, self.verify_cfg, self.refine_cfg, self.estimator.hypotheses,
                           rgb=rgb, colours_of=self._colours, previous_of=previous.get, pool=self.verify_pool)
            self.counts["redrawn"] += len(low)
            for r in again:
                f = refit.get(r.name)
                if f is not None and f.score.score > fitted[r.name].score.score:
                    results[low[r.name]] = r
                    fitted[r.name] = f
        for name in tried:
            if fitted[name].score.score < c.redraw_below:
                self._redraw_failed[name] = seq
            else:
                self._redraw_failed.pop(name, None)

    def _search_behind(self, rgb, depth, K, sel: dict, seq: int, by_network: bool, alts: Optional[dict] = None,
                       elsewhere=frozenset()) -> None:
        """Live, while other objects are tracked: the full search of the objects of ``sel`` (new or
        lost) runs in a thread on this frame while the next frames are refined; it lands in a later
        frame (:meth:`_landed`). One search at a time: objects that find one running wait."""
        wait = self.cfg.estimate.live_retry_frames
        due = {n: m for n, m in sel.items() if seq - self._search_failed.get(n, -(1 << 30)) > wait}
        if self._background is not None or not due:   # one running, or all searched lately without a pose
            self.counts["searches_deferred"] += len(sel)
            return
        sel = due
        if self._executor is None:
            from concurrent.futures import ThreadPoolExecutor
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="search-behind")
        self.counts["searches_behind"] += 1
        self.counts["network"] += len(sel)
        self._background = (seq, set(sel), self._executor.submit(self._full_search, rgb, depth, K, dict(sel), seq,
                                                                 by_network, False, alts, set(elsewhere)))

    def _quick(self, rgb, depth, K, sel: dict, seq: int) -> list:
        """Live, nothing tracked yet: per object the network hypothesis that fits the masked depth
        best, ICP-refined as a tracked object is (``quick``: no verification search; the search
        behind the stream follows and supersedes it where it fits better)."""
        from fitting.refine import masked_points
        from fitting.verify import pose_score
        out = []
        for r in self.estimator.estimate(rgb, depth, K, sel, frame=seq):
            pts = self._points(r.name) if r.ok else None
            if pts is None:
                continue
            spacing = self._spacing_of(r.name, pts)
            obs = masked_points(depth, K, sel[r.name], self.verify_cfg.max_observed)
            cands = [r.T_cam_obj] + [T for T, _ in (r.alternatives or [])]
            best = max(cands, key=lambda T: pose_score(T, obs, depth, K, sel[r.name], pts, self.verify_cfg.tau,
                                                      spacing).score)
            e = self._refined(r.name, best, depth, K, sel[r.name])
            if e is not None:
                e["quick"] = True
                out.append(e)
        self.counts["quick"] += len(out)
        return out

    def _landed(self, depth, K, sel: dict, refined: list, refined_masks: dict) -> list:
        """The poses of a finished search behind, each refined from the frame it searched onto
        this one (ICP, as a track's prediction is): an object of ``sel`` (not tracked) leaves it
        with that pose; a tracked one of ``refined`` takes it where it fits this frame better
        (by 0.05 in score), marked ``supersedes`` (its track re-seeds); ``refined_masks``: their
        masks. Returns ``refined`` updated; unchanged while the search runs."""
        seq, names, fut = self._background
        if not fut.done():
            return refined
        self._background = None
        ests, _, _ = fut.result()               # the search's errors are the stage's
        for name in names:                      # no pose from it: not searched again for a while
            self._search_failed[name] = seq
        current = {e["name"]: k for k, e in enumerate(refined)}
        out = list(refined)
        for e in ests:
            name = e["name"]
            if name not in sel and name not in current:
                continue
            mask = sel[name] if name in sel else refined_masks[name]
            r = self._refined(name, np.asarray(e["T"], float).reshape(4, 4), depth, K, mask)
            if r is None:
                continue
            r["verify"] = dict(e.get("verify") or {})
            r["searched_in"] = seq
            self._search_failed.pop(name, None)
            if name in sel:
                out.append(r)
                del sel[name]
            elif r["confidence"] > out[current[name]]["confidence"] + 0.05:
                r["verify"]["supersedes"] = True
                out[current[name]] = r
                self.counts["superseded"] += 1
        return out

    def _owns(self, name: str) -> bool:
        """Whether this process estimates ``name`` (always, unless replicas share the objects)."""
        return self.part is None or owner(name, self._order, self.part[1]) == self.part[0]

    def _poor_before(self, seq: int) -> set:
        """The objects dropped as poor fits in the segmented frame before ``seq``, or whose regions
        were reported as other objects in the ``reject_memory`` segmented frames before: this
        stage's own; with replicas sharing the objects, every replica's, as the track stage's
        feedback for frame ``seq - 1`` carries them."""
        if self.part is None:
            last = range(seq - self.segment_every, seq)
            return {d.name for d in self._rejected if d.seq in last} | \
                {n for n, (s, times, _) in self._instead.items() if seq - self._instead_window(times) <= s < seq}
        fb = self._feedback
        return set(fb.get("poor_fit", ())) if fb is not None and int(fb["seq"]) == seq - 1 else set()

    def _instead_window(self, times: int) -> int:
        """Frames a region reported as another object stays "explained as another" (the tracked
        object refines there): ``reject_memory`` segmented frames, doubled for each time in a row
        that its re-search found it so again, up to ``reject_memory_max``."""
        c = self.verify_cfg
        return _doubled(max(c.reject_memory, 1), times, c.reject_memory_max) * self.segment_every

    def _found_instead(self, name: str, seq: int, other: str) -> None:
        """The region named ``name`` was reported as object ``other`` in frame ``seq``: again in a
        row when its last time was at most ``GAP_FRAMES`` segmented frames before its window ran out."""
        last = self._instead.get(name)
        again = last is not None and seq - last[0] <= self._instead_window(last[1]) + GAP_FRAMES * self.segment_every
        self._instead[name] = (seq, last[1] + 1 if again else 1, other)

    def _unconfirmed(self, sel: dict, seq: int, mask_img: np.ndarray, masks: list) -> dict:
        """name -> reason for the regions of ``sel`` (name -> mask) that overlap (IoU >=
        ``CONFIRM_IOU``, on every 4th pixel) no region of the previous ``GAP_FRAMES + 1``
        segmented frames (``estimate.verify.confirm_new``; none on the first): searched once seen
        again. Then this frame's regions (``masks``: the packet's, in ``mask_img``) are remembered."""
        if not self.verify_cfg.confirm_new:
            return {}
        out = {}
        window = (GAP_FRAMES + 1) * self.segment_every
        self._regions_before = [(s, r) for s, r in self._regions_before if seq - window <= s < seq]
        coarse = np.asarray(mask_img)[::4, ::4]
        if self._regions_before:
            before = [r for _, rs in self._regions_before for r in rs]
            for name, mask in sel.items():
                m = mask[::4, ::4]
                if not any(_iou(m, r) >= CONFIRM_IOU for r in before):
                    out[name] = "a new region: searched once seen again (estimate.verify.confirm_new)"
                    self.counts["unconfirmed"] += 1
        self._regions_before.append((seq, [coarse == m["index"] for m in masks]))
        return out

    def _held_rejections(self, sel: dict, p: Packet) -> dict:
        """name -> reason for the objects of ``sel`` (name -> mask) whose region was dropped as a
        poor fit, under any name, and is where it was (:meth:`Dropped.matches`: mask IoU >=
        ``reject_iou``, or a patch of clutter that shifted and shrank or grew): not searched again
        for :meth:`Dropped.hold` frames after its last search, also where it was missing from
        frames in between (a small region is not found in every frame).
        Static clutter that the network names an object, and names another from frame to frame,
        would cost a search every frame; a region dropped again is held twice as long."""
        c = self.verify_cfg
        out = {}
        if c.reject_memory <= 0 and c.reject_flat_frames <= 0:
            return out
        before = [(k, d) for k, d in enumerate(self._rejected) if d.seq < p.seq]
        for name, mask in sel.items():
            iou, k, d = max(((d.matches(mask, c.reject_iou), k, d) for k, d in before
                             if p.seq - d.searched <= d.hold(c)), default=(0.0, -1, None), key=lambda t: t[0])
            if d is None or iou <= 0.0:
                continue
            held = dataclasses.replace(d, mask=mask, seq=p.seq, name=name,     # held on, under its new name
                                       before=((d.mask,) + d.before)[:HELD_BEFORE])
            if self._rejected[k].seq == p.seq:       # already held on by another region of this frame
                self._rejected.append(held)
            else:
                self._rejected[k] = held
            was = d.name
            self.counts["poor_fit_held"] += 1
            kind = f"a flat region (thinner than estimate.verify.reject_flat_m {c.reject_flat_m} m)" if d.flat else "its region"
            out[name] = (f"poor fit: {kind} dropped in frame {d.searched} as {was}, where it is "
                         f"(IoU {iou:.2f}), held for {d.hold(c)} frames")
        return out

    def _remember_rejections(self, poor: dict, masks: dict, seq: int, depth: np.ndarray, K: np.ndarray) -> None:
        """Keep this frame's poor fits (and those held, already updated) for the next frame;
        ``masks``: name -> mask, also of a region refined as a tracked object of its alternatives.
        Each is kept with whether its region is flat (``reject_flat_m``: its points' smallest
        extent, metres), and with how many searches in a row dropped it (a region held until
        lately, where it is). A region is forgotten once its hold has run out and it was not seen
        for more than ``GAP_FRAMES`` segmented frames."""
        c = self.verify_cfg
        before = [d for d in self._rejected if d.seq < seq]
        gap = GAP_FRAMES * self.segment_every
        self._rejected = [d for d in self._rejected if d.seq >= seq - gap or seq - d.searched <= d.hold(c) + gap]
        for name in poor:
            mask = masks[name]
            drops = 1 + max((d.drops for d in before if d.matches(mask, c.reject_iou) > 0.0), default=0)
            self._rejected.append(Dropped(mask, seq, seq, self._flat(mask, depth, K), drops, name, mask))

    def _flat(self, mask: np.ndarray, depth: np.ndarray, K: np.ndarray) -> bool:
        """Whether the masked depth's points are thinner than ``estimate.verify.reject_flat_m``
        in their smallest extent (``csa6d.regions.extents``; 0 = never)."""
        limit = self.verify_cfg.reject_flat_m
        if limit <= 0:
            return False
        seen = self._flat_of.get(id(mask))         # asked before of this frame's mask (its alternatives, its hold)
        if seen is not None and seen[0] is mask:
            return seen[1]
        from csa6d.regions import extents
        from fitting.refine import masked_points
        pts = masked_points(depth, K, mask, 2000)
        flat = len(pts) >= 20 and float(extents(pts)[2]) < limit
        self._flat_of[id(mask)] = (mask, flat)
        return flat

    def _poor_fit(self, e: dict, by_network: bool) -> str:
        """Why an estimate of an object masked by the segmentation network is not reported ("" when
        it is): no pose of the object explains the masked depth well enough (``min_score``), too
        little of its model seen at that pose falls in its mask (``min_support``: a small region
        of clutter explained by an object "hidden" behind another), or its textured model at that
        pose is far brighter or darker than the image (``max_brightness``: a bright box fitted onto
        a black keyboard). Objects of the recording's label masks are there:
        never dropped."""
        v, c = e.get("verify"), self.verify_cfg
        if not by_network or v is None:
            return ""
        if v["score"] < c.min_score:
            return f"poor fit: verification score {v['score']:.2f} < estimate.verify.min_score {c.min_score}"
        if v.get("support") is not None and v["support"] < c.min_support:
            return (f"poor fit: {v['support']:.2f} of its model's points seen at the pose fall in its mask "
                    f"< estimate.verify.min_support {c.min_support}")
        b = v.get("brightness")
        if c.max_brightness > 0 and b is not None and abs(b) > c.max_brightness:
            return (f"poor fit: brightness ln-ratio {b:+.2f} of the image to the model beyond "
                    f"estimate.verify.max_brightness {c.max_brightness}")
        return ""

    def _odometry_needs_depth(self, p: Packet) -> bool:
        """Whether the track stage estimates the camera's motion from this frame's depth (and
        masks): :func:`pipeline.stages.track.camera_source`, the rule it applies itself."""
        from .track import camera_source
        return self.cfg.track.enabled and camera_source(
            self.cfg.track.ego_motion, p.meta.get("gt", {}).get("T_world_cam") is not None) == "odometry"

    def _points(self, name: str):
        cat = self.catalogue
        return cat.by_name(name).points if cat is not None and name in cat else None

    def _colours(self, name: str) -> tuple:
        """(points, colours) of the object's coloured mesh for the verification, or (None, None)."""
        if name not in self._colour_cache:
            from fitting.verify import coloured_points
            cat = self.catalogue
            cp = coloured_points(cat.by_name(name)) if cat is not None and name in cat else None
            self._colour_cache[name] = cp if cp is not None else (None, None)
        return self._colour_cache[name]

    def _keep(self, ests: list[dict], seq: int) -> None:
        """Remember this frame's poses: the verification's reference in frame ``seq + 1`` only
        (an object not seen in this frame has none; a frame sent again starts afresh)."""
        self._kept = {e["name"]: np.asarray(e["T"], float).reshape(4, 4) for e in ests}
        self._kept_seq = seq

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        self.verify_pool.close()
