"""Pose hypothesis verification against depth and the object's mask: which candidate pose
explains the observation, and a search over the model's principal-axis flips.

A network that gets an object's shape but not its rotation (a box standing where it lies, a
can upside down) leaves ICP in the wrong basin: ICP only corrects what is near. The search
(:func:`verify_pose`) adds to the candidates each of the 24 proper rotations that map the
model's principal axes onto themselves (signed permutations, about the model centroid),
re-centres every candidate on the observed points, scores all of them cheaply, ICP-refines
the best few and keeps the one that scores best (ties, within ``tie_margin``, go to the
candidate closest to the first one, the network's; given the pose kept in the previous frame,
ties within ``hold_margin`` go to the candidate closest to that one). With ``rounds`` > 1 the
flips of the best ICP-refined pose are searched again (the network's rotation is often a twin
plus a few tens of degrees: the first flips are all that far off, ICP aligns one of them and
its own flips hold the right one); when fewer than ``refine_top`` candidates fit at ``tau``
before ICP, they are ranked for it at the looser ``coarse_tau``.

Score (:func:`pose_score`) of a pose, all in the camera frame, metres:

* model side: the model points visible at the pose (a z-buffer over the projected points),
  projected into the image. A point *agrees* when the observed depth at its pixel is within
  ``tau`` of it and the pixel is in the mask; it *violates* when the observed surface lies more
  than ``tau`` behind it (the model would hide what the camera sees). Points behind the
  observed surface (occluded), outside the image or on pixels without depth are not counted.
  ``agree`` and ``violate`` are fractions of the counted points.
* observed side: ``coverage``, the fraction of observed (masked, back-projected) points within
  ``tau`` of a visible model point.
* ``score = coverage * max(agree - violate, 0)``, in [0, 1].
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from geometry.lie import rotation_angle
from tracking.symmetry import axis_flips, flip_transforms

from .config import RefineConfig, VerifyConfig
from .nearest import Queries
from .refine import masked_points, refine_pose
from .visibility import _median, point_spacing, zbuffer_visible, zbuffer_visible_many

__all__ = ["PoseScore", "point_spacing", "pose_score", "pose_scores", "mask_support", "colour_agreement", "brightness_ratio",
           "coloured_points", "axis_flips", "flip_transforms", "principal_alignment", "recentred", "recentred_many",
           "verify_pose", "VerifyResult"]


@dataclass(frozen=True)
class PoseScore:
    """score in [0, 1] (higher is better); coverage, agree, violate: fractions (see module)."""
    score: float
    coverage: float
    agree: float
    violate: float


def _posed(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def _posed_many(points: np.ndarray, Ts: np.ndarray) -> np.ndarray:
    """(C, N, 3): the points (N, 3) at each of the poses Ts (C, 4, 4)."""
    return np.stack([_posed(points, T) for T in Ts]) if len(Ts) else np.zeros((0, len(points), 3))


def _visible(p: np.ndarray, K: np.ndarray, spacing: float, depth_slack: float) -> np.ndarray:
    """Bool (N,): camera-frame points p (N, 3) not hidden by other points, by a z-buffer on
    image cells two point spacings wide (:func:`fitting.visibility.zbuffer_visible`)."""
    return zbuffer_visible(p, spacing, depth_slack, K)


def _pixels(p: np.ndarray, K: np.ndarray, shape: tuple,
            z: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel columns, rows (rounded) of camera-frame points p (..., 3), and which fall inside an
    image of ``shape`` (H, W); ``z``: the depths to divide by instead of p's own (...)."""
    H, W = shape[:2]
    z = p[..., 2] if z is None else z
    u = np.rint(K[0, 0] * p[..., 0] / z + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * p[..., 1] / z + K[1, 2]).astype(np.int64)
    return u, v, (u >= 0) & (u < W) & (v >= 0) & (v < H)


def pose_score(T_cam_obj: np.ndarray, observed_cam: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
               mask: np.ndarray, model_points: np.ndarray, tau: float = 0.01,
               spacing: Optional[float] = None) -> PoseScore:
    """Score of one pose (see the module docstring). observed_cam (M, 3): the masked depth
    back-projected (camera frame, m); depth_m (H, W) metres (0 = none); mask (H, W) bool;
    ``spacing``: :func:`point_spacing` of the model points (computed when None)."""
    return pose_scores(np.asarray(T_cam_obj, float)[None], observed_cam, depth_m, K, mask, model_points, tau, spacing)[0]


