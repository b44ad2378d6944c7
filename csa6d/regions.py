"""Object regions from depth, classified by the segmentation network and by size (numpy, cv2).

A network trained on renders labels real pixels poorly: on the real YCB-Video frames it marks
half of the table and the floor as objects. Geometry does that part better, so the network's
per-pixel labels are replaced by whole regions:

1. :func:`support_plane`: the dominant plane of the depth (the table), by RANSAC;
2. foreground: pixels standing ``min_height_m`` .. ``max_height_m`` above it;
3. :func:`depth_regions`: the foreground split into connected regions at depth discontinuities
   (a jump of more than ``jump_m`` or ``jump_rel`` x depth between neighbours) and at concave
   creases (:func:`concave_edges`: two objects touching at one depth);
4. :func:`classify_regions`: each region gets the object whose mean network probability over
   the region, times a size prior (:func:`size_prior`: the region's extents against the
   model's) and a height prior (:func:`height_prior`: the region's top above the support
   against the heights the model has resting on it in its stable poses,
   :func:`resting_heights`), is highest, or stays background when no object scores ``min_score``;
   ``allowed``: only the objects known to be in the scene (as BOP's task of localising known
   instances).

Without a plane (fewer than ``min_plane_fraction`` of the depth points on one), the
network's per-pixel labels are kept. Camera frame, metres throughout.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from pydantic import Field

from configuration import Section

from .errors import ConfigError

__all__ = ["RegionConfig", "support_plane", "concave_edges", "depth_regions", "extents", "size_prior", "height_prior", "classify_regions", "scores_size", "concave_stride",
           "model_extents", "resting_heights", "model_resting_heights", "region_labels", "region_grid", "full_labels",
           "restricted_argmax"]


class RegionConfig(Section, path="segment.regions", error=ConfigError):
    """Settings of the region segmentation (``segment.regions`` of the pipeline config)."""
    enabled: bool = True
    plane_inlier_m: float = Field(0.01, gt=0)        # RANSAC inlier distance to the support plane
    plane_iterations: int = Field(200, ge=1)
    min_plane_fraction: float = Field(0.15, ge=0, le=1)   # fewer depth points on the plane: no plane, per-pixel labels
    min_height_m: float = Field(0.012, gt=0)         # foreground: at least this high above the plane ...
    max_height_m: float = Field(0.5, gt=0)           # ... and at most this (> min_height_m)
    jump_m: float = Field(0.015, gt=0)               # depth discontinuity between neighbouring pixels: > max(jump_m, jump_rel * z)
    jump_rel: float = 0.03
    min_fraction: float = Field(0.001, ge=0, lt=1)   # regions smaller than this fraction of the image (and 20 px) are dropped
    min_score: float = 0.02                          # a region whose best object scores less stays background
    height_tol_m: float = Field(0.005, gt=0)         # a region's top may stand this much above a resting height of the model ...
    height_low: float = Field(0.7, gt=0, le=1)       # ... or down to this fraction of it (top hidden, depth holes)
    seed: int = 0                                    # RANSAC sampling (deterministic)
    split_concave: bool = True                       # regions are also split at concave creases of the depth (two objects touching), and touching parts of one object join before the assignment
    concave_deg: float = Field(45.0, gt=0, lt=180)   # ... where the surface normals 4 px apart turn by more than this (degrees)
    concave_min_px: int = Field(15, ge=0)            # ... along creases at least this long (pixels; shorter ones are noise)
    concave_stride: int = Field(0, ge=0)             # ... found on every N-th pixel of the regions' grid, carried back to every pixel (0: one per 320 px of its width, 2 at 640x480)
    join_apart: bool = True                          # regions of one object join also when apart (parts seen around an occluder)
    alternatives: int = Field(2, ge=0)               # per region the next objects by score, for the estimate stage to try when the first does not fit (0 = none)
    sample: int = Field(2, ge=1)                     # the regions' scores (mean probabilities, extents, tops) from every N-th pixel of their rows and columns
    stride: int = Field(1, ge=1)                     # regions found on every stride-th pixel of rows and columns (pixel lengths above are full-resolution pixels), the labels then carried back to every pixel

    def __post_init__(self):
        self.check("max_height_m", self.max_height_m > self.min_height_m,
                   f"a number > min_height_m ({self.min_height_m})")


def _backproject(depth_m: np.ndarray, K: np.ndarray, stride: int = 1) -> np.ndarray:
    """(H/stride, W/stride, 3) camera-frame points (m) of the depth image; 0 depth gives (0, 0, 0)."""
    from geometry.camera import pixel_points
    H, W = np.shape(depth_m)
    rows, cols = np.mgrid[0:H:stride, 0:W:stride]
    return pixel_points(depth_m, K, rows.ravel(), cols.ravel()).reshape(rows.shape + (3,))


PLANE_SCORED = 5000      # support_plane: the RANSAC hypotheses are scored on about this many points


def support_plane(depth_m: np.ndarray, K: np.ndarray, config: RegionConfig = RegionConfig(),
                  stride: int = 4) -> Optional[tuple[np.ndarray, float]]:
    """The dominant plane of the depth: (unit normal n pointing towards the camera, offset c) with
    n·x + c = height of x above the plane (m, camera frame); None when fewer than
    ``min_plane_fraction`` of the (stride-subsampled) depth points lie on it. The hypotheses are
    counted on about ``PLANE_SCORED`` of those points, the best refitted to all its inliers."""
    pts = _backproject(np.nan_to_num(np.asarray(depth_m, np.float64)), np.asarray(K, float), stride).reshape(-1, 3)
    pts = pts[pts[:, 2] > 0.05]
    if len(pts) < 50:
        return None
    rng = np.random.default_rng(config.seed)
    tri = pts[rng.integers(0, len(pts), size=(config.plane_iterations, 3))]      # (I, 3 points, 3)
    A = tri[:, 0]
    N = np.cross(tri[:, 1] - A, tri[:, 2] - A)
    s = np.linalg.norm(N, axis=1)
    ok = s >= 1e-12                                       # not three points on a line
    N[ok] /= s[ok, None]
    counts = np.full(len(tri), -1)
    few = pts[::max(1, len(pts) // PLANE_SCORED)]        # the hypotheses scored on an even subsample
    chunk = max(1, 250_000 // len(few))                 # hypotheses scored together (memory bounded)
    for i in range(0, len(tri), chunk):
        j = np.flatnonzero(ok[i:i + chunk]) + i
        if len(j):      # |(x - a) . n| for every point and hypothesis, as one matrix product
            dist = np.abs(few @ N[j].T - np.einsum("ij,ij->i", A[j], N[j]))
            counts[j] = (dist < config.plane_inlier_m).sum(axis=0)
    best = int(np.argmax(counts))                         # the first of the most inliers
    if counts[best] <= 0 or counts[best] < config.min_plane_fraction * len(few):
        return None
    nrm, a = N[best], A[best]
    inl = pts[np.abs((pts - a) @ nrm) < config.plane_inlier_m]
    c = inl.mean(axis=0)
    nrm = np.linalg.svd(inl - c, full_matrices=False)[2][2]         # least-squares refit
    if nrm @ c > 0:                                                  # towards the camera (at the origin)
        nrm = -nrm
    return nrm, float(-nrm @ c)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W): the dot products of two (3, H, W) vector images."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _normals(points: np.ndarray, step: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Unit surface normals (3, H, W) of organised points (3, H, W, camera frame, channels
    first), from central differences ``step`` pixels apart, turned towards the camera; and where
    they are defined (H, W)."""
    dx = np.zeros_like(points)
    dy = np.zeros_like(points)
    dx[:, :, step:-step] = points[:, :, 2 * step:] - points[:, :, :-2 * step]
    dy[:, step:-step] = points[:, 2 * step:] - points[:, :-2 * step]
    n = np.empty_like(points)                      # dx x dy, as np.cross computes it
    n[0] = dx[1] * dy[2] - dx[2] * dy[1]
    n[1] = dx[2] * dy[0] - dx[0] * dy[2]
    n[2] = dx[0] * dy[1] - dx[1] * dy[0]
    norm = np.sqrt(_dot(n, n))
    n /= np.maximum(norm, 1e-12)
    n[:, _dot(n, points) > 0] *= -1
    return n, (norm > 0) & (points[2] > 0)


