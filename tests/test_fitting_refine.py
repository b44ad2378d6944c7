"""ICP refinement against visible model points."""
from pathlib import Path

import numpy as np

from fitting.config import RefineConfig
from geometry.lie import rotation_angle, se3_exp
from fitting.refine import refine_from_depth, refine_pose, visible_points

MODELS = Path(__file__).resolve().parents[2] / "shared" / "data" / "ycbv-sample" / "models"


def box_points(n=3000, size=(0.08, 0.16, 0.2), seed=0):
    """Points on the surface of a box (model frame, metres)."""
    rng = np.random.default_rng(seed)
    s = np.array(size) / 2
    p = rng.uniform(-1, 1, (n, 3)) * s
    face = rng.integers(0, 3, n)
    p[np.arange(n), face] = np.sign(rng.uniform(-1, 1, n)) * s[face]
    return p


def model_points():
    f = MODELS / "003_cracker_box" / "points.xyz"
    return np.loadtxt(f).reshape(-1, 3)[:, :3] if f.exists() else box_points()


def err(T, T_gt):
    D = np.linalg.inv(T_gt) @ T
    return np.linalg.norm(D[:3, 3]), np.degrees(rotation_angle(D[:3, :3]))


def test_visible_points_are_the_camera_facing_side():
    pts = box_points()
    T = np.eye(4)
    T[:3, 3] = [0, 0, 0.7]
    vis = visible_points(pts, T)
    assert 0.1 * len(pts) < len(vis) < 0.6 * len(pts)
    # the face z = -0.1 (towards the camera) is visible, z = +0.1 is not
    front = np.isclose(pts[:, 2], -0.1)
    back = np.isclose(pts[:, 2], 0.1)
    assert np.isin(np.nonzero(front)[0], vis).mean() > 0.8 and np.isin(np.nonzero(back)[0], vis).mean() < 0.05


def test_refinement_improves_a_perturbed_pose():
    rng = np.random.default_rng(1)
    model = model_points()
    T_gt = se3_exp(np.array([0.3, -0.5, 0.2, 0.05, -0.02, 0.7]))
    # observed: a different sampling of the visible surface (half the points) with 1 mm noise
    vis = visible_points(model, T_gt)
    vis = vis[rng.random(len(vis)) < 0.5]
    obs = model[vis] @ T_gt[:3, :3].T + T_gt[:3, 3] + rng.normal(0, 0.001, (len(vis), 3))
    T0 = T_gt @ se3_exp(np.array([0.04, -0.05, 0.03, 0.008, -0.006, 0.005]))
    r = refine_pose(T0, obs, model, RefineConfig())
    e0, e1 = err(T0, T_gt), err(r.T_cam_obj, T_gt)
    assert r.accepted and r.median_after < r.median_before
    assert e1[0] < e0[0] / 3 and e1[1] < e0[1] / 3 and e1[0] < 0.003


def test_refinement_rejected_when_it_does_not_improve():
    rng = np.random.default_rng(2)
    model = box_points()
    T_gt = se3_exp(np.array([0.1, 0.2, 0.0, 0.0, 0.0, 0.8]))
    vis = visible_points(model, T_gt)
    obs = model[vis] @ T_gt[:3, :3].T + T_gt[:3, 3]
    r = refine_pose(T_gt, obs, model, RefineConfig(min_improvement=0.5))
    assert not r.accepted and np.allclose(r.T_cam_obj, T_gt) and "improve" in r.reason
    r = refine_pose(T_gt, obs[:5], model)
    assert not r.accepted and "too few" in r.reason


def _box_seen_from_the_front():
    """A box model 0.6 m in front of the camera: (model points, T_gt, K, mask, depth) with the
    depth of its front face (z = 0.5 m) inside its outline and 1.5 m behind."""
    model = box_points(6000)
    T_gt = np.eye(4)
    T_gt[:3, 3] = [0.0, 0.0, 0.6]
    K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
    v, u = np.mgrid[0:120, 0:160]
    x, y = (u - 80) / 500 * 0.5, (v - 60) / 500 * 0.5
    mask = (np.abs(x) < 0.04) & (np.abs(y) < 0.08)
    return model, T_gt, K, mask, np.where(mask, 0.5, 1.5).astype(np.float32)


