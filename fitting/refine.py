"""Optional ICP refinement of an object pose against its model points visible from the camera.

Steps (:func:`refine_pose`):

1. visible model points (:mod:`fitting.visibility`), computed at the current estimate: by
   hidden-point removal (``visibility = "hpr"``, a convex hull per pose) or a z-buffer of the
   points (``"zbuffer"``). Registering against all model points would pull the pose towards
   the unseen back side (a ~4 mm bias, field notes).
2. the visible points (model frame) go into a kiss-icp ``VoxelHashMap``; the observed
   (segmented, camera-frame) points are registered against it with kiss-icp's robust
   point-to-point ICP starting at ``T_obj_cam = T_cam_obj^-1``; the result is inverted. A second
   stage recomputes visibility at the new pose with half the correspondence distance and kernel.
   At most ``max_observed`` observed points take part (an even subsample): a 640x480 object has
   tens of thousands, which cost seconds and add nothing over a few thousand.
3. accepted only if the median observed-to-nearest-model distance drops (by ``min_improvement``)
   and the correction stays within ``max_correction_t`` (m) / ``max_correction_rot`` (rad);
   otherwise the input pose is returned with ``accepted = False``.

kiss-icp is imported on first use.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from geometry.lie import rotation_angle, se3_inv
from geometry.camera import backproject, image_box, pixel_points, project
from geometry.transforms import check_rigid

from .config import RefineConfig
from .errors import RefineError
from .nearest import nearest
from .visibility import hidden_point_removal, point_spacing, zbuffer_visible

__all__ = ["RefineResult", "visible_points", "refine_pose", "refine_from_depth", "median_fit", "best_fitting",
           "keep_best_fitting", "masked_points", "mask_near_pose"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefineResult:
    """T_cam_obj (4, 4): refined pose if accepted, else the input. Distances in metres.

    median_before / median_after: median distance observed point -> nearest visible model point
    (over the points used, see ``max_observed``); n_observed counts all valid observed points;
    correction_t (m) / correction_rot (rad): size of T_init^-1 T_refined; n_visible, n_observed:
    point counts; reason: why it was rejected ("" when accepted).
    """
    T_cam_obj: np.ndarray
    accepted: bool
    median_before: float
    median_after: float
    correction_t: float
    correction_rot: float
    n_visible: int
    n_observed: int
    reason: str = ""


def visible_points(model_points: np.ndarray, T_cam_obj: np.ndarray, hpr_exponent: float = 2.5) -> np.ndarray:
    """Indices (V,) of model points (P, 3) (model frame, m) visible from the camera at T_cam_obj,
    by hidden-point removal."""
    pts = np.asarray(model_points, float).reshape(-1, 3)
    return hidden_point_removal(_posed(pts, T_cam_obj), hpr_exponent)


def _seen(model: np.ndarray, T: np.ndarray, config: RefineConfig, spacing: Optional[float]) -> np.ndarray:
    """The model points (V, 3, model frame) visible at T by ``config.visibility``."""
    if config.visibility == "zbuffer":
        # cells two point spacings wide; a tilted face descends by up to two cells to a neighbour
        return model[zbuffer_visible(_posed(model, T), spacing, config.zbuffer_slack,
                                     neighbour_slack=config.zbuffer_slack + 4.0 * spacing)]
    return model[visible_points(model, T, config.hpr_exponent)]


def median_fit(observed_cam: np.ndarray, model_cam: np.ndarray) -> float:
    """Median distance (m) from observed points (M, 3) to the nearest of model points (V, 3)."""
    d, _ = nearest(observed_cam, model_cam)
    return float(np.median(d))


def _posed(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def refine_pose(T_cam_obj: np.ndarray, observed_cam: np.ndarray, model_points: np.ndarray,
                config: RefineConfig = RefineConfig(), stages: int = 2, spacing: Optional[float] = None) -> RefineResult:
    """Refine T_cam_obj (4, 4) so the model points (P, 3, model frame, m) fit the observed object
    points (M, 3, camera frame, m). See the module docstring. ``spacing``: the model points'
    nearest-neighbour distance (m) for the z-buffer (computed when None and needed)."""
    from kiss_icp.mapping import VoxelHashMap
    from kiss_icp.registration import Registration

    T0 = check_rigid(T_cam_obj, "initial pose", RefineError)
    obs = np.asarray(observed_cam, float).reshape(-1, 3)
    obs = obs[np.all(np.isfinite(obs), axis=1)]
    n_obs = len(obs)
    if config.max_observed and len(obs) > config.max_observed:      # even stride: deterministic, keeps coverage
        obs = obs[np.linspace(0, len(obs) - 1, config.max_observed).astype(np.int64)]
    model = np.asarray(model_points, float).reshape(-1, 3)
    if len(model) < config.min_points:
        raise RefineError(f"model has {len(model)} points, need at least {config.min_points}")
    if config.visibility == "zbuffer" and spacing is None:
        spacing = point_spacing(model)
    vis = _seen(model, T0, config, spacing)
    before = median_fit(obs, _posed(vis, T0)) if len(obs) else float("nan")
    if len(obs) < config.min_points or len(vis) < config.min_points:
        return RefineResult(T0, False, before, before, 0.0, 0.0, len(vis), n_obs,
                            f"too few points (observed {len(obs)}, visible {len(vis)}, need {config.min_points})")
    reg = Registration(config.max_num_iterations, config.convergence_criterion, config.max_num_threads)
    T = T0
    for s in range(max(1, stages)):
        if s:
            vis = _seen(model, T, config, spacing)
        f = 0.5 ** s
        vmap = VoxelHashMap(config.voxel_size, 1e6, config.max_points_per_voxel or max(1, len(vis)))
        vmap.add_points(np.ascontiguousarray(vis))
        T_obj_cam = reg.align_points_to_map(np.ascontiguousarray(obs), vmap, se3_inv(T),
                                            config.max_correspondence * f, config.kernel * f)
        T = se3_inv(np.asarray(T_obj_cam, float))
    vis = _seen(model, T, config, spacing)
    after = median_fit(obs, _posed(vis, T))
    D = se3_inv(T0) @ T
    ct, cr = float(np.linalg.norm(D[:3, 3])), rotation_angle(D[:3, :3])
    reason = ""
    if not after < before * (1.0 - config.min_improvement):
        reason = f"fit did not improve (median {before * 1000:.2f} -> {after * 1000:.2f} mm)"
    elif ct > config.max_correction_t or cr > config.max_correction_rot:
        reason = (f"correction too large ({ct * 1000:.1f} mm, {np.degrees(cr):.1f} deg; limits "
                  f"{config.max_correction_t * 1000:.1f} mm, {np.degrees(config.max_correction_rot):.1f} deg)")
    if reason:
        log.debug("refinement rejected: %s", reason)
        return RefineResult(T0, False, before, after, ct, cr, len(vis), n_obs, reason)
    return RefineResult(T, True, before, after, ct, cr, len(vis), n_obs)


def refine_from_depth(T_cam_obj: np.ndarray, depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                      model_points: np.ndarray, config: RefineConfig = RefineConfig(),
                      max_depth: float = 10.0) -> RefineResult:
    """:func:`refine_pose` with the observed points back-projected from depth (H, W, metres)
    inside the object's ``mask`` (H, W) bool, intrinsics K (3, 3)."""
    obs = backproject(depth_m, K, ~np.asarray(mask, bool), 1e-6, max_depth)
    return refine_pose(T_cam_obj, obs, model_points, config)


