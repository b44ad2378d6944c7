"""Object regions from depth (csa6d.regions): support plane, depth regions, classification."""
import numpy as np
import pytest

from csa6d.regions import (RegionConfig, classify_regions, depth_regions, extents, full_labels, height_prior,
                           region_grid, region_labels, size_prior, support_plane)

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
H, W = 240, 320


def _ray(u, v):
    return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)


def table_scene(boxes=((0.1, 0.0, (0.04, 0.04), 0.12), (-0.1, 0.0, (0.08, 0.025), 0.04))):
    """A table (plane through (0, 0.1, 0.8) tilted 30 deg towards the camera) with boxes
    standing on it, by default box A 8 x 8 cm wide, 12 cm high, and box B 16 x 5 cm, 4 cm high:
    ``boxes`` = (offset along x, offset along the table, half sizes, height), metres. Returns
    the depth (m), the class per pixel (k = the k-th box) and the plane (n, c)."""
    a = np.deg2rad(30.0)
    n = np.array([0.0, -np.cos(a), -np.sin(a)])          # table normal, towards the camera
    p0 = np.array([0.0, 0.1, 0.8])
    v, u = np.mgrid[0:H, 0:W].astype(float)
    r = _ray(u, v)
    t = (p0 @ n) / (r @ n)
    depth = np.where(t > 0, t, 0.0) * 1.0
    label = np.zeros((H, W), np.uint8)
    # boxes: axis-aligned in the table frame (e1 along x, e2 along the table, n up)
    e1 = np.array([1.0, 0, 0])
    e2 = np.cross(n, e1)
    for k, (x, y, half, height) in enumerate(boxes, start=1):
        centre = p0 + x * e1 + y * e2
        # ray-box intersection (slabs) in the table frame
        B = np.stack([e1, e2, n])
        o = -(B @ centre)                                   # camera origin in the box frame
        dirs = r @ B.T
        lo = np.array([-half[0], -half[1], 0.0]) - o
        hi = np.array([half[0], half[1], height]) - o
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = lo / dirs, hi / dirs
        tn = np.nanmax(np.minimum(t1, t2), axis=-1)
        tf = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tn < tf) & (tn > 0)
        closer = hit & ((depth == 0) | (tn * r[..., 2] < depth))
        depth[closer] = (tn * r[..., 2])[closer]
        label[closer] = k
    return depth.astype(np.float32), label, (n, float(-n @ p0))


MODELS = np.array([[0.12, 0.08, 0.08],      # class 1: tall box A (largest first)
                   [0.16, 0.05, 0.04],      # class 2: flat box B
                   [0.40, 0.30, 0.20]])     # class 3: something big


def test_support_plane_and_depth_regions_find_the_boxes():
    depth, label, (n, c) = table_scene()
    plane = support_plane(depth, K)
    assert plane is not None
    assert abs(plane[0] @ n) > 0.999 and plane[1] == pytest.approx(c, abs=0.003)
    assert support_plane(np.zeros((H, W), np.float32), K) is None
    from csa6d.regions import _backproject
    h = _backproject(depth, K) @ plane[0] + plane[1]
    fg = (depth > 0) & (h > 0.012) & (h < 0.5)
    regions, k = depth_regions(depth, fg, RegionConfig())
    assert k == 2
    for cls in (1, 2):
        ids = np.bincount(regions[label == cls], minlength=3)
        j = int(np.argmax(ids[1:])) + 1
        iou = np.sum((regions == j) & (label == cls)) / np.sum((regions == j) | (label == cls))
        assert iou > 0.8, (cls, iou)