def test_refine_from_depth_uses_the_mask():
    model, T_gt, K, mask, depth = _box_seen_from_the_front()
    T0 = T_gt @ se3_exp(np.array([0.0, 0.0, 0.05, 0.006, -0.004, 0.008]))
    r = refine_from_depth(T0, depth, K, mask, model, RefineConfig())
    assert r.accepted and r.n_observed == mask.sum()
    assert err(r.T_cam_obj, T_gt)[0] < err(T0, T_gt)[0]


def test_best_fitting_picks_the_hypothesis_that_matches_the_depth():
    from fitting.refine import best_fitting
    model, T_gt, K, mask, depth = _box_seen_from_the_front()
    lying = T_gt @ se3_exp(np.array([np.pi / 2, 0, 0, 0, 0, 0]))   # the same box turned by 90 degrees
    j, fits = best_fitting([lying, T_gt], depth, K, mask, model)
    assert j == 1 and fits[1] < 0.005 < fits[0]


def test_estimator_alternatives_are_rotation_distinct():
    import torch
    from csa6d.config import ModelConfig
    from csa6d.inference import Estimator
    from csa6d.network import build_model
    torch.manual_seed(0)
    cfg = ModelConfig.small(n_objects=1, n_points=64, backbone_width=8, norm_groups=4, psp_channels=32,
                            up_channels=(16, 16, 16), embed_dim=8, geometry_channels=(8, 16), global_channels=(32, 64),
                            head_widths=(32, 16))
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    depth = (0.8 + 0.05 * rng.random((120, 160))).astype(np.float32)
    mask = np.zeros((120, 160), bool)
    mask[20:100, 30:130] = True
    K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
    e = Estimator(build_model(cfg), ["a"], hypotheses=5).estimate(rgb, depth, K, {"a": mask})[0]
    assert isinstance(e.alternatives, list) and len(e.alternatives) <= 4
    assert Estimator(build_model(cfg), ["a"]).estimate(rgb, depth, K, {"a": mask})[0].alternatives is None
    # the selection itself: most confident first, 20 degrees apart from the best and each other
    from csa6d.inference import _distinct
    from geometry.lie import so3_exp
    angles = [0.0, 0.1, 0.5, 0.55, 1.2, 2.0, 2.05]                # radians about z
    R = np.stack([so3_exp(np.array([0, 0, a])) for a in angles])
    conf = np.array([0.9, 0.8, 0.7, 0.65, 0.6, 0.5, 0.4])
    best = np.eye(4)
    picked = _distinct(R, np.zeros((7, 3)), conf, best, k=10)
    got = [round(float(np.arctan2(T[1, 0], T[0, 0])), 2) for T, _ in picked]
    assert got == [0.5, 1.2, 2.0] and [c for _, c in picked] == [0.7, 0.6, 0.5]


