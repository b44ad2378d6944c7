"""Temporal-stability metrics over pose trajectories: pure numpy functions.

Trajectories are (N, 4, 4) arrays of ``T_x_obj`` in metres, one per frame; a missing frame is a
pose containing NaN (or masked out with ``valid`` (N,) bool). Stamps are integer nanoseconds
(N,). Argument order everywhere: estimate, ground truth, then extras (model points, symmetries).
Raw estimates, filtered and smoothed trajectories all go through the same functions.

Definitions (field notes; agree with evo's RPE for delta = 1 frame, unit "frames"):

* jitter / relative pose error: ``E_k = (T_gt,k-1^-1 T_gt,k)^-1 (T_est,k-1^-1 T_est,k)``;
  rotation angle of E (degrees, ``arccos((tr R - 1)/2)``, evo's ``angle_deg``), translation norm
  of E (mm, evo's ``trans_part`` in m times 1000). Pairs with a missing pose are skipped.
  Symmetric objects: the minimum over symmetry transforms S of the angle of E with
  ``T_est,k`` replaced by ``T_est,k S`` (the symmetry-minimal relative pose).
* offset-free jitter: the jitter of ``T_est`` against ``T_gt,k D`` with D the estimate's mean
  object-frame offset (``mean_k T_gt,k^-1 T_est,k``: chordal mean rotation, mean translation;
  symmetric objects unwrapped towards the ground truth first). The RPE is taken in the object
  frame, so a pose that is steady but turned by a constant angle scores about that angle x the
  camera's motion per frame; this removes such a constant error and keeps the frame-to-frame
  noise. Not a field-notes metric: reported beside the jitter, never instead of it.
* acceleration error: second difference of model points posed by the estimate minus that of the
  ground truth (mean point distance; m/s^2 with stamps, else m/frame^2); without ground truth,
  the magnitude of the estimate's own second difference.
* high-frequency error: the tangent error ``Log(T_gt,k^-1 T_est,k)`` high-passed above a
  cut-off (FFT), its RMS (deg, mm) and share of the (mean-removed) error energy.
* lag: argmax over integer shifts of the normalised cross-correlation of the (mean-removed)
  translations, parabolic sub-frame refinement; positive = estimate behind ground truth.
* stationarity: spread of ``T_world_obj = T_world_cam T_cam_obj`` about its mean (chordal mean
  rotation), RMS in mm and degrees; needs no ground truth.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from geometry.lie import project_to_so3, rotation_angle_batch, se3_inv, se3_inv_batch, se3_log

from .errors import MetricError

__all__ = ["Stats", "JitterReport", "HighFrequencyReport", "SpreadReport", "valid_mask", "summarize",
           "relative_pose_errors", "jitter", "constant_offset", "offset_free_errors", "unwrap_symmetry", "acceleration_error",
           "acceleration_magnitude", "add_errors", "tangent_errors", "high_frequency_error", "lag_frames",
           "stationarity_spread", "compose"]


@dataclass(frozen=True)
class Stats:
    """Summary of a non-negative error sample: rms, median, p95, mean, max and count n."""
    rms: float
    median: float
    p95: float
    mean: float
    max: float
    n: int


@dataclass(frozen=True)
class JitterReport:
    """Frame-to-frame jitter: rotation (degrees) and translation (mm) statistics."""
    rot_deg: Stats
    trans_mm: Stats


@dataclass(frozen=True)
class HighFrequencyReport:
    """High-passed tangent error: RMS (deg, mm) and share of the mean-removed error energy."""
    rot_rms_deg: float
    trans_rms_mm: float
    rot_share: float
    trans_share: float
    cutoff_hz: float


@dataclass(frozen=True)
class SpreadReport:
    """Spread of a supposedly constant pose: RMS / p95 / max distances to the mean (mm, deg)."""
    trans_rms_mm: float
    trans_p95_mm: float
    trans_max_mm: float
    rot_rms_deg: float
    rot_p95_deg: float
    rot_max_deg: float
    n: int
    T_mean: np.ndarray


def summarize(x: np.ndarray) -> Stats:
    """Stats of a 1-D sample (NaNs dropped); all NaN for an empty sample."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        nan = float("nan")
        return Stats(nan, nan, nan, nan, nan, 0)
    return Stats(float(np.sqrt(np.mean(x * x))), float(np.median(x)), float(np.percentile(x, 95)),
                 float(x.mean()), float(x.max()), int(x.size))