def test_support_plane_keeps_the_first_hypothesis_with_the_most_inliers():
    """The RANSAC scores all its hypotheses at once; the plane is the one a loop over them,
    keeping the first with the most inliers, would pick (the same samples from the seed): on
    the table scene with stray depth, and on a scene without a dominant plane."""
    from csa6d.regions import _backproject
    depth, _, _ = table_scene()
    rng = np.random.default_rng(5)
    noisy = depth + rng.normal(0, 0.004, depth.shape).astype(np.float32) * (depth > 0)   # each sample a plane of its own
    stray = rng.random(depth.shape) < 0.2
    noisy[stray] = rng.uniform(0.3, 1.5, stray.sum())
    blob = rng.uniform(0.4, 1.6, (H, W)).astype(np.float32)        # no plane holds a fifth of it
    cfg = RegionConfig()
    for d in (noisy, blob):
        pts = _backproject(d.astype(np.float64), K, 4).reshape(-1, 3)
        pts = pts[pts[:, 2] > 0.05]
        r = np.random.default_rng(cfg.seed)
        best, best_n = None, 0
        for a, b, c in pts[r.integers(0, len(pts), size=(cfg.plane_iterations, 3))]:
            nrm = np.cross(b - a, c - a)
            if np.linalg.norm(nrm) < 1e-12:
                continue
            nrm = nrm / np.linalg.norm(nrm)
            k = int((np.abs((pts - a) @ nrm) < cfg.plane_inlier_m).sum())
            best, best_n = ((nrm, a), k) if k > best_n else (best, best_n)
        got = support_plane(d, K, cfg)
        if best_n < cfg.min_plane_fraction * len(pts):
            assert got is None and d is blob
            continue
        nrm, a = best
        inl = pts[np.abs((pts - a) @ nrm) < cfg.plane_inlier_m]
        ref = np.linalg.svd(inl - inl.mean(axis=0), full_matrices=False)[2][2]
        assert d is noisy and got is not None and abs(got[0] @ ref) > 1 - 1e-9
        assert got[1] == pytest.approx(abs(ref @ inl.mean(axis=0)), abs=1e-9)


def test_size_and_height_priors_rule_out_what_cannot_fit():
    tall = np.array([0.12, 0.085, 0.0])            # a box face seen: 12 x 8.5 cm
    p = size_prior(tall, MODELS)
    assert p[0] > 0.8 and p[1] < 0.05              # B is 3 cm too narrow for it
    assert p[2] < p[0]                             # the big object could be it occluded, less likely
    h = height_prior(0.155, MODELS)
    assert h[1] > 0.9 and h[0] < 0.1               # B on its end is 16 cm high, A never above 13 cm
    assert height_prior(0.02, MODELS)[2] < 1e-3    # a 2 cm high top is no 20 cm thick object
    assert np.allclose(extents(np.random.default_rng(0).uniform([-0.1, -0.03, -0.01], [0.1, 0.03, 0.01],
                                                                (5000, 3)), 0.0), [0.2, 0.06, 0.02], atol=0.003)


def test_region_labels_classify_by_network_and_size_with_known_objects():
    depth, label, _ = table_scene()
    C = 4
    # a confused network: every pixel says "class 1" most, background and the others a little
    prob = np.full((C, H, W), 0.1, np.float32)
    prob[1] = 0.6
    cfg = RegionConfig()
    pred = region_labels(prob, depth, K, MODELS, None, cfg)
    # the tall box gets class 1; the flat box cannot be class 1 (too low, too long), so class 2
    for cls in (1, 2):
        assert np.mean(pred[label == cls] == cls) > 0.8, cls
    assert np.mean(pred[label == 0] == 0) > 0.99       # the table stays background
    only2 = region_labels(prob, depth, K, MODELS, [2], cfg)
    assert set(np.unique(only2)) <= {0, 2} and np.mean(only2[label == 2] == 2) > 0.8
    # each object once: two regions claiming the same class, the better one keeps it
    regions = np.zeros((H, W), np.int32)
    regions[10:50, 10:50] = 1
    regions[100:140, 200:240] = 2
    pts = np.zeros((H, W, 3))
    pts[..., 2] = 1.0
    pts[..., 0], pts[..., 1] = np.meshgrid(np.arange(W) * 0.003, np.arange(H) * 0.003)   # 3 mm per pixel
    p2 = np.zeros((C, H, W), np.float32)
    p2[1, 10:50, 10:50], p2[2, 10:50, 10:50] = 0.9, 0.1
    p2[1, 100:140, 200:240], p2[2, 100:140, 200:240] = 0.6, 0.4
    ext = np.array([[0.13, 0.13, 0.1], [0.13, 0.13, 0.1], [0.13, 0.13, 0.1]])
    out = classify_regions(p2, regions, 2, pts, ext)
    assert out[20, 20] == 1 and out[120, 220] == 2