def masked_points(depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray, max_observed: int = 0,
                  max_depth: float = 10.0) -> np.ndarray:
    """The depth (H, W, metres) inside ``mask`` (H, W) bool back-projected to camera-frame
    points (M, 3), non-finite ones dropped, an even subsample of at most ``max_observed``
    (0 = all): the observed object points of :func:`best_fitting` and :mod:`fitting.verify`."""
    obs = backproject(depth_m, K, ~np.asarray(mask, bool), 1e-6, max_depth)
    obs = obs[np.all(np.isfinite(obs), axis=1)]
    if max_observed and len(obs) > max_observed:
        obs = obs[np.linspace(0, len(obs) - 1, max_observed).astype(np.int64)]
    return obs


def mask_near_pose(T_cam_obj: np.ndarray, model_points: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
                   distance: float, spacing: Optional[float] = None, margin: float = 0.15) -> np.ndarray:
    """(H, W) bool: the pixels of the model's image box at T_cam_obj (grown by ``margin`` of its
    size) whose depth (H, W, metres) back-projects within ``distance`` (m) of a model point
    (P, 3, object frame) that faces the camera there (a z-buffer of the model; ``spacing``: its
    :func:`point_spacing`; every second pixel each way decides its 2 x 2 block). The object's
    mask where no segmentation is: a posed object followed from one frame to the next, an
    occluder in front and the support below left out."""
    H, W = np.shape(depth_m)
    out = np.zeros((H, W), bool)
    pts = np.asarray(model_points, float)
    spacing = point_spacing(pts) if spacing is None else spacing
    p = _posed(pts, T_cam_obj)
    p = p[zbuffer_visible(p, spacing, 0.005, K)]
    box = image_box(p, K, (H, W), margin) if len(p) else None
    if box is None:
        return out
    u0, v0, u1, v1 = box
    crop = np.asarray(depth_m)[v0:v1, u0:u1]
    ok = np.isfinite(crop) & (crop > 0)
    # every second pixel each way is tested, and decides its 2 x 2 block (a quarter of the queries)
    rows, cols = np.nonzero(ok[::2, ::2])
    if len(rows) == 0:
        return out
    obs = pixel_points(depth_m, K, 2 * rows + v0, 2 * cols + u0)
    near, _ = nearest(obs, p, distance)
    hit = np.zeros(ok[::2, ::2].shape, bool)
    hit[rows, cols] = np.isfinite(near)
    block = np.repeat(np.repeat(hit, 2, axis=0), 2, axis=1)[:ok.shape[0], :ok.shape[1]]
    out[v0:v1, u0:u1] = block & ok
    return out