def _check_traj(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise MetricError(f"{what}: expected (N, 4, 4) poses, got shape {T.shape}")
    return T


def valid_mask(T: np.ndarray, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """(N,) bool: poses without NaN/inf, and'ed with ``valid`` if given."""
    T = _check_traj(T, "trajectory")
    m = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    if valid is not None:
        valid = np.asarray(valid, bool)
        if valid.shape != m.shape:
            raise MetricError(f"valid mask has shape {valid.shape}, trajectory has {len(T)} poses")
        m &= valid
    return m


def _pair(T_est, T_gt, valid):
    T_est = _check_traj(T_est, "estimate")
    T_gt = _check_traj(T_gt, "ground truth")
    if len(T_est) != len(T_gt):
        raise MetricError(f"estimate has {len(T_est)} poses, ground truth {len(T_gt)}")
    return T_est, T_gt, valid_mask(T_est, valid) & valid_mask(T_gt)


def _safe(T: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Copy with invalid poses replaced by the identity (so batched algebra stays finite)."""
    T = T.copy()
    T[~m] = np.eye(4)
    return T


def relative_pose_errors(T_est: np.ndarray, T_gt: np.ndarray, symmetries: Optional[np.ndarray] = None,
                         valid: Optional[np.ndarray] = None, delta: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair RPE: rotation angles (M,) in degrees and translation norms (M,) in metres.

    T_est, T_gt: (N, 4, 4). symmetries: (K, 4, 4) T_obj_obj' (identity added if absent).
    Only pairs (k - delta, k) with both poses valid in both trajectories count.
    """
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    if delta < 1:
        raise MetricError(f"delta {delta}: expected >= 1")
    ok = m[:-delta] & m[delta:]
    if not ok.any():
        return np.zeros(0), np.zeros(0)
    i0 = np.nonzero(ok)[0]
    i1 = i0 + delta
    Te, Tg = _safe(T_est, m), _safe(T_gt, m)
    rel_est = np.einsum("nij,njk->nik", se3_inv_batch(Te[i0]), Te[i1])
    rel_gt = np.einsum("nij,njk->nik", se3_inv_batch(Tg[i0]), Tg[i1])
    inv_gt = se3_inv_batch(rel_gt)
    if symmetries is None or len(symmetries) == 0:
        E = np.einsum("nij,njk->nik", inv_gt, rel_est)
        return np.degrees(rotation_angle_batch(E[:, :3, :3])), np.linalg.norm(E[:, :3, 3], axis=1)
    S = np.concatenate([np.eye(4)[None], np.asarray(symmetries, float).reshape(-1, 4, 4)])
    # E_s = rel_gt^-1 rel_est S for every S: (M, K, 4, 4)
    E = np.einsum("nij,njk,skl->nsil", inv_gt, rel_est, S)
    ang = rotation_angle_batch(E[..., :3, :3].reshape(-1, 3, 3)).reshape(len(i0), len(S))
    tr = np.linalg.norm(E[..., :3, 3], axis=-1)
    # symmetry-minimal: smallest rotation angle, ties (continuous symmetries) broken by translation
    score = ang + 1e-6 * tr
    j = np.argmin(score, axis=1)
    r = np.arange(len(i0))
    return np.degrees(ang[r, j]), tr[r, j]


def jitter(T_est: np.ndarray, T_gt: np.ndarray, symmetries: Optional[np.ndarray] = None,
           valid: Optional[np.ndarray] = None) -> JitterReport:
    """Frame-to-frame jitter (RPE, delta 1) summarised: rotation in degrees, translation in mm."""
    rot, tr = relative_pose_errors(T_est, T_gt, symmetries, valid)
    return JitterReport(summarize(rot), summarize(tr * 1000.0))


def constant_offset(T_est: np.ndarray, T_gt: np.ndarray, symmetries: Optional[np.ndarray] = None,
                    valid: Optional[np.ndarray] = None) -> np.ndarray:
    """(4, 4) the estimate's mean object-frame offset D (``T_est,k ~ T_gt,k D``) over the frames
    where both are valid: chordal mean of the rotations of ``T_gt,k^-1 T_est,k``, mean of their
    translations (m); identity without such a frame. ``symmetries``: each estimate is first
    replaced by its equivalent closest to the ground truth."""
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    if not m.any():
        return np.eye(4)
    if symmetries is not None and len(symmetries):
        T_est = unwrap_symmetry(T_est, symmetries, T_gt)
    E = np.einsum("nij,njk->nik", se3_inv_batch(T_gt[m]), T_est[m])
    D = np.eye(4)
    D[:3, :3] = project_to_so3(E[:, :3, :3].sum(axis=0))
    D[:3, 3] = E[:, :3, 3].mean(axis=0)
    return D


def offset_free_errors(T_est: np.ndarray, T_gt: np.ndarray, symmetries: Optional[np.ndarray] = None,
                       valid: Optional[np.ndarray] = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`relative_pose_errors` (degrees, metres) against ``T_gt D``, D the
    :func:`constant_offset`: the jitter left when the estimate's constant error is taken out.
    With ``symmetries`` the estimate is unwrapped towards the ground truth first."""
    T_est, T_gt = _check_traj(T_est, "estimate"), _check_traj(T_gt, "ground truth")
    if symmetries is not None and len(symmetries):
        T_est = unwrap_symmetry(T_est, symmetries, T_gt)      # consistent on both sides of every pair
    D = constant_offset(T_est, T_gt, None, valid)
    return relative_pose_errors(T_est, np.einsum("nij,jk->nik", T_gt, D), symmetries, valid)


def unwrap_symmetry(T_est: np.ndarray, symmetries: np.ndarray, T_ref: Optional[np.ndarray] = None) -> np.ndarray:
    """Replace each pose by its symmetry-equivalent ``T_est,k S`` closest in rotation to a reference.

    T_ref (N, 4, 4): per-frame references (e.g. ground truth); None: the previous valid output
    (sequential unwrapping, removes flips without ground truth). NaN poses stay NaN.
    """
    T_est = _check_traj(T_est, "estimate")
    S = np.concatenate([np.eye(4)[None], np.asarray(symmetries, float).reshape(-1, 4, 4)])
    out = T_est.copy()
    m = valid_mask(T_est)
    prev = None
    for k in np.nonzero(m)[0]:
        ref = T_ref[k] if T_ref is not None else prev
        if ref is None or not np.all(np.isfinite(ref)):
            prev = out[k]
            continue
        C = np.einsum("ij,sjk->sik", T_est[k], S)
        D = np.einsum("ji,sjk->sik", ref[:3, :3], C[:, :3, :3])
        out[k] = C[int(np.argmin(rotation_angle_batch(D)))]
        prev = out[k]
    return out


def _posed(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.einsum("nij,pj->npi", T[:, :3, :3], points) + T[:, None, :3, 3]


def _second_diff(X: np.ndarray, m: np.ndarray, stamps_ns: Optional[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Second differences of X (N, ...) at k with k-1, k, k+1 valid; returns (values, centre indices)."""
    ok = m[:-2] & m[1:-1] & m[2:]
    k = np.nonzero(ok)[0] + 1
    if stamps_ns is None:
        return X[k + 1] - 2 * X[k] + X[k - 1], k
    t = (np.asarray(stamps_ns, np.int64) - int(stamps_ns[0])) * 1e-9
    h1 = (t[k] - t[k - 1]).reshape((-1,) + (1,) * (X.ndim - 1))
    h2 = (t[k + 1] - t[k]).reshape((-1,) + (1,) * (X.ndim - 1))
    if np.any(h1 <= 0) or np.any(h2 <= 0):
        raise MetricError("stamps must increase strictly")
    return 2.0 * ((X[k + 1] - X[k]) / h2 - (X[k] - X[k - 1]) / h1) / (h1 + h2), k


def acceleration_error(T_est: np.ndarray, T_gt: np.ndarray, points: np.ndarray,
                       stamps_ns: Optional[np.ndarray] = None, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-frame acceleration error (M,): mean over model points (P, 3) of
    |d2(T_est x) - d2(T_gt x)|; m/s^2 with stamps (N,) ns, else m/frame^2."""
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    pts = np.asarray(points, float).reshape(-1, 3)
    a_e, _ = _second_diff(_posed(_safe(T_est, m), pts), m, stamps_ns)
    a_g, _ = _second_diff(_posed(_safe(T_gt, m), pts), m, stamps_ns)
    return np.linalg.norm(a_e - a_g, axis=-1).mean(axis=-1)


def acceleration_magnitude(T_est: np.ndarray, points: np.ndarray, stamps_ns: Optional[np.ndarray] = None,
                           valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-frame acceleration (M,) of the posed model points without ground truth (mean |d2 x|)."""
    T_est = _check_traj(T_est, "estimate")
    m = valid_mask(T_est, valid)
    pts = np.asarray(points, float).reshape(-1, 3)
    a, _ = _second_diff(_posed(_safe(T_est, m), pts), m, stamps_ns)
    return np.linalg.norm(a, axis=-1).mean(axis=-1)


def add_errors(T_est: np.ndarray, T_gt: np.ndarray, points: np.ndarray, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-frame ADD (N,) in metres: mean |(R x + t) - (R_gt x + t_gt)|; NaN where a pose is missing."""
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    pts = np.asarray(points, float).reshape(-1, 3)
    d = np.linalg.norm(_posed(_safe(T_est, m), pts) - _posed(_safe(T_gt, m), pts), axis=-1).mean(axis=-1)
    d[~m] = np.nan
    return d


def tangent_errors(T_est: np.ndarray, T_gt: np.ndarray, valid: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-frame tangent error (N, 6) ``Log(T_gt^-1 T_est)`` [rad, m]; NaN rows where missing."""
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    out = np.full((len(T_est), 6), np.nan)
    for k in np.nonzero(m)[0]:
        out[k] = se3_log(se3_inv(T_gt[k]) @ T_est[k])
    return out


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Linear interpolation of NaN rows (N, D); edges held constant."""
    x = x.copy()
    good = np.all(np.isfinite(x), axis=1)
    if good.all() or not good.any():
        return x
    idx = np.arange(len(x))
    for d in range(x.shape[1]):
        x[~good, d] = np.interp(idx[~good], idx[good], x[good, d])
    return x


def _frame_rate(stamps_ns: Optional[np.ndarray], fps: Optional[float], n: int) -> float:
    if stamps_ns is not None:
        s = np.asarray(stamps_ns, np.int64)
        if len(s) != n:
            raise MetricError(f"{len(s)} stamps for {n} poses")
        return 1e9 / float(np.median(np.diff(s)))
    if fps is None:
        raise MetricError("give stamps_ns or fps")
    return float(fps)


def high_frequency_error(T_est: np.ndarray, T_gt: np.ndarray, cutoff_hz: float = 5.0,
                         stamps_ns: Optional[np.ndarray] = None, fps: Optional[float] = None,
                         valid: Optional[np.ndarray] = None) -> HighFrequencyReport:
    """Energy of the tangent error above ``cutoff_hz`` (uniform sampling assumed; missing frames
    linearly interpolated). RMS of the high-passed rotation (deg) and translation (mm) error norms,
    and their share of the mean-removed error energy (0..1)."""
    e = tangent_errors(T_est, T_gt, valid)
    fs = _frame_rate(stamps_ns, fps, len(e))
    good = np.all(np.isfinite(e), axis=1)
    if good.sum() < 4:
        nan = float("nan")
        return HighFrequencyReport(nan, nan, nan, nan, cutoff_hz)
    first, last = np.nonzero(good)[0][[0, -1]]
    e = _fill_gaps(e[first:last + 1])
    e = e - e.mean(axis=0)
    spec = np.fft.rfft(e, axis=0)
    f = np.fft.rfftfreq(len(e), 1.0 / fs)
    hp = np.fft.irfft(np.where((f > cutoff_hz)[:, None], spec, 0), n=len(e), axis=0)
    tot_r, tot_t = np.sum(e[:, :3] ** 2), np.sum(e[:, 3:] ** 2)
    hi_r, hi_t = np.sum(hp[:, :3] ** 2), np.sum(hp[:, 3:] ** 2)
    n = len(e)
    return HighFrequencyReport(math.degrees(math.sqrt(hi_r / n)), 1000.0 * math.sqrt(hi_t / n),
                               hi_r / tot_r if tot_r > 0 else float("nan"),
                               hi_t / tot_t if tot_t > 0 else float("nan"), cutoff_hz)


def lag_frames(T_est: np.ndarray, T_gt: np.ndarray, max_lag: int = 10, subframe: bool = True,
               valid: Optional[np.ndarray] = None) -> float:
    """Lag (frames) of the estimate behind the ground truth from translation cross-correlation.

    For each shift L in [-max_lag, max_lag] the normalised correlation of est[k] with gt[k - L]
    (x, y, z pooled, each mean-removed over the overlap) is computed; the argmax (parabolic
    sub-frame refinement) is the lag. Then once more without the frames whose estimate is a
    gross error, farther from the ground truth shifted by that lag than 5 x the median distance
    and 1 cm (a stretch of a depth-alike twin made the correlation read a delay of 3-10
    frames). NaN when the ground truth barely moves, or when the argmax is the largest shift tried.
    """
    T_est, T_gt, m = _pair(T_est, T_gt, valid)
    pe, pg = T_est[:, :3, 3], T_gt[:, :3, 3]
    if not m.any() or np.std(pg[m], axis=0).max() < 1e-6:
        return float("nan")
    lag = _correlation_lag(pe, pg, m, max_lag, subframe)
    if not math.isfinite(lag):
        return lag
    L, n = int(round(lag)), len(pe)
    k = np.nonzero(m)[0]
    d = np.linalg.norm(pe[k] - pg[np.clip(k - L, 0, n - 1)], axis=1)      # every valid frame gets a distance
    gross = k[d > max(5.0 * float(np.median(d)), 0.01)]
    if not len(gross):
        return lag
    m = m.copy()
    m[gross] = False
    return _correlation_lag(pe, pg, m, max_lag, subframe)


def _correlation_lag(pe: np.ndarray, pg: np.ndarray, m: np.ndarray, max_lag: int, subframe: bool) -> float:
    n = len(pe)
    lags = np.arange(-max_lag, max_lag + 1)
    corr = np.full(len(lags), -np.inf)
    for j, L in enumerate(lags):
        k = np.arange(max(0, L), min(n, n + L))
        ok = m[k] & m[k - L]
        if ok.sum() < 3:
            continue
        a, b = pe[k[ok]], pg[k[ok] - L]
        a = a - a.mean(axis=0)
        b = b - b.mean(axis=0)
        den = math.sqrt(float(np.sum(a * a)) * float(np.sum(b * b)))
        if den < 1e-12:
            continue
        corr[j] = float(np.sum(a * b)) / den
    if not np.isfinite(corr).any():
        return float("nan")
    j = int(np.argmax(corr))
    if j in (0, len(lags) - 1):
        return float("nan")
    lag = float(lags[j])
    if subframe and np.isfinite(corr[j - 1]) and np.isfinite(corr[j + 1]):
        c0, c1, c2 = corr[j - 1], corr[j], corr[j + 1]
        den = c0 - 2 * c1 + c2
        if den < 0:
            lag += 0.5 * (c0 - c2) / den
    return lag


def compose(T_world_cam: np.ndarray, T_cam_obj: np.ndarray) -> np.ndarray:
    """T_world_obj (N, 4, 4) = T_world_cam (N, 4, 4) @ T_cam_obj (N, 4, 4) (NaN propagates)."""
    return np.einsum("nij,njk->nik", _check_traj(T_world_cam, "T_world_cam"), _check_traj(T_cam_obj, "T_cam_obj"))


def stationarity_spread(T_world_obj: np.ndarray, symmetries: Optional[np.ndarray] = None,
                        valid: Optional[np.ndarray] = None) -> SpreadReport:
    """Spread of world-frame poses (N, 4, 4) of a static object about their mean (no ground truth).

    Mean: translation average and chordal L2 mean rotation (SVD projection of the mean matrix).
    With symmetries the trajectory is first unwrapped to the symmetric equivalent closest to the
    previous pose. Build ``T_world_obj`` with :func:`compose` from ``T_world_cam`` and ``T_cam_obj``.
    """
    T = _check_traj(T_world_obj, "T_world_obj")
    m = valid_mask(T, valid)
    if symmetries is not None and len(symmetries):
        T = unwrap_symmetry(np.where(m[:, None, None], T, np.nan), symmetries)
    T = T[m]
    if len(T) == 0:
        nan = float("nan")
        return SpreadReport(nan, nan, nan, nan, nan, nan, 0, np.full((4, 4), np.nan))
    t_mean = T[:, :3, 3].mean(axis=0)
    R_mean = project_to_so3(T[:, :3, :3].mean(axis=0))
    dt = np.linalg.norm(T[:, :3, 3] - t_mean, axis=1) * 1000.0
    dr = np.degrees(rotation_angle_batch(np.einsum("ji,njk->nik", R_mean, T[:, :3, :3])))
    T_mean = np.eye(4)
    T_mean[:3, :3], T_mean[:3, 3] = R_mean, t_mean
    return SpreadReport(float(np.sqrt(np.mean(dt ** 2))), float(np.percentile(dt, 95)), float(dt.max()),
                        float(np.sqrt(np.mean(dr ** 2))), float(np.percentile(dr, 95)), float(dr.max()),
                        len(T), T_mean)