def concave_edges(depth_m: np.ndarray, K: np.ndarray, min_deg: float = 45.0, gap_px: int = 4,
                  max_gap_m: float = 0.03, step: int = 3, min_length: int = 15, median_px: int = 5) -> np.ndarray:
    """(H, W) bool: pixels on a concave crease of the depth (H, W, m) surface -- where two
    objects touch, or an object meets what it stands against. Pixels ``gap_px`` apart (along rows
    and columns, at most ``max_gap_m`` apart in space) are on one when their normals turn by more
    than ``min_deg`` and towards each other: (n1 - n2) . (x1 - x2) < 0 (locally convex
    connectivity, as LCCP; a box's own edges are convex and stay joined). Normals come from
    central differences ``step`` px apart of the depth, median-filtered (``median_px``) first; creases
    whose bounding box spans fewer than ``min_length`` px are dropped (sensor noise makes short
    creases of its own). The points are held channels first (float32): less time than (H, W, 3) float64."""
    import cv2
    d = np.nan_to_num(np.asarray(depth_m, np.float32))
    if median_px > 1:
        d = cv2.medianBlur(d, int(median_px) | 1)
    H, W = d.shape
    P = np.ascontiguousarray(np.moveaxis(_backproject(d, K), -1, 0), np.float32)     # (3, H, W)
    n, ok = _normals(P, step)
    g = int(gap_px)
    out = np.zeros((H, W), bool)
    cos_min = np.cos(np.radians(min_deg))
    for a, b in (((slice(None), slice(0, W - g)), (slice(None), slice(g, W))),
                 ((slice(0, H - g), slice(None)), (slice(g, H), slice(None)))):
        A, B = (slice(None),) + a, (slice(None),) + b
        v3 = P[A] - P[B]
        dn = n[A] - n[B]
        crease = (ok[a] & ok[b] & (_dot(n[A], n[B]) < cos_min) & (_dot(dn, v3) < 0) & (_dot(v3, v3) < max_gap_m ** 2))
        out[a] |= crease
        out[b] |= crease
    if min_length:
        k, lab, stats, _ = cv2.connectedComponentsWithStats(out.astype(np.uint8), connectivity=8)
        long = np.zeros(k, bool)
        long[1:] = np.maximum(stats[1:, cv2.CC_STAT_WIDTH], stats[1:, cv2.CC_STAT_HEIGHT]) >= min_length
        out = long[lab]
    return out