def pose_scores(Ts_cam_obj: np.ndarray, observed_cam: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
                mask: np.ndarray, model_points: np.ndarray, tau: float = 0.01,
                spacing: Optional[float] = None, device: str = "numpy") -> list[PoseScore]:
    """:func:`pose_score` of each of C poses Ts_cam_obj (C, 4, 4), their visibility and pixels
    in one pass of numpy (the same values as C calls); the coverage's nearest visible model
    point by :class:`fitting.nearest.Queries`. ``device``: "numpy" (or "auto"), else a torch device ("cpu",
    "cuda") that :func:`fitting.torch_scores.pose_scores` computes the same scores on."""
    pts = np.asarray(model_points, float)
    spacing = point_spacing(pts) if spacing is None else spacing
    if device not in ("numpy", "auto"):
        from .torch_scores import pose_scores as on_torch
        return [PoseScore(*s) for s in on_torch(Ts_cam_obj, observed_cam, depth_m, K, mask, pts, tau, spacing, device)]
    P = _posed_many(pts, np.asarray(Ts_cam_obj, float).reshape(-1, 4, 4))
    if len(P) == 0:
        return []
    vis = zbuffer_visible_many(P, spacing, 0.5 * tau, K)
    none = PoseScore(0.0, 0.0, 0.0, 0.0)
    if len(observed_cam) == 0:
        return [none] * len(P)
    u, v, inside = _pixels(P, K, depth_m.shape, np.where(vis, P[..., 2], 1.0))   # hidden points: any depth
    inside &= vis
    ui, vi = np.where(inside, u, 0), np.where(inside, v, 0)
    d = np.where(inside, np.asarray(depth_m)[vi, ui].astype(np.float64), 0.0)
    m = inside & np.asarray(mask, bool)[vi, ui]
    valid = inside & (d > 0) & np.isfinite(d)
    dz = P[..., 2] - d
    agree = (valid & m & (np.abs(dz) < tau)).sum(axis=1)
    violate = (valid & (dz < -tau)).sum(axis=1)          # model in front of what the camera sees
    n_seen = np.maximum((valid & (dz < tau)).sum(axis=1), 1)   # not behind an occluder
    out = []
    queries = Queries(observed_cam)
    for c in range(len(P)):
        if not vis[c].any():
            out.append(none)
            continue
        a, b = float(agree[c]) / n_seen[c], float(violate[c]) / n_seen[c]
        cov = float(np.mean(queries.within(P[c][vis[c]], tau)))
        out.append(PoseScore(cov * max(a - b, 0.0), cov, a, b))
    return out


def mask_support(T_cam_obj: np.ndarray, mask: np.ndarray, K: np.ndarray, model_points: np.ndarray,
                 spacing: Optional[float] = None) -> float:
    """The share (0-1) of the model points (P, 3, object frame) facing the camera at T_cam_obj
    (a z-buffer of the model alone: no occluder counted) that project inside ``mask`` (H, W
    bool). Low when the pose puts most of the object outside the region it was fitted to, as
    where a small region of clutter is explained by an object hidden behind something else."""
    pts = np.asarray(model_points, float)
    spacing = point_spacing(pts) if spacing is None else spacing
    p = _posed(pts, T_cam_obj)
    p = p[_visible(p, K, spacing, 0.005)]
    p = p[p[:, 2] > 0]
    if len(p) == 0:
        return 0.0
    u, v, inside = _pixels(p, K, mask.shape)
    return float(np.count_nonzero(mask[v[inside], u[inside]])) / len(p)


_NO_FIT = 0.05        # a pre-selection score at most this: the candidate does not fit at tau


