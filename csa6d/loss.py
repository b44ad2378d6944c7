"""Point-matching loss of DenseFusion / CSA6D, the refiner loss and pose selection (torch).

Conventions: B samples, N per-point hypotheses, M model points. Model points are in the model
frame (metres); ``target`` are the same points posed with the ground truth, camera frame:
target = model_points @ R_gt^T + t_gt (:func:`pose_points`).

Per hypothesis i: dis_i = mean_j ‖(R_i m_j + t_i) − target_j‖ (plain L2, metres). For a
symmetric sample each predicted point (R_i m_j + t_i) is matched to its nearest target point
instead of target_j (the ADD-S-like matching of the reference). The nearest indices are
found without gradient by chunked ``torch.cdist`` + argmin (memory bounded; the default on
GPU) or by a scipy cKDTree (the default on CPU: O(N·M·log M) instead of O(N·M²), about 5x
faster for N = M = 500); ``nn_method`` picks one, and both give the same matches.
Loss = mean_{b,i} (dis_bi · c_bi − w · log c_bi).
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from .rotations import quat_wxyz_to_matrix

__all__ = ["DEFAULT_CONFIDENCE_WEIGHT", "NN_METHODS", "nearest_indices", "pose_points", "to_pose_frame", "matching_distances",
           "PoseLoss", "pose_loss", "select_best", "refiner_loss", "RefinerStep"]

DEFAULT_CONFIDENCE_WEIGHT = 0.01
_CHUNK_ELEMENTS = 1 << 22   # cdist entries per chunk (16 MB of float32)


def pose_points(model_points: Tensor, R: Tensor, t: Tensor) -> Tensor:
    """(B, M, 3) model points, (B, 3, 3) rotations, (B, 3) translations -> (B, M, 3) R m + t."""
    return model_points @ R.transpose(1, 2) + t.unsqueeze(1)


def to_pose_frame(points: Tensor, quat_wxyz: Tensor, t: Tensor) -> Tensor:
    """Express (B, K, 3) points given in frame a in the frame of the pose (R, t) = T_a_p given
    as (B, 4) quaternion and (B, 3) translation: R^T (p − t)."""
    R = quat_wxyz_to_matrix(quat_wxyz)
    return (points - t.unsqueeze(1)) @ R


NN_METHODS = ("auto", "cdist", "kdtree")


def nearest_indices(queries: Tensor, target: Tensor, method: str = "auto") -> Tensor:
    """Index (K,) of the nearest of the (M, 3) target points for each of the (K, 3) queries,
    without gradient: chunked torch.cdist + argmin (at most ``_CHUNK_ELEMENTS`` distances at
    once) or a scipy cKDTree; "auto" uses the tree for CPU tensors, cdist otherwise."""
    if method not in NN_METHODS:
        raise ValueError(f"nn_method {method!r}: expected one of {', '.join(NN_METHODS)}")
    queries, target = queries.detach(), target.detach()
    if method == "kdtree" or (method == "auto" and queries.device.type == "cpu"):
        from scipy.spatial import cKDTree
        _, idx = cKDTree(target.double().cpu().numpy()).query(queries.double().cpu().numpy(), k=1)
        return torch.as_tensor(idx, dtype=torch.long, device=queries.device)
    centre = target.mean(dim=0)                  # centring improves cdist precision
    tc = target - centre
    rows = max(1, _CHUNK_ELEMENTS // max(1, len(target)))
    with torch.no_grad():
        return torch.cat([torch.cdist(queries[s:s + rows] - centre, tc).argmin(dim=1)
                          for s in range(0, len(queries), rows)])


def _nearest(pred: Tensor, target: Tensor, method: str) -> Tensor:
    """pred (K, M, 3) hypotheses' points, target (M, 3) -> (K, M, 3) nearest target point of
    each predicted point (differentiable with respect to target only through the gather)."""
    k, m, _ = pred.shape
    return target[nearest_indices(pred.reshape(-1, 3), target, method)].reshape(k, m, 3)


def matching_distances(quat_wxyz: Tensor, trans: Tensor, model_points: Tensor, target: Tensor,
                       symmetric: Tensor, nn_method: str = "auto") -> Tensor:
    """Mean point distance (B, N), metres, of each hypothesis.

    quat_wxyz (B, N, 4), trans (B, N, 3) hypotheses of T_cam_obj; model_points (B, M, 3);
    target (B, M, 3); symmetric (B,) bool — nearest-point matching for those samples
    (``nn_method``: see :func:`nearest_indices`).
    """
    b, n, _ = quat_wxyz.shape
    R = quat_wxyz_to_matrix(quat_wxyz)                                    # (B, N, 3, 3)
    pred = model_points.unsqueeze(1) @ R.transpose(2, 3) + trans.unsqueeze(2)     # (B, N, M, 3)
    matched = target.unsqueeze(1).expand_as(pred)
    sym = torch.as_tensor(symmetric, dtype=torch.bool, device=pred.device).reshape(b)
    if bool(sym.any()):
        rows = []
        for i in range(b):
            rows.append(_nearest(pred[i], target[i], nn_method) if sym[i] else matched[i])
        matched = torch.stack(rows)
    return (pred - matched).norm(dim=3).mean(dim=2)


class PoseLoss(NamedTuple):
    loss: Tensor        # scalar
    dis: Tensor         # (B, N) per-hypothesis mean distance, metres
    best: Tensor        # (B,) index of the most confident hypothesis
    best_dis: Tensor    # (B,) its distance (the reference's training / test metric)


def pose_loss(quat_wxyz: Tensor, trans: Tensor, conf: Tensor, model_points: Tensor, target: Tensor,
              symmetric: Tensor, w: float = DEFAULT_CONFIDENCE_WEIGHT, eps: float = 1e-8,
              nn_method: str = "auto") -> PoseLoss:
    """Confidence-weighted point-matching loss: mean over b, i of dis_bi·c_bi − w·log(c_bi).

    conf (B, N) in (0, 1); see :func:`matching_distances` for the other arguments.
    """
    dis = matching_distances(quat_wxyz, trans, model_points, target, symmetric, nn_method)
    loss = (dis * conf - w * torch.log(conf.clamp_min(eps))).mean()
    best = conf.argmax(dim=1)
    rows = torch.arange(len(best), device=best.device)
    return PoseLoss(loss, dis, best, dis[rows, best].detach())


def select_best(quat_wxyz: Tensor, trans: Tensor, conf: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """The most confident hypothesis per sample: quat (B, 4), t (B, 3), conf (B,), index (B,)."""
    best = conf.argmax(dim=1)
    rows = torch.arange(len(best), device=best.device)
    return quat_wxyz[rows, best], trans[rows, best], conf[rows, best], best


class RefinerStep(NamedTuple):
    loss: Tensor          # scalar: mean distance over the batch
    dis: Tensor           # (B,) metres
    points: Tensor        # (B, N, 3) observed points in the frame of the refined estimate
    target: Tensor        # (B, M, 3) target points in the frame of the refined estimate


def refiner_loss(quat_wxyz: Tensor, t: Tensor, model_points: Tensor, target: Tensor, points: Tensor,
                 symmetric: Tensor, nn_method: str = "auto") -> RefinerStep:
    """Loss of one refiner iteration (DenseFusion's Loss_refine).

    quat_wxyz (B, 4), t (B, 3): the refiner's residual T_est_new; ``target`` (B, M, 3) and
    ``points`` (B, N, 3) are in the frame of the current estimate (see :func:`to_pose_frame`).
    Returns the loss and both point sets expressed in the new estimate's frame for the next
    iteration (detached, as in the reference).
    """
    dis = matching_distances(quat_wxyz.unsqueeze(1), t.unsqueeze(1), model_points, target, symmetric,
                             nn_method)[:, 0]
    q, tt = quat_wxyz.detach(), t.detach()
    return RefinerStep(dis.mean(), dis, to_pose_frame(points, q, tt), to_pose_frame(target, q, tt))