def depth_regions(depth_m: np.ndarray, foreground: np.ndarray, config: RegionConfig = RegionConfig(),
                  K: Optional[np.ndarray] = None, px_scale: float = 1.0) -> tuple[np.ndarray, int]:
    """Connected regions of the foreground (H, W bool) split at depth discontinuities (and, with
    the intrinsics ``K`` and ``config.split_concave``, at :func:`concave_edges`): ((H, W) int32
    region ids, 0 = none; number of regions). Regions under ``min_fraction`` are dropped;
    foreground pixels on the discontinuities join the nearest region (within 2.5 % of the image
    width). ``px_scale``: the image's pixels per full-resolution pixel (0.5 for every second
    pixel): the creases' pixel lengths and the 20-pixel floor are scaled by it."""
    import cv2
    d = np.nan_to_num(np.asarray(depth_m, np.float32))
    thr = np.maximum(config.jump_m, config.jump_rel * d)
    edge = np.zeros(d.shape, bool)
    H, W = d.shape
    dx = np.abs(np.diff(d, axis=1)) > thr[:, 1:]
    dy = np.abs(np.diff(d, axis=0)) > thr[1:, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    m = cv2.morphologyEx((foreground & ~edge).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=4)
    keep = np.zeros(n, np.int32)
    min_px = max(max(2, int(round(20 * px_scale ** 2))), int(config.min_fraction * H * W))
    big = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_px]
    keep[big] = np.arange(1, len(big) + 1)
    out = keep[lab]
    if big:
        miss = foreground & (out == 0)
        if miss.any():
            nearest, dist = _nearest_label(out)
            fill = miss & (dist < max(2.0, 0.025 * W))
            out[fill] = nearest[fill]
    if K is not None and config.split_concave and big:
        cs = concave_stride(W, config)                # the creases on every cs-th pixel, carried back to every pixel
        scale = px_scale / cs
        px = lambda n: max(1, int(round(n * scale)))      # noqa: E731  (full-resolution pixels -> these)
        dc, Kc = region_grid(d, np.asarray(K, float), cs)
        crease = concave_edges(dc, Kc, config.concave_deg, gap_px=px(4), step=px(3),
                               min_length=px(config.concave_min_px) if config.concave_min_px else 0,
                               median_px=5 if scale >= 1 else 3)
        if cs > 1:
            crease = cv2.resize(crease.astype(np.uint8), (crease.shape[1] * cs, crease.shape[0] * cs),
                                interpolation=cv2.INTER_NEAREST)[:H, :W] > 0
        return _split_concave(out, len(big), crease, min_px)
    return out, len(big)