def test_regions_on_a_coarser_grid_give_the_same_objects_with_full_resolution_outlines():
    depth, label, _ = table_scene()
    d2, K2 = region_grid(depth, K, 2)
    assert d2.shape == (H // 2, W // 2) and d2[3, 5] == depth[6, 10]
    assert np.allclose(K2, [[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
    prob = np.full((4, H, W), 0.1, np.float32)
    prob[1] = 0.6
    full = region_labels(prob, depth, K, MODELS, None, RegionConfig())
    every = region_labels(prob, depth, K, MODELS, None, RegionConfig(sample=1))      # scored on every pixel
    assert np.array_equal(full, every) and set(np.unique(full)) == {0, 1, 2}
    assert np.array_equal(region_labels(prob[:, ::2, ::2], depth, K, MODELS, None, RegionConfig()), full)
    for p in (prob, prob[:, ::2, ::2], prob[:, ::4, ::4]):     # at the frame's size, the grid's, the scores'
        half = region_labels(p, depth, K, MODELS, None, RegionConfig(stride=2))
        assert half.shape == (H, W)
        for cls in (1, 2):
            assert np.count_nonzero((half == cls) & (full == cls)) / np.count_nonzero((half == cls) | (full == cls)) > 0.9
        assert np.mean(half[label == 0] == 0) > 0.99
    with pytest.raises(ValueError, match=r"regions' grid \(120, 160\) or at the scores' \(60, 80\)"):
        region_labels(prob[:, ::3, ::3], depth, K, MODELS, None, RegionConfig(stride=2))
    # carried back: a grid pixel's label to its 2x2 block, but not across a depth jump or onto the table
    grid = np.zeros((H // 2, W // 2), np.uint8)
    grid[label[::2, ::2] == 1] = 1
    back = full_labels(grid, depth, 2, K, support_plane(depth, K), RegionConfig())
    inside = label == 1
    assert np.mean(back[inside] == 1) > 0.85 and np.all(back[~inside] == 0)     # (its foot, under min_height_m, left out)
    assert np.count_nonzero(full_labels(grid, depth, 2).astype(bool) & ~inside) < 10   # without the plane: depth jumps only
    repeated = np.repeat(np.repeat(grid, 2, 0), 2, 1)
    assert np.count_nonzero((repeated == 1) & ~inside) > 20      # what a plain repeat spills onto the table
    assert np.array_equal(full_labels(grid, depth, 2, keep_all=True), np.repeat(np.repeat(grid, 2, 0), 2, 1))


def test_without_a_plane_the_network_labels_stay():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 3.0, (H, W)).astype(np.float32)       # no plane in it
    prob = rng.random((3, H, W)).astype(np.float32)
    pred = region_labels(prob, depth, K, MODELS[:2], None, RegionConfig())
    assert np.array_equal(pred, prob.argmax(0))
    pred = region_labels(prob, depth, K, MODELS[:2], [2], RegionConfig())
    assert set(np.unique(pred)) <= {0, 2}


def test_region_config_is_checked_at_load():
    from pipeline.config import load_config
    from pipeline.errors import ConfigError
    cfg = load_config(overrides=["segment.regions.jump_m=0.02", 'segment.objects=["a"]'])
    assert cfg.segment.regions.jump_m == 0.02 and cfg.segment.objects == ("a",)
    with pytest.raises(ConfigError, match="segment.regions"):
        load_config(overrides=["segment.regions.max_height_m=0.001"])
    with pytest.raises(ConfigError, match="segment.regions.plane_inliers"):
        load_config(overrides=["segment.regions.plane_inliers=3"])


def test_resting_heights_and_the_height_prior_against_them():
    from csa6d.regions import resting_heights
    rng = np.random.default_rng(0)
    half = np.array([0.06, 0.04, 0.02])
    box = rng.uniform(-half, half, (3000, 3))                # points on a 12 x 8 x 4 cm box's surface
    axis = rng.integers(0, 3, 3000)
    box[np.arange(3000), axis] = rng.choice([-1.0, 1.0], 3000) * half[axis]
    h = np.sort(resting_heights(box))
    assert h.min() == pytest.approx(0.04, abs=0.004) and h.max() == pytest.approx(0.12, abs=0.006)
    assert {round(x, 2) for x in h} <= {0.04, 0.08, 0.12}
    # a can (upright 14 cm, on its side 10.2 cm) against a mug (8.1 upright, 9.3 on its side, 11.2 on the
    # handle), as the real master chef can of ycbv-sample 0001 that the network called a mug: its top 13 cm up
    resting = [np.array([0.102, 0.140]), np.array([0.081, 0.093, 0.112])]
    ext = np.array([[0.14, 0.102, 0.102], [0.117, 0.093, 0.081]])
    can_top = height_prior(0.13, ext, 0.005, resting)
    assert can_top[0] > 0.99 and can_top[1] < 0.1            # 1.3 cm above the mug's highest rest: exp(-2.6)
    assert height_prior(0.13, ext)[1] > 0.5                  # the extents alone let a 11.7 cm mug stand 13 cm tall
    low_top = height_prior(0.06, ext, 0.005, resting)        # 6 cm: 0.74 x an upright mug; below 0.7 x the lying can
    assert low_top[1] > 0.99 and low_top[0] < 0.15
    assert height_prior(0.10, ext, 0.005, [np.zeros(0), resting[1]])[0] == pytest.approx(1e-3)


def test_the_models_resting_heights_are_read_back_from_the_cache(tmp_path, monkeypatch):
    import csa6d.regions as regions
    from recordings.catalogue import Catalogue, ObjectInfo
    rng = np.random.default_rng(1)
    half = np.array([0.05, 0.03, 0.02])
    box = rng.uniform(-half, half, (800, 3))
    axis = rng.integers(0, 3, 800)
    box[np.arange(800), axis] = rng.choice([-1.0, 1.0], 800) * half[axis]
    cat = Catalogue([ObjectInfo(name="box", index=1, points=box, diameter=0.12)])
    fresh = regions.model_resting_heights(["box", "absent"], cat, None)
    monkeypatch.setenv("CSA6D_CACHE_DIR", str(tmp_path / "cache"))
    first = regions.model_resting_heights(["box", "absent"], cat)
    assert np.array_equal(first[0], fresh[0]) and len(first[1]) == 0
    assert len(list((tmp_path / "cache").glob("resting-heights-*.npy"))) == 1

    def not_again(*a, **k):
        raise AssertionError("computed again")
    with monkeypatch.context() as m:
        m.setattr(regions, "resting_heights", not_again)
        assert np.array_equal(regions.model_resting_heights(["box"], cat)[0], fresh[0])
    next((tmp_path / "cache").glob("*.npy")).write_bytes(b"not an array")      # damaged: computed again
    assert np.array_equal(regions.model_resting_heights(["box"], cat)[0], fresh[0])
    (tmp_path / "blocked").write_text("a file where the folder would be")      # not writable: computed, no error
    monkeypatch.setenv("CSA6D_CACHE_DIR", str(tmp_path / "blocked"))
    assert np.array_equal(regions.model_resting_heights(["box"], cat)[0], fresh[0])
    monkeypatch.setenv("CSA6D_CACHE_DIR", "")
    assert regions.cache_dir() is None


def test_a_shape_without_a_likely_rest_keeps_all_its_rests():
    from csa6d.regions import resting_heights
    rng = np.random.default_rng(2)
    ball = rng.normal(size=(2000, 3))
    ball = 0.04 * ball / np.linalg.norm(ball, axis=1, keepdims=True)     # an 8 cm sphere: many rests, each unlikely
    h = resting_heights(ball, min_probability=0.05)          # its rests reach 0.025 at most
    assert len(h) > 100 and np.allclose(h, 0.08, atol=0.004)


def test_parts_of_one_object_apart_join_only_with_join_apart_and_only_while_they_fit_it():
    """An object seen on both sides of an occluder: two regions apart that both say class 1 and
    together fit its size are one object with ``join_apart``; without it the second takes its
    next class. A third region too far away for one object never joins."""
    C = 3
    regions = np.zeros((H, W), np.int32)
    regions[10:30, 10:30] = 1            # 6 x 6 cm at 3 mm per pixel
    regions[10:30, 45:65] = 2            # 4.5 cm further along: together 16.5 x 6 cm
    regions[150:170, 250:270] = 3        # half a metre away
    pts = np.zeros((H, W, 3))
    pts[..., 2] = 1.0
    pts[..., 0], pts[..., 1] = np.meshgrid(np.arange(W) * 0.003, np.arange(H) * 0.003)
    prob = np.zeros((C, H, W), np.float32)
    prob[1][regions > 0], prob[2][regions > 0] = 0.9, 0.1
    ext = np.array([[0.18, 0.07, 0.05], [0.07, 0.07, 0.05]])
    apart = classify_regions(prob, regions, 3, pts, ext, config=RegionConfig(join_apart=False))
    joined = classify_regions(prob, regions, 3, pts, ext, config=RegionConfig(join_apart=True))
    assert {apart[20, 20], apart[20, 55]} == {1, 2}          # one part each
    assert joined[20, 20] == 1 and joined[20, 55] == 1
    assert joined[160, 260] != 1 and apart[160, 260] != 1


def test_each_region_lists_its_next_objects_not_given_elsewhere():
    """classify_regions(alternatives=...): per class given, the next classes of its region by
    score (at least min_score), without those another region got."""
    C = 4
    regions = np.zeros((H, W), np.int32)
    regions[10:50, 10:50] = 1
    regions[100:140, 200:240] = 2
    pts = np.zeros((H, W, 3))
    pts[..., 2] = 1.0
    pts[..., 0], pts[..., 1] = np.meshgrid(np.arange(W) * 0.003, np.arange(H) * 0.003)
    prob = np.zeros((C, H, W), np.float32)
    prob[1, 10:50, 10:50], prob[2, 10:50, 10:50], prob[3, 10:50, 10:50] = 0.5, 0.2, 0.3
    prob[2, 100:140, 200:240] = 0.9
    ext = np.full((3, 3), 0.13)
    alts: dict = {}
    out = classify_regions(prob, regions, 2, pts, ext, config=RegionConfig(alternatives=2), alternatives=alts)
    assert out[20, 20] == 1 and out[120, 220] == 2
    assert alts == {1: [3], 2: []}          # class 2 went to the other region; nothing else scores there
    one: dict = {}
    classify_regions(prob, regions, 2, pts, ext, config=RegionConfig(alternatives=0), alternatives=one)
    assert one == {1: [], 2: []}


def _foreground(depth, K=K):
    from csa6d.regions import _backproject
    plane = support_plane(depth, K)
    h = _backproject(depth, K) @ plane[0] + plane[1]
    return (depth > 0) & (h > 0.012) & (h < 0.5)


def test_touching_objects_split_at_their_concave_crease_and_a_box_stays_whole():
    """A low box standing against a tall one: no depth jump between them (the low box's top meets
    the tall one's front), one region by depth alone; the concave crease between them splits it
    into the two boxes, while each box's own (convex) edges keep it whole."""
    from csa6d.regions import concave_edges
    depth, label, _ = table_scene(((0.0, 0.0, (0.06, 0.03), 0.12), (0.0, -0.06, (0.04, 0.03), 0.05)))
    fg = _foreground(depth)
    merged, k = depth_regions(depth, fg, RegionConfig())             # no K: depth edges only
    assert k == 1
    regions, k = depth_regions(depth, fg, RegionConfig(), K)
    assert k == 2
    for cls in (1, 2):
        j = int(np.argmax(np.bincount(regions[label == cls], minlength=3)[1:])) + 1
        iou = np.sum((regions == j) & (label == cls)) / np.sum((regions == j) | (label == cls))
        assert iou > 0.75, (cls, iou)
    crease = concave_edges(depth, K, 45.0, min_length=15)
    assert crease[label == 1].any() and crease[label == 2].any()
    alone, _, _ = table_scene(((0.0, 0.0, (0.06, 0.03), 0.12),))     # one box: convex edges only
    assert depth_regions(alone, _foreground(alone), RegionConfig(), K)[1] == 1
    assert RegionConfig(split_concave=False) and depth_regions(depth, fg, RegionConfig(split_concave=False), K)[1] == 1
    # the same scene at 640x480: its creases found on every second pixel (concave_stride 0: auto), the same split
    import cv2
    from csa6d.regions import concave_stride
    big = cv2.resize(depth.astype(np.float32), (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
    big_label = cv2.resize(label, (2 * W, 2 * H), interpolation=cv2.INTER_NEAREST)
    K2 = np.diag([2.0, 2.0, 1.0]) @ K
    assert concave_stride(2 * W) == 2 and concave_stride(W) == 1 and concave_stride(W, RegionConfig(concave_stride=3)) == 3
    regions2, k = depth_regions(big, _foreground(big, K2), RegionConfig(), K2)
    assert k == 2
    for cls in (1, 2):
        j = int(np.argmax(np.bincount(regions2[big_label == cls], minlength=3)[1:])) + 1
        assert np.sum((regions2 == j) & (big_label == cls)) / np.sum((regions2 == j) | (big_label == cls)) > 0.75


def test_parts_the_network_gives_one_object_join_before_a_smaller_object_takes_one():
    """The two parts of one object (class 1, 12 x 8 x 8 cm), cut apart: the smaller part alone
    fits the smaller class 2 best (its size prior 1 against class 1's shortfall), yet both say
    class 1 by probability and together fit it better: they join as class 1 before the
    assignment, and class 2 is left to none."""
    depth, label, _ = table_scene(((0.0, 0.0, (0.06, 0.03), 0.12), (0.0, -0.06, (0.04, 0.03), 0.05)))
    from csa6d.regions import _backproject
    regions, n = depth_regions(depth, _foreground(depth), RegionConfig(), K)
    assert n == 2
    models = np.array([[0.16, 0.13, 0.12], [0.09, 0.06, 0.05]])
    prob = np.zeros((3, H, W), np.float32)
    prob[0] = 0.2
    prob[1] = 0.45
    prob[2] = 0.35
    pts = _backproject(depth, K)
    out = classify_regions(prob, regions, n, pts, models, config=RegionConfig(alternatives=0))
    assert set(np.unique(out[regions > 0])) == {1}
    apart = classify_regions(prob, regions, n, pts, models, config=RegionConfig(split_concave=False, alternatives=0))
    assert set(np.unique(apart[regions > 0])) == {1, 2}                 # the greedy choice alone: a part each
