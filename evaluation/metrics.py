"""Per-frame pose accuracy metrics (pure numpy), as defined in docs/field-notes.md.

Argument order everywhere: (estimate, ground truth, model points, ...). A pose is a 4x4
``T_cam_obj`` (metres) or an (R, t) pair; an estimate of ``None`` is a missing estimate and
scores ``inf``. Model points: (M, 3) metres, model frame. Distances are metres; AUC values and
shares are percentages (0–100).

* :func:`add` — ADD (Hinterstoisser et al. 2012): mean distance of corresponding points.
* :func:`adds` — ADD-S: mean over GT-posed points of the distance to the nearest
  estimate-posed point (scipy cKDTree).
* :func:`add_or_adds` — ADD(S): ADD-S for symmetric objects, ADD otherwise; which objects are
  symmetric is explicit (:func:`is_symmetric` with a convention name, a set of names, or a flag).
* :func:`vocap_auc` — the YCB-Video toolbox AUC (PoseCNN, DenseFusion, CSA6D), max 0.1 m;
  :func:`exact_auc` — the exact area; they differ by d_max / (0.1 n) (as fractions).
* :func:`share_below` — share of distances below a threshold (2 cm).
* :func:`projection_error` / :func:`projection_success` — mean 2-D reprojection error, px.
* :func:`linemod_success` — ADD(S) below 0.1 × diameter.
"""
from __future__ import annotations

from typing import Iterable, Optional, Sequence, Union

import numpy as np
from scipy.spatial import cKDTree

from recordings.ycbv import SYMMETRY_CONVENTIONS

__all__ = ["SYMMETRIC_POSECNN", "SYMMETRIC_BOP", "SYMMETRY_CONVENTIONS", "Pose", "as_Rt", "transform",
           "add", "adds", "add_or_adds", "is_symmetric", "vocap_auc", "exact_auc", "share_below",
           "projection_error", "projection_success", "linemod_success", "confusion", "iou_from_confusion"]

Pose = Union[np.ndarray, tuple]

#: Symmetric YCB-Video objects for ADD(S) by convention (recordings.ycbv, the one copy).
SYMMETRIC_POSECNN = SYMMETRY_CONVENTIONS["posecnn"]
SYMMETRIC_BOP = SYMMETRY_CONVENTIONS["bop"]


def as_Rt(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """4x4 T or (R, t) -> (R (3, 3), t (3,)) float64."""
    if isinstance(pose, (tuple, list)) and len(pose) == 2:
        R, t = pose
        return np.asarray(R, np.float64).reshape(3, 3), np.asarray(t, np.float64).reshape(3)
    T = np.asarray(pose, np.float64)
    if T.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"pose must be 4x4, 3x4 or (R, t), got shape {T.shape}")
    return T[:3, :3], T[:3, 3]


def transform(pose: Pose, points: np.ndarray) -> np.ndarray:
    """(M, 3) model points posed by T_cam_obj -> (M, 3) camera-frame points."""
    R, t = as_Rt(pose)
    return np.asarray(points, np.float64) @ R.T + t


def add(estimate: Optional[Pose], gt: Pose, points: np.ndarray) -> float:
    """ADD, metres: mean_x ‖(R x + t) − (R̂ x + t̂)‖; inf for a missing estimate."""
    if estimate is None:
        return float("inf")
    return float(np.linalg.norm(transform(estimate, points) - transform(gt, points), axis=1).mean())


def adds(estimate: Optional[Pose], gt: Pose, points: np.ndarray) -> float:
    """ADD-S, metres: mean over GT-posed points of the distance to the nearest estimate-posed
    point; inf for a missing estimate."""
    if estimate is None:
        return float("inf")
    dist, _ = cKDTree(transform(estimate, points)).query(transform(gt, points), k=1)
    return float(np.mean(dist))


def is_symmetric(name, convention: Union[str, Iterable[str]] = "posecnn") -> bool:
    """Whether object ``name`` counts as symmetric for ADD(S): ``convention`` is "posecnn" /
    "densefusion" (the same set), "bop", an explicit collection of names, or "catalogue"
    (then ``name`` is a :class:`recordings.catalogue.ObjectInfo` and its symmetry decides)."""
    if convention == "catalogue":
        return bool(name.symmetry.symmetric)
    if isinstance(convention, str):
        try:
            names = SYMMETRY_CONVENTIONS[convention]
        except KeyError:
            raise ValueError(f"symmetry convention {convention!r}: expected one of "
                             f"{', '.join(SYMMETRY_CONVENTIONS)} or a set of names") from None
    else:
        names = frozenset(convention)
    return name in names