def concave_stride(width: int, config: RegionConfig = RegionConfig()) -> int:
    """The pixel step :func:`depth_regions` finds the concave creases at, for regions ``width``
    pixels wide: ``config.concave_stride``, or with 0 one step per 320 pixels (at least 1): the
    creases of a 640-pixel frame at half resolution (a quarter of the time, the same splits),
    those of a 320-pixel frame at its own (at half of that, small objects' creases are lost)."""
    return int(config.concave_stride) or max(1, int(width) // 320)


def _nearest_label(labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel of an (H, W) int label image (0 = none; at least one labelled pixel): the label
    of the nearest labelled pixel and the distance to it (px, L2)."""
    import cv2
    dist, idx = cv2.distanceTransformWithLabels((labels == 0).astype(np.uint8), cv2.DIST_L2, 5,
                                                labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(labels)
    lut = np.zeros(int(idx.max()) + 1, labels.dtype)
    lut[idx[ys, xs]] = labels[ys, xs]
    return lut[idx], dist


def _split_concave(regions: np.ndarray, n: int, crease: np.ndarray, min_px: int) -> tuple[np.ndarray, int]:
    """Each region cut along the ``crease`` pixels (H, W bool) into its parts of at least
    ``min_px`` pixels; the rest of the region (the crease, smaller bits) joins its nearest part.
    A region is never joined to another: a cut that leaves bits does not hand them to a
    neighbour."""
    import cv2
    from scipy.ndimage import find_objects
    cut = cv2.dilate(crease.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    out = np.zeros_like(regions)
    k = 0
    for j, box in enumerate(find_objects(regions, n), start=1):
        if box is None:
            continue
        m = regions[box] == j
        c, lab, stats, _ = cv2.connectedComponentsWithStats((m & ~cut[box]).astype(np.uint8), connectivity=4)
        parts = [i for i in range(1, c) if stats[i, cv2.CC_STAT_AREA] >= min_px]
        sub = out[box]
        if len(parts) < 2:
            k += 1
            sub[m] = k
            continue
        ids = np.zeros(c, out.dtype)
        ids[parts] = np.arange(k + 1, k + 1 + len(parts))
        k += len(parts)
        part_of = ids[lab]
        rest = m & (part_of == 0)
        if rest.any():                           # the crease and the bits: the nearest part of this region
            part_of[rest] = _nearest_label(part_of)[0][rest]
        sub[m] = part_of[m]
    return out, k


def extents(points: np.ndarray, percentile: float = 2.0) -> np.ndarray:
    """(3,) extents (m) of a point set along its principal axes, largest first, each the
    ``percentile`` .. 100 - ``percentile`` range (robust to stray depth)."""
    p = np.asarray(points, float)
    if len(p) < 4:
        return np.zeros(3)
    c = p - np.median(p, axis=0)
    axes = np.linalg.svd(c[:: max(1, len(c) // 5000)], full_matrices=False)[2]
    q = c @ axes.T
    lo, hi = np.percentile(q, [percentile, 100 - percentile], axis=0)     # one partition for both
    e = hi - lo
    return np.sort(e)[::-1]


def size_prior(observed: np.ndarray, model_extents: np.ndarray, over_m: float = 0.015,
               under: float = 0.5) -> np.ndarray:
    """(N,) in (0, 1]: how well a region of ``observed`` extents (3,) fits each of N models of
    ``model_extents`` (N, 3), both largest first. A region larger than a model in its two
    largest extents (beyond 10 % + 5 mm) cannot be it (Gaussian fall-off of ``over_m``); one
    much smaller may be the model occluded, so that costs less (exp(-shortfall / ``under``) of
    the largest extent's fraction)."""
    e = np.asarray(observed, float)
    M = np.asarray(model_extents, float)
    over = np.maximum(0.0, e[None, :2] - 1.1 * M[:, :2] - 0.005).sum(axis=1)
    short = np.maximum(0.0, M[:, 0] - e[0]) / np.maximum(M[:, 0], 1e-6)
    return np.exp(-(over / over_m) ** 2) * np.exp(-short / under)


def height_prior(top_m: float, model_extents: np.ndarray, tol_m: float = 0.01,
                 resting: Optional[Sequence[np.ndarray]] = None, low: float = 0.7) -> np.ndarray:
    """(N,) in (0, 1]: how well a region whose top stands ``top_m`` above the support fits each
    of N models resting on it. With ``resting`` (per model the (k,) heights, m, of its stable
    poses, :func:`resting_heights`): the top may be up to ``tol_m`` above one of them or down
    to ``low`` x it (top hidden or without depth); exponential fall-off of ``tol_m`` outside
    the nearest. Without: a model cannot stand lower than 0.8 x its smallest extent nor
    higher than its largest (+ ``tol_m``). A model without resting heights scores 1e-3."""
    M = np.asarray(model_extents, float)
    if resting is None:
        low_m = np.maximum(0.0, 0.8 * M[:, 2] - top_m)
        high = np.maximum(0.0, top_m - M[:, 0] - tol_m)
        return np.exp(-(low_m + high) / tol_m)
    out = np.full(len(resting), 1e-3)
    for k, h in enumerate(resting):
        h = np.asarray(h, float)
        if h.size:
            pen = np.maximum(0.0, top_m - h - tol_m) + np.maximum(0.0, low * h - top_m)
            out[k] = np.exp(-pen.min() / tol_m)
    return out


def classify_regions(prob: np.ndarray, regions: np.ndarray, n_regions: int, points: np.ndarray,
                     model_extents: np.ndarray, allowed: Optional[Sequence[int]] = None,
                     min_score: float = 0.02, heights: Optional[np.ndarray] = None,
                     resting: Optional[Sequence[np.ndarray]] = None,
                     config: RegionConfig = RegionConfig(), alternatives: Optional[dict] = None,
                     sample: int = 1) -> np.ndarray:
    """(H, W) uint8 class per pixel (0 background, k: object k - 1 of the network) for the
    regions. Each region scores every object: mean probability x :func:`size_prior` (x
    :func:`height_prior` of its top with ``heights`` (H, W), m above the support, against the
    models' ``resting`` heights where given; tolerances from ``config``). Objects are
    assigned once, best score first; a region whose best object went to another region joins
    it when the two touch (or, with ``config.join_apart``, also when they do not: the parts of an
    object seen on both sides of an occluder) and together still fit the object's size (one
    object split by a depth edge, as a mug's rim and body), else takes its next object. prob (C, H, W) class probabilities (0 = background); points
    (H, W, 3) camera frame; model_extents (C - 1, 3); ``allowed``: class ids that may be given
    (None: all); the probabilities are then renormalised over them and the background. With an
    ``alternatives`` dict, it is filled with, per class given (1-based), the next classes of its
    first region by score (at most ``config.alternatives``, at least ``min_score``, none given to
    another region): what that region may be when the first class fits no pose. ``sample``: the
    scores from every ``sample``-th pixel of the rows and columns of ``regions``, ``points`` and
    ``heights`` (``prob`` at their size or already sampled), the classes given to every pixel of
    the regions (a region's means and percentiles hardly change; a quarter of the time at 2)."""
    full = regions
    s = max(1, int(sample))
    if s > 1:
        regions, points = regions[::s, ::s], points[::s, ::s]
        heights = None if heights is None else heights[::s, ::s]
    if prob.shape[1:] != regions.shape:
        if prob.shape[1:] != full.shape:
            raise ValueError(f"classify_regions: probabilities of {prob.shape[1:]} for regions {full.shape} "
                             f"(at it or, sample {s}, at {regions.shape} expected)")
        prob = prob[:, ::s, ::s]
    C = prob.shape[0]
    gate = np.ones(C - 1)
    if allowed is not None:
        gate[:] = 0.0
        gate[[k - 1 for k in allowed if 1 <= k < C]] = 1.0
    from scipy.ndimage import find_objects      # not at the top: pipeline.config imports this module
    if config.split_concave:
        join, n_regions = _join_parts(prob, regions, n_regions, points, model_extents, gate, px=max(1, round(3 / s)))
        if join is not None:
            regions, full = join[regions], join[full]
    S = np.zeros((n_regions + 1, C - 1))
    for j, box in enumerate(find_objects(regions, n_regions), start=1):
        if box is None:                          # no pixel of region j
            box = (slice(0, 0), slice(0, 0))
        m = regions[box] == j                    # the region within its bounding box: the same pixels in
        q = prob[(slice(1, None),) + box][:, m].astype(np.float32)       # the same order, fewer to look at
        if allowed is not None:                 # conditioned on the known objects (and background)
            q = q * gate[:, None]
            q = q / np.maximum(q.sum(axis=0) + prob[(0,) + box][m], 1e-6)
        s = q.mean(axis=1) * size_prior(extents(points[box][m]), model_extents) * gate
        if heights is not None:
            s = s * height_prior(float(np.percentile(heights[box][m], 98)), model_extents, config.height_tol_m
                                 if resting is not None else 0.01, resting, config.height_low)
        S[j] = s
    owner: dict = {}
    cls = np.zeros(n_regions + 1, np.uint8)      # region -> class given (0: none)
    pairs = sorted(((S[j, k], j, k) for j in range(1, n_regions + 1) for k in range(C - 1) if S[j, k] >= min_score),
                   reverse=True)
    done: set = set()
    for s, j, k in pairs:
        if j in done:
            continue
        if k not in owner:
            owner[k] = [j]
        elif k == int(np.argmax(S[j])):
            own = np.isin(regions, owner[k])
            if not (config.join_apart or _touch(own, regions == j, max(1, round(3 / s)))):
                continue
            alone = size_prior(extents(points[own]), model_extents[k:k + 1])[0]
            joined = size_prior(extents(points[own | (regions == j)]), model_extents[k:k + 1])[0]
            if joined < 0.8 * alone:            # together too large for the object: two objects
                continue
            owner[k].append(j)
        else:
            continue
        done.add(j)
        cls[j] = k + 1
    if alternatives is not None:
        given = set(owner)
        for k, js in owner.items():
            order = [int(c) for c in np.argsort(-S[js[0]], kind="stable")
                     if c != k and c not in given and S[js[0], c] >= min_score]
            alternatives[k + 1] = [c + 1 for c in order[:config.alternatives]]
    return cls[full]


def _join_parts(prob: np.ndarray, regions: np.ndarray, n: int, points: np.ndarray, model_extents: np.ndarray,
                gate: np.ndarray, px: int = 3) -> tuple[Optional[np.ndarray], int]:
    """Touching regions that the network's mean probabilities give the same object join when
    together they fit its size at least as well as the larger alone: the parts of one object
    that a depth edge or a concave crease cut apart (a mug's rim and its body). Run before the
    objects are assigned, so that a part alone, small enough to fit a smaller object better,
    does not take that object first. Returns the relabelling of the regions to 1..n' (a lookup
    table; None when nothing joined) and n'. ``px``: how near two regions touch (pixels)."""
    from scipy.ndimage import find_objects
    if n < 2:
        return None, n
    best = np.zeros(n + 1, int)
    for j, box in enumerate(find_objects(regions, n), start=1):
        if box is None:
            best[j] = -1
            continue
        m = regions[box] == j
        best[j] = int(np.argmax(prob[(slice(1, None),) + box][:, m].mean(axis=1) * gate))
    parent = list(range(n + 1))

    def root(j):
        while parent[j] != j:
            j = parent[j]
        return j
    for a in range(1, n + 1):
        for b in range(a + 1, n + 1):
            k = best[a]
            if k < 0 or best[b] != k or root(a) == root(b):
                continue
            ma, mb = np.isin(regions, [j for j in range(1, n + 1) if root(j) == root(a)]), regions == b
            if not _touch(ma, mb, px):
                continue
            ext = model_extents[k:k + 1]
            alone = max(size_prior(extents(points[ma]), ext)[0], size_prior(extents(points[mb]), ext)[0])
            if size_prior(extents(points[ma | mb]), ext)[0] >= alone:
                parent[root(b)] = root(a)
    roots = sorted({root(j) for j in range(1, n + 1)})
    if len(roots) == n:
        return None, n
    lut = np.zeros(n + 1, regions.dtype)
    for j in range(1, n + 1):
        lut[j] = roots.index(root(j)) + 1
    return lut, len(roots)


def _touch(a: np.ndarray, b: np.ndarray, px: int = 3) -> bool:
    """Whether the (H, W) bool masks ``a`` and ``b`` come within ``px`` pixels of each other."""
    import cv2
    return bool((cv2.dilate(a.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)) > 0)[b].any())


def model_extents(names, catalogue) -> np.ndarray:
    """(len(names), 3) principal extents (m, largest first) of the named objects' evaluation
    points in ``catalogue`` (zeros for a name it lacks: such a class is never given)."""
    return np.stack([extents(np.asarray(catalogue.by_name(n).points, float), 0.0) if n in catalogue
                     else np.zeros(3) for n in names])


def resting_heights(points: np.ndarray, min_probability: float = 0.02, n_hull: int = 300,
                    seed: int = 0) -> np.ndarray:
    """(k,) heights (m) of a model's points above the support in the stable resting poses of
    their convex hull (trimesh's quasi-static stable poses with at least ``min_probability``, all
    of them when none has; the hull of ``n_hull`` of the points, for speed: ~0.1 s per model)."""
    import trimesh
    p = np.asarray(points, float)
    if len(p) < 4:
        return np.zeros(0)
    sub = p[np.random.default_rng(seed).choice(len(p), min(len(p), n_hull), replace=False)]
    try:
        T, prob = trimesh.poses.compute_stable_poses(trimesh.convex.convex_hull(sub), n_samples=1)
    except Exception:                           # a degenerate hull (flat, collinear points)
        return np.array([float(extents(p, 0.0)[2])])
    keep = np.asarray(prob) >= min_probability
    if not keep.any():                          # many rests, none likely (a near-sphere): all of them
        keep[:] = True
    return np.array([np.ptp(p @ Ti[2, :3]) for Ti, k in zip(T, keep) if k])


_RESTING_DEFAULTS = resting_heights.__defaults__     # part of the cache key: new defaults, new heights


def cache_dir() -> Optional[str]:
    """Where computed model data is kept between runs: ``CSA6D_CACHE_DIR``, else
    ``$XDG_CACHE_HOME/csa6d`` or ``~/.cache/csa6d``; None when ``CSA6D_CACHE_DIR`` is empty (no cache)."""
    import os
    env = os.environ.get("CSA6D_CACHE_DIR")
    if env is not None:
        return env or None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "csa6d")


def _cached_resting_heights(points: np.ndarray, folder: Optional[str], salt: str) -> np.ndarray:
    """:func:`resting_heights` of ``points``, kept in ``folder`` under the hash of the points and
    ``salt`` (the trimesh version and resting_heights' defaults). The segment stage's start: 1.6 s
    for the 21 YCB-Video objects, trimesh's import included, against 5 ms read back. A folder that
    cannot be written or a file that cannot be read means computing them again, never an error."""
    import hashlib
    import os
    p = np.ascontiguousarray(points, np.float64)
    key = hashlib.sha256(p.tobytes() + repr((p.shape, salt)).encode()).hexdigest()[:32]
    path = os.path.join(folder, f"resting-heights-{key}.npy")
    try:
        h = np.load(path, allow_pickle=False)
        if h.ndim == 1 and h.dtype == np.float64:
            return h
    except (OSError, ValueError):
        pass
    h = resting_heights(p)
    try:
        os.makedirs(folder, exist_ok=True)
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(h, np.float64), allow_pickle=False)
        os.replace(tmp, path)
    except OSError:
        pass
    return h


