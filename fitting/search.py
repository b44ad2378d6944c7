"""One frame's network estimates settled against the depth: the one estimation step that the
estimate stage and ``csa6d holdout`` share, so that their figures come from the same code.

``results`` are the network's per-object estimates (``csa6d.inference.Estimate``: ``name``,
``ok``, ``T_cam_obj`` (4, 4) camera frame, metres, ``confidence``, ``alternatives`` = [(T, conf)]
of the other hypotheses). :func:`settle` changes them in place:

* verification on (``VerifyConfig.enabled``): per object the verification search
  (:func:`fitting.verify.verify_pose`) over its hypotheses and their principal-axis flips,
  scored against depth, mask and colours, the best ICP-refined when ``refine`` is on;
* off, with several hypotheses: the one whose visible model points fit the depth best;
* off, with ICP on: the estimate ICP-refined, kept when the fit improves.
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from .config import RefineConfig, VerifyConfig

__all__ = ["settle", "verify_results", "verify_record", "SUPERSEDE_RAD"]

SUPERSEDE_RAD = np.radians(20.0)    # a verified pose turned this far from the previous frame's supersedes it (the
                                    # network's hypotheses are at least 20 degrees apart)


def verify_results(results, depth: np.ndarray, K: np.ndarray, masks: dict, points_of: Callable,
                   verify: VerifyConfig, refine: Optional[RefineConfig], *, rgb: Optional[np.ndarray] = None,
                   colours_of: Optional[Callable] = None, previous_of: Optional[Callable] = None,
                   pool=None, colour_below: float = 0.0) -> dict:
    """The verification search of every estimate with model points; each result's pose (and,
    when a later hypothesis won, its confidence) replaced by the search's. ``points_of(name)``:
    model points (N, 3) or None; ``colours_of(name)``: (points, colours) of the coloured mesh or
    (None, None); ``previous_of(name)``: the previous frame's pose (hysteresis) or None; ``pool``:
    a :class:`fitting.pool.VerifyPool` (None: in this process); ``colour_below``: see
    :func:`fitting.verify.verify_pose`. Returns name -> :class:`VerifyResult`."""
    from .verify import verify_pose
    todo, jobs = [], []
    for r in results:
        pts = points_of(r.name) if r.ok else None
        if pts is None:
            continue
        cands = [r.T_cam_obj] + [T for T, _ in (r.alternatives or [])]
        cp, cc = colours_of(r.name) if colours_of is not None else (None, None)
        previous = previous_of(r.name) if previous_of is not None else None
        todo.append(r)
        jobs.append(((cands, depth, K, masks[r.name], pts, verify, refine),
                     {"previous": previous, "rgb": rgb, "colour_points": cp, "colours": cc,
                      "colour_below": colour_below}))
    if pool is not None:
        found = pool.search(jobs, [int(np.count_nonzero(masks[r.name])) for r in todo] if pool.parallel else None)
    else:
        found = [verify_pose(*a, **k) for a, k in jobs]
    out = {}
    for r, v in zip(todo, found):
        if v is None:
            continue
        r.T_cam_obj = v.T_cam_obj
        if v.index > 0:
            r.confidence = r.alternatives[v.index - 1][1]
        out[r.name] = v
    return out


def verify_record(v, previous: Optional[np.ndarray]) -> dict:
    """A verification result as the estimate's ``verify`` record (JSON): score, which hypothesis,
    ICP, colour, brightness, and whether it turned away from the previous frame's pose
    (``supersedes``: the track stage lets it re-seed the object's track)."""
    from geometry.lie import rotation_angle
    return {"score": round(float(v.score.score), 4), "index": int(v.index), "icp": bool(v.icp_accepted),
            "by_colour": bool(v.by_colour),
            "brightness": round(float(v.brightness), 3) if np.isfinite(v.brightness) else None,
            "supersedes": previous is not None and bool(
                rotation_angle(previous[:3, :3].T @ v.T_cam_obj[:3, :3]) > SUPERSEDE_RAD)}


def settle(results, depth: np.ndarray, K: np.ndarray, masks: dict, points_of: Callable, verify: VerifyConfig,
           refine: RefineConfig, hypotheses: int, **search) -> dict:
    """The estimates of one frame settled against the depth, as the module says; ``search``:
    the keywords of :func:`verify_results`. Returns name -> VerifyResult (verification) or
    name -> RefineResult (ICP alone); empty when neither ran."""
    depth = np.asarray(depth, np.float32)
    if verify.enabled:
        return verify_results(results, depth, K, masks, points_of, verify, refine if refine.enabled else None, **search)
    if hypotheses > 1:
        from .refine import keep_best_fitting
        keep_best_fitting(results, depth, K, masks, points_of)
    if not refine.enabled:
        return {}
    from .refine import refine_from_depth
    out = {}
    for r in results:
        pts = points_of(r.name) if r.ok else None
        if pts is None or r.T_cam_obj is None:
            continue
        ref = refine_from_depth(r.T_cam_obj, depth, K, masks[r.name], pts, refine)
        if ref.accepted:
            r.T_cam_obj = ref.T_cam_obj
        out[r.name] = ref
    return out