def test_the_zbuffer_sees_the_side_hidden_point_removal_sees_and_refines_alike():
    """fitting.visibility: the z-buffer keeps the camera-facing side of a box as hidden-point
    removal does (most points in common, none of the back), and ICP with either visibility
    recovers the same pose."""
    from scipy.spatial import cKDTree
    from fitting.visibility import hidden_point_removal, zbuffer_visible
    model = box_points(3000, (0.1, 0.06, 0.04), seed=2)
    T = se3_exp(np.array([0.3, -0.5, 0.2, 0.0, 0.0, 0.0]))
    T[:3, 3] = [0.02, 0.01, 0.5]
    p = model @ T[:3, :3].T + T[:3, 3]
    spacing = float(np.median(cKDTree(model).query(model, k=2)[0][:, 1]))
    zb = zbuffer_visible(p, spacing, 0.005, neighbour_slack=0.005 + 4 * spacing)
    hpr = np.zeros(len(p), bool)
    hpr[hidden_point_removal(p)] = True
    # the points facing the camera (outward normal against the viewing ray) are the truth here
    half = np.array([0.05, 0.03, 0.02])                   # box_points: centred on the model origin
    n_obj = np.where(np.abs(np.abs(model) - half) < 1e-9, np.sign(model), 0.0)
    facing = np.einsum("ij,ij->i", n_obj @ T[:3, :3].T, p) < 0
    # fewer of the facing points than hidden-point removal (grazing faces), few of the back
    assert np.mean(hpr[facing]) > 0.95 and np.mean(hpr[~facing]) < 0.1
    assert np.mean(zb[facing]) > 0.7 and np.mean(zb[~facing]) < 0.15
    assert np.mean(zbuffer_visible(p, spacing, 0.005)[~facing]) > 0.3     # without the neighbourhood: much of the back
    T0 = T @ se3_exp(np.array([0.04, -0.03, 0.02, 0.006, -0.004, 0.003]))
    obs = p[facing]
    for vis in ("hpr", "zbuffer"):
        r = refine_pose(T0, obs, model, RefineConfig(enabled=True, voxel_size=0.005, visibility=vis))
        assert r.accepted and np.linalg.norm(r.T_cam_obj[:3, 3] - T[:3, 3]) < 0.002, vis


def test_the_mask_near_a_pose_is_the_objects_depth_without_an_occluder_or_the_background():
    """fitting.refine.mask_near_pose: the pixels whose depth lies within the distance of the
    model at its pose: the box's front face, not an occluder 10 cm in front of a corner of it,
    nor the background 1 m behind; nothing for a pose 5 cm off along the view."""
    from fitting.refine import mask_near_pose
    from geometry.camera import image_box
    model, T_gt, K, mask, depth = _box_seen_from_the_front()
    occluder = np.zeros_like(mask)
    occluder[40:60, 60:80] = True
    depth = np.where(occluder, 0.4, depth).astype(np.float32)
    got = mask_near_pose(T_gt, model, depth, K, 0.01)
    face = mask & ~occluder
    assert np.count_nonzero(got & ~face) == 0
    assert np.count_nonzero(got & face) >= 0.95 * np.count_nonzero(face)
    T_off = T_gt.copy()
    T_off[2, 3] += 0.05
    assert not mask_near_pose(T_off, model, depth, K, 0.01).any()
    # the front face (z = 0.5 m) spans u 40-120 and v -20-140 (clipped to the 160 x 120 image)
    u0, v0, u1, v1 = image_box(model @ T_gt[:3, :3].T + T_gt[:3, 3], K, depth.shape, 0.0)
    assert 40 <= u0 <= 42 and 119 <= u1 <= 121 and (v0, v1) == (0, 120)


def test_mask_coverage_is_the_share_of_the_object_inside_a_region():
    from fitting.refine import mask_coverage
    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    pts = box_points(4000, (0.1, 0.1, 0.1))
    T = np.eye(4)
    T[:3, 3] = (0.0, 0.0, 1.0)                # the box some 50 x 50 px about pixel (160, 120)
    mask = np.zeros((240, 320), bool)
    mask[60:180, 100:220] = True               # all of it
    assert mask_coverage(pts, T, mask, K) == 1.0
    left = mask.copy()
    left[:, 160:] = False                      # the left half
    assert abs(mask_coverage(pts, T, left, K) - 0.5) < 0.05
    T[:3, 3] = (0.32, 0.0, 1.0)                # moved to the image's right edge: half of it off the image
    assert mask_coverage(pts, T, mask, K) == 0.0 and 0.4 < mask_coverage(pts, T, ~mask, K) < 0.6
    T[:3, 3] = (0.0, 0.0, -1.0)                # behind the camera
    assert mask_coverage(pts, T, np.ones((240, 320), bool), K) == 0.0