def model_resting_heights(names, catalogue, folder: Optional[str] = "default") -> list:
    """Per named object of ``catalogue`` its :func:`resting_heights` (empty for a name it lacks),
    cached in ``folder`` (``"default"``: :func:`cache_dir`; None: not cached)."""
    folder = cache_dir() if folder == "default" else folder
    if folder is not None:
        try:
            from importlib.metadata import version
            salt = f"trimesh {version('trimesh')} {_RESTING_DEFAULTS}"
        except Exception:       # noqa: BLE001 -- trimesh not installed as a distribution: no cache key
            folder = None
    out = []
    for n in names:
        if n not in catalogue:
            out.append(np.zeros(0))
            continue
        pts = np.asarray(catalogue.by_name(n).points, float)
        out.append(resting_heights(pts) if folder is None else _cached_resting_heights(pts, folder, salt))
    return out


def restricted_argmax(prob: np.ndarray, allowed: Optional[Sequence[int]] = None) -> np.ndarray:
    """(H, W) uint8: per pixel the most probable of background and the ``allowed`` classes
    (None: all) of the (C, H, W) class scores."""
    keep = np.arange(prob.shape[0]) if allowed is None else np.array([0] + [int(k) for k in allowed])
    return keep[np.argmax(np.asarray(prob)[keep], axis=0)].astype(np.uint8)


