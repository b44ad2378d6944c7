"""The verification's depth scores of many candidate poses in torch: on a GPU when there is one.

:func:`pose_scores` is :func:`fitting.verify.pose_scores` (the z-buffer visibility of each posed
copy of the model points, their pixels' agreement with the depth image, the coverage of the
observed points by the visible model points) as tensor operations in float64 on ``device``:
the same values as the numpy path up to the last bits of the nearest-neighbour distances (a
squared distance summed in another order), so a pose exactly ``tau`` from its nearest observed
point may count on one path and not the other. Selected by ``estimate.verify.scoring_device``.

Memory: the coverage's distances are computed ``chunk`` poses at a time, (chunk, observed,
model points) float64: 8 poses x 500 x 1000 points = 32 MB.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["pose_scores", "zbuffer_visible_many"]

from .visibility import _MAX_CELLS  # noqa: E402 -- the numpy path's bound on one z-buffer's cells


def _median_rows(z):
    """np.median along dim 1 of a (C, N) tensor: the mean of the two middle values for even N."""
    import torch
    n = z.shape[1]
    s = torch.sort(z, dim=1).values
    k = n // 2
    return s[:, k] if n % 2 else (s[:, k - 1] + s[:, k]) / 2.0


def zbuffer_visible_many(p, spacing: float, depth_slack: float, K: np.ndarray, cell_spacings: float = 2.0):
    """Bool (C, N) tensor: :func:`fitting.visibility.zbuffer_visible_many` of the posed copies
    ``p`` (C, N, 3) float64 tensor (camera frame, m) with camera ``K`` (no neighbour slack)."""
    import torch
    C, N = p.shape[:2]
    z = p[..., 2]
    ok = z > 1e-3
    zs = torch.where(ok, z, torch.ones_like(z))
    counts = ok.sum(dim=1)
    if bool((counts == N).all()):
        zmed = _median_rows(z)
    else:
        zmed = torch.ones(C, dtype=z.dtype, device=z.device)
        for c in torch.nonzero(counts > 0).flatten().tolist():
            zmed[c] = _median_rows(z[c][ok[c]].unsqueeze(0))[0]
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    cell = torch.clamp(cell_spacings * fx * spacing / zmed, min=1.0)[:, None]
    u = torch.floor((fx * p[..., 0] / zs + cx) / cell).to(torch.int64)
    v = torch.floor((fy * p[..., 1] / zs + cy) / cell).to(torch.int64)
    big = torch.iinfo(torch.int64).max
    umin = torch.where(ok, u, torch.full_like(u, big)).min(dim=1, keepdim=True).values
    vmin = torch.where(ok, v, torch.full_like(v, big)).min(dim=1, keepdim=True).values
    umin = torch.where(umin == big, torch.zeros_like(umin), umin)
    vmin = torch.where(vmin == big, torch.zeros_like(vmin), vmin)
    u = torch.where(ok, u - umin, torch.zeros_like(u))
    v = torch.where(ok, v - vmin, torch.zeros_like(v))
    width, height = int(u.max()) + 1, int(v.max()) + 1
    if C > 1 and C * height * width > _MAX_CELLS:        # copies far apart in extent: one at a time
        return torch.cat([zbuffer_visible_many(p[c:c + 1], spacing, depth_slack, K, cell_spacings) for c in range(C)])
    key = (torch.arange(C, device=p.device)[:, None] * height + v) * width + u
    zmin = torch.full((C * height * width,), math.inf, dtype=z.dtype, device=z.device)
    zmin = zmin.scatter_reduce(0, key[ok], z[ok], reduce="amin")
    return (z <= zmin[key] + depth_slack) & ok


def pose_scores(Ts_cam_obj: np.ndarray, observed_cam: np.ndarray, depth_m: np.ndarray, K: np.ndarray,
                mask: np.ndarray, model_points: np.ndarray, tau: float, spacing: float, device: str = "cpu",
                chunk: int = 8) -> list[tuple[float, float, float, float]]:
    """:func:`fitting.verify.pose_scores` of the poses Ts_cam_obj (C, 4, 4) on torch ``device``
    (observed points (M, 3) camera frame m, depth (H, W) m, mask (H, W) bool, model points (N, 3)
    object frame m, ``spacing`` their point spacing): C tuples (score, coverage, agree, violate),
    the fields of :class:`fitting.verify.PoseScore`."""
    import torch
    dev = torch.device(device)
    f64 = torch.float64
    Ts = torch.as_tensor(np.asarray(Ts_cam_obj, float).reshape(-1, 4, 4), dtype=f64, device=dev)
    pts = torch.as_tensor(np.asarray(model_points, float), dtype=f64, device=dev)
    C = Ts.shape[0]
    if C == 0:
        return []
    P = pts @ Ts[:, :3, :3].transpose(1, 2) + Ts[:, None, :3, 3]            # (C, N, 3)
    vis = zbuffer_visible_many(P, spacing, 0.5 * tau, K)
    none = (0.0, 0.0, 0.0, 0.0)
    if len(observed_cam) == 0:
        return [none] * C
    H, W = depth_m.shape[:2]
    zq = torch.where(vis, P[..., 2], torch.ones_like(P[..., 2]))
    u = torch.round(float(K[0, 0]) * P[..., 0] / zq + float(K[0, 2])).to(torch.int64)
    v = torch.round(float(K[1, 1]) * P[..., 1] / zq + float(K[1, 2])).to(torch.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H) & vis
    ui, vi = torch.where(inside, u, torch.zeros_like(u)), torch.where(inside, v, torch.zeros_like(v))
    depth = torch.as_tensor(np.asarray(depth_m), device=dev).to(f64)
    masked = torch.as_tensor(np.asarray(mask, bool), device=dev)
    d = torch.where(inside, depth[vi, ui], torch.zeros_like(P[..., 2]))
    m = inside & masked[vi, ui]
    valid = inside & (d > 0) & torch.isfinite(d)
    dz = P[..., 2] - d
    agree = (valid & m & (dz.abs() < tau)).sum(dim=1)
    violate = (valid & (dz < -tau)).sum(dim=1)
    n_seen = torch.clamp((valid & (dz < tau)).sum(dim=1), min=1)
    obs = torch.as_tensor(np.asarray(observed_cam, float), dtype=f64, device=dev)      # (M, 3)
    covered = torch.zeros(C, dtype=f64, device=dev)
    for c0 in range(0, C, chunk):
        Pc, vc = P[c0:c0 + chunk], vis[c0:c0 + chunk]
        d2 = ((obs[None, :, None, :] - Pc[:, None, :, :]) ** 2).sum(-1)     # (c, M, N)
        d2 = torch.where(vc[:, None, :], d2, torch.full_like(d2, math.inf))
        covered[c0:c0 + chunk] = (d2.min(dim=2).values < tau * tau).to(f64).mean(dim=1)
    any_vis = vis.any(dim=1).tolist()
    a = (agree.to(f64) / n_seen).tolist()
    b = (violate.to(f64) / n_seen).tolist()
    cov = covered.tolist()
    return [(cov[c] * max(a[c] - b[c], 0.0), cov[c], a[c], b[c]) if any_vis[c] else none for c in range(C)]