def add_or_adds(estimate: Optional[Pose], gt: Pose, points: np.ndarray, symmetric: bool) -> float:
    """ADD(S), metres: ADD-S if ``symmetric`` (see :func:`is_symmetric`) else ADD."""
    return adds(estimate, gt, points) if symmetric else add(estimate, gt, points)


def vocap_auc(distances: Sequence[float], max_distance: float = 0.1) -> float:
    """YCB-Video toolbox AUC (VOCap) of per-instance distances, percent.

    Distances > max_distance (and NaN) become inf; sorted; accuracy_i = i / n with n counting
    the inf ones; keep the finite ones; prepend (0, 0), append (max_distance, last accuracy);
    running maximum of the accuracies; sum of Δrecall · accuracy at the right endpoints of the
    steps; divided by max_distance. Returns NaN for no distances.
    """
    d = np.asarray(distances, np.float64).ravel()
    n = d.size
    if n == 0:
        return float("nan")
    d = np.where(np.isnan(d) | (d > max_distance), np.inf, d)
    d = np.sort(d)
    acc = np.arange(1, n + 1, dtype=np.float64) / n
    finite = np.isfinite(d)
    d, acc = d[finite], acc[finite]
    last = acc[-1] if acc.size else 0.0
    rec = np.concatenate([[0.0], d, [max_distance]])
    prec = np.maximum.accumulate(np.concatenate([[0.0], acc, [last]]))
    i = np.flatnonzero(rec[1:] != rec[:-1]) + 1
    return float(np.sum((rec[i] - rec[i - 1]) * prec[i]) / max_distance * 100.0)


def exact_auc(distances: Sequence[float], max_distance: float = 0.1) -> float:
    """Exact area under the accuracy–threshold curve on [0, max_distance], percent:
    100 · mean(max(0, 1 − D / max_distance)), inf / NaN counting 0."""
    d = np.asarray(distances, np.float64).ravel()
    if d.size == 0:
        return float("nan")
    d = np.where(np.isnan(d), np.inf, d)
    return float(np.mean(np.clip(1.0 - d / max_distance, 0.0, None)) * 100.0)


def share_below(distances: Sequence[float], threshold: float = 0.02) -> float:
    """Percentage of distances strictly below ``threshold`` (metres; inf / NaN count as above)."""
    d = np.asarray(distances, np.float64).ravel()
    if d.size == 0:
        return float("nan")
    return float(np.mean(np.nan_to_num(d, nan=np.inf) < threshold) * 100.0)


def projection_error(estimate: Optional[Pose], gt: Pose, points: np.ndarray, K: np.ndarray) -> float:
    """Mean 2-D distance, pixels, between model points projected with the estimate and the
    ground truth through the 3x3 intrinsics K; inf for a missing estimate."""
    if estimate is None:
        return float("inf")
    K = np.asarray(K, np.float64)

    def project(pose):
        p = transform(pose, points) @ K.T
        return p[:, :2] / p[:, 2:3]

    return float(np.linalg.norm(project(estimate) - project(gt), axis=1).mean())


def projection_success(errors: Sequence[float], thresholds: Sequence[float] = (2.0, 5.0, 10.0)) -> dict[float, float]:
    """Percentage of 2-D projection errors below each threshold (pixels): {threshold: percent}."""
    e = np.nan_to_num(np.asarray(errors, np.float64).ravel(), nan=np.inf)
    if e.size == 0:
        return {float(t): float("nan") for t in thresholds}
    return {float(t): float(np.mean(e < t) * 100.0) for t in thresholds}


def linemod_success(distance: float, diameter: float, fraction: float = 0.1) -> bool:
    """LineMod criterion: ADD(S) distance below ``fraction`` × model diameter (both metres)."""
    return bool(distance < fraction * diameter)


# --- segmentation ---------------------------------------------------------------------------------

def confusion(pred: np.ndarray, gt: np.ndarray, n_classes: int) -> np.ndarray:
    """(n_classes, n_classes) int64 counts, rows = ground truth, columns = prediction."""
    idx = gt.astype(np.int64).ravel() * n_classes + pred.astype(np.int64).ravel()
    return np.bincount(idx, minlength=n_classes * n_classes).reshape(n_classes, n_classes)


def iou_from_confusion(cm: np.ndarray) -> np.ndarray:
    """Per-class IoU; NaN for a class without ground-truth pixels (its false positives
    still lower the IoU of the classes they were taken from)."""
    tp = np.diag(cm).astype(np.float64)
    denom = cm.sum(0) + cm.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cm.sum(1) > 0, tp / np.maximum(denom, 1), np.nan)