def region_labels(prob: np.ndarray, depth_m: np.ndarray, K: np.ndarray, model_extents: np.ndarray,
                  allowed: Optional[Sequence[int]] = None, config: RegionConfig = RegionConfig(),
                  resting: Optional[Sequence[np.ndarray]] = None, alternatives: Optional[dict] = None) -> np.ndarray:
    """The whole method (module docstring): (C, h, w) class probabilities of the segmentation
    network and (H, W) depth (m, 0 = none) -> (H, W) uint8 labels (0 background, k = class k);
    ``resting``: the classes' :func:`model_resting_heights` (the height prior's better form).
    Regions are found on every ``config.stride``-th pixel (:func:`region_grid`) and scored on
    every ``config.sample``-th pixel of that grid (:func:`scores_size`): ``prob`` is at the
    depth's size, the grid's or the scores' (the cheapest for the network's softmax); the labels
    are carried back to every pixel by :func:`full_labels`. Without a support plane: the
    per-pixel argmax (restricted to ``allowed``), at the resolution ``prob`` has."""
    prob = np.asarray(prob)
    d_full = np.nan_to_num(np.asarray(depth_m, np.float32))
    K_full = np.asarray(K, float)
    s = int(config.stride)
    d, K = region_grid(d_full, K_full, s)
    coarse = scores_size(d_full.shape, config)
    if prob.shape[1:] not in (d.shape, d_full.shape, coarse):
        raise ValueError(f"region_labels: probabilities of {prob.shape[1:]} for depth {d_full.shape} "
                         f"(at it, at the regions' grid {d.shape} or at the scores' {coarse} expected)")
    plane = support_plane(d, K, config)
    if plane is None:
        if prob.shape[1:] == d_full.shape:
            return restricted_argmax(prob, allowed)
        step = s if prob.shape[1:] == d.shape else s * int(config.sample)
        return full_labels(restricted_argmax(prob, allowed), d_full, step, keep_all=True)
    if prob.shape[1:] == d_full.shape and s > 1:
        prob = prob[:, ::s, ::s]
    pts = _backproject(d, K)
    h = pts @ plane[0] + plane[1]
    fg = (d > 0) & (h > config.min_height_m) & (h < config.max_height_m)
    regions, n = depth_regions(d, fg, config, K, px_scale=1.0 / s)
    labels = classify_regions(prob, regions, n, pts, model_extents, allowed, config.min_score, h, resting, config,
                              alternatives, sample=config.sample)
    return full_labels(labels, d_full, s, K_full, plane, config)