def principal_alignment(observed_cam: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """(4, 4) T_cam_obj that puts the model points' centroid on the observed points' centroid
    and their principal axes on the observed points' (largest on largest; camera frame, m):
    a rotation hypothesis that does not come from the network (its principal-axis flips are
    the others). A box seen face-on shows its two larger extents, so the face's axes are its."""
    obs = np.asarray(observed_cam, float)
    pts = np.asarray(model_points, float)

    def axes(x):                                   # rows: principal axes, largest variance first
        c = x - x.mean(axis=0)
        return np.linalg.eigh(c.T @ c)[1][:, ::-1].T
    A_obs, A_mod = axes(obs), axes(pts)
    R = A_obs.T @ A_mod
    if np.linalg.det(R) < 0:
        R = A_obs.T @ np.diag([1.0, 1.0, -1.0]) @ A_mod
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = obs.mean(axis=0) - R @ pts.mean(axis=0)
    return T


@functools.lru_cache(maxsize=64)
def _flips_of(points: bytes, shape: tuple) -> tuple:
    """:func:`flip_transforms` of the model points given as bytes (float64, ``shape``), read-only:
    one principal-axis analysis per object and process, not five per search."""
    out = tuple(flip_transforms(np.frombuffer(points).reshape(shape)))
    for F in out:
        F.setflags(write=False)
    return out


def _flipped(T_cam_obj: np.ndarray, model_points: np.ndarray) -> list[np.ndarray]:
    """T_cam_obj turned by each of the :func:`flip_transforms`."""
    T = np.asarray(T_cam_obj, float)
    pts = np.ascontiguousarray(model_points, np.float64)
    return [T @ F for F in _flips_of(pts.tobytes(), pts.shape)]


def recentred(T_cam_obj: np.ndarray, observed_cam: np.ndarray, model_points: np.ndarray, K: np.ndarray,
              spacing: float, iterations: int = 3, max_step: float = 0.05) -> np.ndarray:
    """T_cam_obj with its translation moved onto the observed points (camera frame, m): a
    few translation-only steps, each by the median offset of the observed points from their
    nearest visible model point (unbiased by the different densities of pixels and model
    points, which a centroid match is not: it moves a right pose by centimetres); each step at
    most ``max_step`` (m)."""
    return recentred_many(np.asarray(T_cam_obj, float)[None], observed_cam, model_points, K, spacing,
                          iterations, max_step)[0]


def recentred_many(Ts_cam_obj: np.ndarray, observed_cam: np.ndarray, model_points: np.ndarray, K: np.ndarray,
                   spacing: float, iterations: int = 3, max_step: float = 0.05) -> np.ndarray:
    """(C, 4, 4): :func:`recentred` of each of C poses (C, 4, 4), the visibility and the steps of
    all in one pass of numpy per iteration (the same values as C calls)."""
    pts = np.asarray(model_points, float)
    T = np.array(Ts_cam_obj, float).reshape(-1, 4, 4)
    live = list(range(len(T)))
    queries = Queries(observed_cam)
    for _ in range(iterations):
        if not live:
            break
        P = _posed_many(pts, T[live])
        vis = zbuffer_visible_many(P, spacing, 0.005, K)
        moving, offsets = [], []
        for k, c in enumerate(live):
            p = P[k][vis[k]]
            if len(p) == 0:                 # nothing visible: this pose stays where it is
                continue
            j = queries.index(p)
            moving.append(c)
            offsets.append(observed_cam - p[j])
        if not moving:
            break
        steps = _median(np.stack(offsets), axis=1)
        for c, step in zip(moving, steps):
            n = float(np.linalg.norm(step))
            T[c, :3, 3] += step * min(1.0, max_step / n) if n > 0 else 0.0
        live = moving
    return T


def _seen_colours(T_cam_obj: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                  colour_points: np.ndarray, colours: np.ndarray, tau: float, spacing: Optional[float]) -> tuple:
    """(model colours (N, 3), image colours (N, 3)), float, at the model points seen at the pose:
    visible, in the image and the mask, the observed depth within ``tau`` of them."""
    pts = np.asarray(colour_points, float)
    spacing = point_spacing(pts) if spacing is None else spacing
    p = _posed(pts, T_cam_obj)
    vis = _visible(p, K, spacing, 0.5 * tau)
    p, c = p[vis], np.asarray(colours, np.float64)[vis]
    H, W = depth_m.shape
    z = np.maximum(p[:, 2], 1e-6)
    u = np.rint(K[0, 0] * p[:, 0] / z + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * p[:, 1] / z + K[1, 2]).astype(np.int64)
    ok = (p[:, 2] > 1e-3) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    u, v, p, c = u[ok], v[ok], p[ok], c[ok]
    d = depth_m[v, u]
    ok = mask[v, u] & (d > 0) & (np.abs(p[:, 2] - d) < tau)
    return c[ok], np.asarray(rgb, np.float64)[v[ok], u[ok]]


def colour_agreement(T_cam_obj: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                     colour_points: np.ndarray, colours: np.ndarray, tau: float = 0.01,
                     spacing: Optional[float] = None, min_points: int = 30) -> float:
    """Normalised cross-correlation in [-1, 1] between the model's colours and the image at
    the model points seen at the pose (visible, in the mask, depth within ``tau``): each
    colour channel mean-removed, the three pooled, so gain and offset of the camera do not
    matter. colour_points (N, 3) model frame (m) with colours (N, 3) uint8; rgb (H, W, 3)
    uint8. NaN with fewer than ``min_points`` such points or a uniform side."""
    a, b = _seen_colours(T_cam_obj, rgb, depth_m, K, mask, colour_points, colours, tau, spacing)
    if len(a) < min_points:
        return float("nan")
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 1e-9 else float("nan")


def brightness_ratio(T_cam_obj: np.ndarray, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                     colour_points: np.ndarray, colours: np.ndarray, tau: float = 0.01,
                     spacing: Optional[float] = None, min_points: int = 30) -> float:
    """ln(mean image brightness / mean model brightness) at the model points seen at the pose
    (as :func:`colour_agreement`; +5 grey levels on both sides against dark noise): near 0 for
    the object itself under the camera's exposure (within about +-0.7 on the real YCB-Video
    frames), far from it for a pose of a bright model on a dark surface or the reverse. NaN
    with fewer than ``min_points`` such points."""
    a, b = _seen_colours(T_cam_obj, rgb, depth_m, K, mask, colour_points, colours, tau, spacing)
    if len(a) < min_points:
        return float("nan")
    return float(np.log((b.mean() + 5.0) / (a.mean() + 5.0)))


def coloured_points(obj, max_points: int = 2000) -> Optional[tuple]:
    """(points (N, 3) model frame m, colours (N, 3) uint8) from an object's coloured mesh
    vertices (``mesh_vertices`` / ``mesh_colors`` of a catalogue entry), an even subsample of at
    most ``max_points``; None when it has no colours or they are uniform (an untextured mesh)."""
    V, C = getattr(obj, "mesh_vertices", None), getattr(obj, "mesh_colors", None)
    if V is None or C is None or len(V) != len(C) or len(V) < 30:
        return None
    C = np.asarray(C, np.uint8)[:, :3]
    if float(np.std(C.astype(np.float64), axis=0).max()) <= 4.0:
        return None
    idx = np.linspace(0, len(V) - 1, min(len(V), max_points)).astype(np.int64)
    return np.asarray(V, float)[idx], C[idx]


def _colour_choice(T: np.ndarray, s: PoseScore, obs, depth, K, mask, pts_s, spacing, config, rgb, colour_points,
                   colours, refine: Optional[RefineConfig] = None, colour_spacing: Optional[float] = None):
    """Among the principal-axis twins of the kept pose T, the one whose colours match the image
    best, if it beats T's colour agreement by ``colour_min_gain`` and, ICP-refined
    (``refine``), the depth cannot tell it from T (score within ``colour_margin``, widened by
    ``colour_weight`` times the colour gain: a model a little off the real object separates
    depth-alike twins by 0.1-0.2 in score, a clear colour match outweighs that); else T.
    Twins are pre-selected before ICP with a loose margin (``3 * colour_margin``) and at the
    looser ``coarse_tau`` when set: a flip about principal axes that are a few degrees off
    scores lower until ICP aligns it. ``colour_spacing``: :func:`point_spacing` of the colour
    points (computed when None)."""
    cs = point_spacing(colour_points) if colour_spacing is None else colour_spacing
    base = colour_agreement(T, rgb, depth, K, mask, colour_points, colours, config.tau, cs)
    if not np.isfinite(base):
        return T, s, False
    ranked = []
    pre_tau = max(config.coarse_tau, config.tau)       # a twin a few degrees off scores low at tau until ICP
    pre = s.score if pre_tau == config.tau else pose_score(T, obs, depth, K, mask, pts_s, pre_tau, spacing).score
    twins = recentred_many(np.stack(_flipped(T, pts_s)), obs, pts_s, K, spacing)
    for Tk, sk in zip(twins, pose_scores(twins, obs, depth, K, mask, pts_s, pre_tau, spacing, config.scoring_device)):
        if sk.score < pre - 3 * config.colour_margin:
            continue
        ncc = colour_agreement(Tk, rgb, depth, K, mask, colour_points, colours, config.tau, cs)
        if np.isfinite(ncc) and ncc >= base + config.colour_min_gain:
            ranked.append((ncc, Tk))
    for ncc, Tk in sorted(ranked, key=lambda x: -x[0])[:2]:
        if refine is not None:
            r = refine_pose(Tk, obs, pts_s, refine, spacing=spacing)
            Tk = r.T_cam_obj if r.accepted else Tk
        sk = pose_score(Tk, obs, depth, K, mask, pts_s, config.tau, spacing)
        gain = colour_agreement(Tk, rgb, depth, K, mask, colour_points, colours, config.tau, cs) - base
        if gain >= config.colour_min_gain and sk.score >= s.score - config.colour_margin - config.colour_weight * gain:
            return Tk, sk, True
    return T, s, False


@dataclass(frozen=True)
class VerifyResult:
    """T_cam_obj (4, 4) kept; index: which input candidate it came from (-1: a flip of the
    first, or of the best in a later round; -2: the previous frame's pose; -3: the principal-axis
    alignment with the observed points or one of its flips); score of it; n_scored: candidates scored;
    icp_accepted: whether ICP moved it; by_colour: whether the colours turned it into one of
    its depth-alike twins; brightness: :func:`brightness_ratio` of the kept pose (NaN without
    colours)."""
    T_cam_obj: np.ndarray
    index: int
    score: PoseScore
    n_scored: int
    icp_accepted: bool
    by_colour: bool = False
    brightness: float = float("nan")


def verify_pose(candidates: Sequence[np.ndarray], depth_m: np.ndarray, K: np.ndarray, mask: np.ndarray,
                model_points: np.ndarray, config: VerifyConfig = VerifyConfig(),
                refine: Optional[RefineConfig] = None, max_depth: float = 10.0,
                previous: Optional[np.ndarray] = None, rgb: Optional[np.ndarray] = None,
                colour_points: Optional[np.ndarray] = None,
                colours: Optional[np.ndarray] = None, colour_below: float = 0.0) -> Optional[VerifyResult]:
    """The candidate (list of (4, 4) T_cam_obj, the most trusted first) that best explains the
    masked depth, after the flip search and ICP (``refine``; None: no ICP). None when the mask
    holds no depth. ``previous``: the pose kept for this object in the previous frame (camera
    frame); it is a candidate itself (index -2), and candidates within ``config.hold_margin``
    of the best score go to the one nearest to it in rotation, so that near-symmetric objects
    do not flip between twins from frame to frame (``hold_margin`` 0: ``previous`` is ignored). ``rgb`` (H, W, 3) uint8 with ``colour_points`` (N, 3, model frame) and their
    ``colours`` (N, 3) uint8 (a textured mesh's vertices): twins the depth cannot tell apart
    (a box turned end over end) are told apart by their colours (:func:`colour_agreement`),
    unless ``config.colour`` is off; colour decides after the hysteresis of ``previous``. Neither
    the colours nor the brightness are looked at where the kept pose scores below
    ``colour_below`` (a fit so poor that it is dropped whatever its colours)."""
    depth = np.asarray(depth_m, np.float32)
    mask = np.asarray(mask, bool)
    obs = masked_points(depth, K, mask, config.max_observed, max_depth)
    if len(obs) < 3:
        return None
    pts = np.asarray(model_points, float)
    if config.max_model_points and len(pts) > config.max_model_points:
        pts_s = pts[np.linspace(0, len(pts) - 1, config.max_model_points).astype(np.int64)]
    else:
        pts_s = pts
    cands = [(i, np.asarray(T, float)) for i, T in enumerate(candidates)]
    if config.axis_flips:
        cands += [(-1, T) for T in _flipped(cands[0][1], pts)]
    if previous is not None and config.hold_margin > 0:
        cands.append((-2, np.asarray(previous, float)))   # the object moved little since: a candidate too
    spacing = point_spacing(pts_s)
    coarse = config.coarse_tau
    device = config.scoring_device
    final: list = []
    n_scored = 0

    def search(cands: list) -> None:
        """Score the candidates (re-centred), ICP-refine the best ``refine_top`` into ``final``."""
        nonlocal n_scored
        Ts = np.stack([T for _, T in cands])
        if config.recentre:
            Ts = recentred_many(Ts, obs, pts_s, K, spacing)
        scored = [(s, i, T) for s, (i, _), T in zip(pose_scores(Ts, obs, depth, K, mask, pts_s, config.tau, spacing,
                                                                device), cands, Ts)]
        n_scored += len(scored)
        key = [sc[0].score for sc in scored]
        if coarse > config.tau and sum(v > _NO_FIT for v in key) < config.refine_top:
            # too few fit at tau (all a few tens of degrees off): the coarse score ranks the rest
            low = [j for j, v in enumerate(key) if v <= _NO_FIT]
            for j, s in zip(low, pose_scores(Ts[low], obs, depth, K, mask, pts_s, coarse, spacing, device)):
                key[j] = _NO_FIT * s.score
        order = sorted(range(len(scored)), key=lambda j: -key[j])
        for s, i, T in [scored[j] for j in order[:max(1, config.refine_top)]]:
            accepted = False
            if refine is not None:
                r = refine_pose(T, obs, pts_s, refine, spacing=spacing)
                if r.accepted:
                    T, accepted = r.T_cam_obj, True
            if accepted:
                s = pose_score(T, obs, depth, K, mask, pts_s, config.tau, spacing)
            final.append((s, i, T, accepted))

    def best_pose() -> np.ndarray:
        return max(final, key=lambda f: f[0].score)[2]

    search(cands)
    for _ in range(config.rounds - 1):          # about the best pose so far: its twins, now aligned by ICP
        if not config.axis_flips:
            break
        search([(-1, T) for T in _flipped(best_pose(), pts)])
    if max(f[0].score for f in final) < config.principal_below:
        # nothing near the network's rotations fits: the observed points' own principal axes
        # and their flips (then, with rounds > 1, the flips of the best of those)
        T0 = principal_alignment(obs, pts)
        search([(-3, T0)] + [(-3, T) for T in _flipped(T0, pts)])
        if config.rounds > 1 and config.axis_flips and max(final, key=lambda f: f[0].score)[1] == -3:
            search([(-3, T) for T in _flipped(best_pose(), pts)])
    best = max(f[0].score for f in final)
    ref, margin = np.asarray(candidates[0], float)[:3, :3], config.tie_margin
    if previous is not None and config.hold_margin > 0:
        ref, margin = np.asarray(previous, float)[:3, :3], config.hold_margin
    near = [f for f in final if f[0].score >= best - margin]
    s, i, T, accepted = min(near, key=lambda f: rotation_angle(ref.T @ f[2][:3, :3]))
    by_colour = False
    brightness = float("nan")
    if (rgb is not None and colour_points is not None and s.score >= colour_below
            and colours is not None and len(colour_points) >= 30 and float(np.std(colours)) > 4.0):
        colour_points = np.asarray(colour_points, float)
        cs = point_spacing(colour_points)           # once for the twins' colours and the brightness
        if config.colour:
            T, s, by_colour = _colour_choice(T, s, obs, depth, K, mask, pts_s, spacing, config, rgb,
                                             colour_points, colours, refine, cs)
        brightness = brightness_ratio(T, rgb, depth, K, mask, colour_points, colours, config.tau, cs)
    return VerifyResult(T, i, s, n_scored, accepted, by_colour, brightness)