def mask_coverage(model_points: np.ndarray, T_cam_obj: np.ndarray, mask: np.ndarray, K: np.ndarray,
                  n: int = 200) -> float:
    """The fraction of (up to ``n`` of) the model points (P, 3, object frame) at ``T_cam_obj``
    that project into ``mask`` (H, W bool); hidden points count too, points behind the camera
    do not: how much of the object a region covers, roughly."""
    pts = np.asarray(model_points, float)
    if not len(pts):
        return 0.0
    X = _posed(pts[:: max(1, len(pts) // n)], T_cam_obj)
    m = len(X)
    X = X[X[:, 2] > 1e-3]
    if not len(X):
        return 0.0
    uv = np.round(project(X, K)).astype(int)
    H, W = np.shape(mask)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return float(np.count_nonzero(np.asarray(mask)[uv[ok, 1], uv[ok, 0]])) / m


def best_fitting(candidates, depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray, model_points: np.ndarray,
                 hpr_exponent: float = 2.5, max_observed: int = 500, max_depth: float = 10.0) -> tuple[int, list]:
    """Index of the pose among ``candidates`` (list of (4, 4) T_cam_obj) whose visible model
    points fit the masked depth best (median nearest distance, metres), and all the fits."""
    obs = masked_points(depth_m, K, mask, max_observed, max_depth)
    if len(obs) == 0:
        return 0, [float("nan")] * len(candidates)
    model = np.asarray(model_points, float).reshape(-1, 3)
    fits = []
    for T in candidates:
        vis = model[visible_points(model, T, hpr_exponent)]
        fits.append(median_fit(obs, _posed(vis, T)))
    return int(np.nanargmin(fits)), fits


def keep_best_fitting(estimates, depth_m: np.ndarray, K: np.ndarray, masks, points_of) -> None:
    """For each estimate with ``alternatives`` (csa6d.inference.Estimate), keep the candidate
    that fits the masked depth best (:func:`best_fitting`), in place. ``masks``: name -> (H, W)
    bool; ``points_of``: name -> model points (N, 3), or None to leave that object as it is."""
    for e in estimates:
        pts = points_of(e.name) if e.T_cam_obj is not None and e.alternatives else None
        if pts is None:
            continue
        cands = [e.T_cam_obj] + [T for T, _ in e.alternatives]
        j, _ = best_fitting(cands, depth_m, K, masks[e.name], pts)
        if j:
            e.T_cam_obj, e.confidence = cands[j], e.alternatives[j - 1][1]