def scores_size(shape: tuple, config: RegionConfig = RegionConfig()) -> tuple[int, int]:
    """(h, w): the size of the grid the regions are scored on (:func:`classify_regions`'
    ``sample``) for a depth image of ``shape`` (H, W): every ``stride * sample``-th pixel, from
    pixel (0, 0) -- what the segmentation network's probabilities need to be computed at."""
    step = int(config.stride) * int(config.sample)
    return -(-int(shape[0]) // step), -(-int(shape[1]) // step)


def region_grid(depth_m: np.ndarray, K: np.ndarray, stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The depth (H, W, m) on every ``stride``-th pixel of its rows and columns, from pixel (0, 0),
    and the intrinsics of that grid (3x3: fx, fy, cx, cy divided by ``stride``; grid pixel (i, j)
    is pixel (stride i, stride j))."""
    if stride == 1:
        return depth_m, K
    S = np.diag([1.0 / stride, 1.0 / stride, 1.0])
    return np.ascontiguousarray(depth_m[::stride, ::stride]), S @ K


def full_labels(labels: np.ndarray, depth_m: np.ndarray, stride: int, K: Optional[np.ndarray] = None,
                plane: Optional[tuple] = None, config: RegionConfig = RegionConfig(),
                keep_all: bool = False) -> np.ndarray:
    """(H, W) uint8 labels from those of :func:`region_grid` (every ``stride``-th pixel): each
    pixel takes its grid pixel's label (the one up and left), kept only where its own depth is
    there, no depth discontinuity (``jump_m``, ``jump_rel``) apart from the grid pixel's and, with
    the support ``plane`` (and ``K``), where it stands ``min_height_m`` .. ``max_height_m`` above
    it: the objects' outlines at full resolution. ``keep_all``: every pixel keeps its grid pixel's
    label."""
    if stride == 1:
        return labels
    import cv2
    H, W = depth_m.shape
    out = cv2.resize(labels, (labels.shape[1] * stride, labels.shape[0] * stride),
                     interpolation=cv2.INTER_NEAREST)[:H, :W]
    rows, cols = np.nonzero(out)
    if not len(rows) or keep_all:
        return out
    z = depth_m[rows, cols]
    zg = depth_m[rows - rows % stride, cols - cols % stride]
    drop = (z <= 0) | (np.abs(z - zg) > np.maximum(config.jump_m, config.jump_rel * zg))
    if plane is not None and K is not None:
        from geometry.camera import pixel_points
        h = pixel_points(depth_m, K, rows, cols) @ plane[0] + plane[1]
        drop |= (h <= config.min_height_m) | (h >= config.max_height_m)
    out[rows[drop], cols[drop]] = 0
    return out
