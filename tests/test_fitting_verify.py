"""Pose verification against depth and mask, and the principal-axis flip search."""
import numpy as np
import pytest

from fitting.config import RefineConfig, VerifyConfig
from fitting.errors import ConfigError
from geometry.lie import rotation_angle, se3_exp
from fitting.verify import axis_flips, pose_score, verify_pose
from tracking.symmetry import flip_axes
from geometry.camera import backproject
from tests.test_fitting_refine import box_points


SIZE = (0.08, 0.16, 0.2)
K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def box_surface(n, seed=0):
    """Points on the surface of the SIZE box (model frame, metres)."""
    return box_points(n, SIZE, seed)


def render_depth(T, shape=(120, 160)):
    """Depth (m) of the box at T_cam_obj by splatting a dense surface sampling (nearest wins)."""
    p = box_surface(400_000, seed=7) @ T[:3, :3].T + T[:3, 3]
    u = np.rint(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    depth = np.full(shape, np.inf)
    np.minimum.at(depth, (v[ok], u[ok]), p[ok, 2])
    mask = np.isfinite(depth)
    depth[~mask] = 1.5                                  # a wall behind the box
    return depth.astype(np.float32), mask


def adds(T, T_gt, pts):
    from scipy.spatial import cKDTree
    a = pts @ T[:3, :3].T + T[:3, 3]
    b = pts @ T_gt[:3, :3].T + T_gt[:3, 3]
    return float(cKDTree(a).query(b)[0].mean())


@pytest.fixture(scope="module")
def scene():
    T_gt = se3_exp(np.array([0.4, -0.6, 0.3, 0.0, 0.0, 0.0]))
    T_gt[:3, 3] = [0.01, -0.02, 0.6]
    depth, mask = render_depth(T_gt)
    return T_gt, depth, mask, box_surface(2000, seed=1)


def flip(T, axis, angle_deg):
    F = np.eye(4)
    F[:3, :3] = se3_exp(np.r_[np.radians(angle_deg) * np.asarray(axis, float), 0, 0, 0])[:3, :3]
    return T @ F


def test_axis_flips_are_24_distinct_rotations_mapping_the_box_onto_its_axes():
    R = axis_flips(box_surface(3000))
    assert len(R) == 24 and np.allclose(R[0], np.eye(3))
    for Ri in R:
        assert np.allclose(Ri @ Ri.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(Ri), 1.0)
        # a signed permutation of the box axes (PCA of a random sampling: within a few degrees)
        assert np.allclose(np.abs(Ri).sum(axis=1), 1.0, atol=0.08) and np.abs(Ri).max(axis=1).min() > 0.99
    assert min(rotation_angle(R[i].T @ R[j]) for i in range(24) for j in range(i)) > np.radians(80)


def test_flips_are_about_the_model_frame_where_it_holds_the_faces_else_the_principal_axes():
    """flip_axes: a box whose frame is aligned with its faces is flipped about the frame's axes
    (exact, also with two near-equal extents, where the principal axes of a sampling are
    arbitrary in their plane), about its bounding box's centre; the same box in a frame turned
    off its faces, about its principal axes."""
    box = box_points(4000, (0.1, 0.0604, 0.06), seed=3) + (0.01, 0.0, 0.02)    # near-equal y and z extents, off-centre
    V, c = flip_axes(box)
    assert np.allclose(V, np.eye(3)) and np.allclose(c, (0.01, 0.0, 0.02), atol=2e-3)
    c0 = box - box.mean(axis=0)
    principal = np.linalg.eigh(c0.T @ c0)[1]
    assert np.degrees(np.arccos(np.abs(principal).max(axis=0)).max()) > 3     # the sampling's principal axes are off
    R0 = se3_exp(np.array([0.3, 0.5, -0.4, 0.0, 0.0, 0.0]))[:3, :3]
    plain = box_points(4000, (0.08, 0.16, 0.2), seed=3)                          # three distinct extents
    V, _ = flip_axes(plain @ R0.T)
    assert not np.allclose(V, np.eye(3))
    assert np.abs(np.abs(R0.T @ V).max(axis=0) - 1).max() < 0.01   # the turned frame's principal axes: the box's faces


def test_the_true_pose_scores_higher_than_a_box_lying_on_its_side(scene):
    T_gt, depth, mask, pts = scene
    obs = backproject(depth, K, ~mask, 1e-6, 10.0)
    good = pose_score(T_gt, obs, depth, K, mask, pts)
    bad = pose_score(flip(T_gt, (1, 0, 0), 90), obs, depth, K, mask, pts)
    assert good.score > 0.8 and good.violate < 0.05
    assert bad.score < good.score - 0.2


def test_search_recovers_a_box_from_a_wrong_basin(scene):
    T_gt, depth, mask, pts = scene
    wrong = flip(T_gt, (0, 1, 0), 90) @ se3_exp(np.array([0.05, 0.04, -0.03, 0.01, -0.008, 0.006]))
    assert adds(wrong, T_gt, pts) > 0.02
    v = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True), RefineConfig(enabled=True))
    assert v is not None and v.n_scored == 24
    assert adds(v.T_cam_obj, T_gt, pts) < 0.006
    # without the flips and without ICP it keeps what it was given
    v0 = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, axis_flips=False, recentre=False))
    assert np.allclose(v0.T_cam_obj, wrong) and v0.index == 0


def test_a_tie_keeps_the_network_s_rotation(scene):
    """A 180-degree turn about a box axis looks the same in depth: the first candidate's
    rotation (the network's) is kept, not its symmetric twin."""
    T_gt, depth, mask, pts = scene
    twin = flip(T_gt, (0, 0, 1), 180)
    # scores of symmetric twins differ by the sampling of the model points (here ~0.04): a margin above that
    v = verify_pose([twin], depth, K, mask, pts, VerifyConfig(enabled=True, tie_margin=0.1), RefineConfig(enabled=True))
    assert np.degrees(rotation_angle(twin[:3, :3].T @ v.T_cam_obj[:3, :3])) < 5.0


def test_verify_needs_depth_in_the_mask(scene):
    T_gt, depth, mask, pts = scene
    assert verify_pose([T_gt], depth, K, np.zeros_like(mask), pts) is None


def test_verify_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="estimate.verify.tau"):
        VerifyConfig.from_dict({"tau": 0})
    with pytest.raises(ConfigError, match="estimate.verify.refine_topp"):
        VerifyConfig.from_dict({"refine_topp": 2})


def box_colours(p):
    """A printed box: the +x face red, the +y face green, the rest grey-blue (uint8)."""
    s = np.array(SIZE) / 2
    c = np.tile(np.array([90, 100, 140], np.uint8), (len(p), 1))
    c[p[:, 0] > s[0] - 1e-6] = (220, 30, 30)
    c[p[:, 1] > s[1] - 1e-6] = (30, 200, 40)
    return c


def render_rgbd(T, shape=(120, 160)):
    surf = box_surface(400_000, seed=7)
    p = surf @ T[:3, :3].T + T[:3, 3]
    u = np.rint(K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]).astype(int)
    ok = (u >= 0) & (u < shape[1]) & (v >= 0) & (v < shape[0])
    order = np.argsort(-p[ok, 2])                       # far first: the nearest is written last
    rgb = np.zeros(shape + (3,), np.uint8)
    depth = np.full(shape, np.inf)
    uu, vv = u[ok][order], v[ok][order]
    rgb[vv, uu] = box_colours(surf[ok][order])
    depth[vv, uu] = p[ok, 2][order]
    mask = np.isfinite(depth)
    depth[~mask] = 1.5
    return (rgb * 0.6 + 20).astype(np.uint8), depth.astype(np.float32), mask     # another camera response


def test_colours_tell_apart_twins_the_depth_cannot(scene):
    T_gt = scene[0]
    rgb, depth, mask = render_rgbd(T_gt)
    pts = box_surface(2000, seed=1)
    cpts = box_surface(3000, seed=3)
    twin = flip(T_gt, (0, 0, 1), 180)                  # the red and green faces turned away
    cfg = VerifyConfig(enabled=True, tie_margin=0.1)
    v0 = verify_pose([twin], depth, K, mask, pts, cfg, RefineConfig(enabled=True))
    assert np.degrees(rotation_angle(T_gt[:3, :3].T @ v0.T_cam_obj[:3, :3])) > 170 and not v0.by_colour
    v = verify_pose([twin], depth, K, mask, pts, cfg, RefineConfig(enabled=True), rgb=rgb,
                    colour_points=cpts, colours=box_colours(cpts))
    assert v.by_colour and np.degrees(rotation_angle(T_gt[:3, :3].T @ v.T_cam_obj[:3, :3])) < 5.0
    assert adds(v.T_cam_obj, T_gt, pts) < 0.006 and np.isfinite(v.brightness)
    # colour_below: a kept pose scoring less is not looked at in colour (nor its brightness)
    vc = verify_pose([twin], depth, K, mask, pts, cfg, RefineConfig(enabled=True), rgb=rgb,
                     colour_points=cpts, colours=box_colours(cpts), colour_below=v0.score.score + 0.01)
    assert not vc.by_colour and np.isnan(vc.brightness) and np.allclose(vc.T_cam_obj, v0.T_cam_obj)
    # a uniform model colour says nothing: the depth's choice stays
    grey = np.full((len(cpts), 3), 128, np.uint8)
    v1 = verify_pose([twin], depth, K, mask, pts, cfg, RefineConfig(enabled=True), rgb=rgb,
                     colour_points=cpts, colours=grey)
    assert not v1.by_colour


def test_near_symmetric_flips_of_a_box_are_its_three_half_turns():
    from tracking.symmetry import near_symmetric_flips, with_near_symmetries
    pts = box_surface(3000, seed=5)
    assert len(near_symmetric_flips(pts, 0.002)) == 0     # a random sampling is ~3 mm from its own flip
    F = near_symmetric_flips(pts, 0.006)
    assert len(F) == 3
    for f in F:
        assert np.degrees(rotation_angle(f[:3, :3])) == pytest.approx(180.0, abs=5.0)
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 1, (1500, 3)) * [0.03, 0.05, 0.09] + [0.02, 0, 0]
    blob[:200] += [0.06, 0.04, 0.1]                       # a lump: no turn maps it onto itself
    assert len(near_symmetric_flips(blob, 0.006)) == 0
    # declared continuous about z: the half-turn about z is the continuous symmetry's own, the two
    # upside-down ones are added
    sym = with_near_symmetries({"kind": "continuous", "axis": [0, 0, 1]}, pts, 0.006)
    assert sym.axis is not None and len(sym.transforms) == 2
    assert np.all(np.einsum("kij,j->ki", sym.transforms[:, :3, :3], [0, 0, 1])[:, 2] < -0.99)


def test_near_symmetric_flips_turn_about_the_shape_centre_not_the_sampling_centroid():
    # a box sampled more densely on one face: the points' centroid is millimetres off the box's
    # centre; a flip about it would move every aligned measurement by twice that
    from tracking.symmetry import near_symmetric_flips
    pts = box_surface(3000, seed=5)
    face = pts[np.argsort(pts[:, 0])[-150:]]                 # the points nearest the +x face, again
    dense = np.vstack([pts, face + np.random.default_rng(1).normal(0, 1e-4, face.shape)])
    assert np.linalg.norm(dense.mean(axis=0) - pts.mean(axis=0)) > 0.001
    F = near_symmetric_flips(dense, 0.006)
    assert len(F) >= 2
    centre = (box_surface(20000, seed=6).min(axis=0) + box_surface(20000, seed=6).max(axis=0)) / 2
    for f in F:       # the box's centre stays where it is: no translation beyond the sampling's edge noise
        assert np.linalg.norm(f[:3, :3] @ centre + f[:3, 3] - centre) < 0.0005


def test_a_second_round_of_flips_about_the_refined_pose_gets_closer(scene):
    """A model whose frame is not aligned with its faces (so it is flipped about its principal
    axes, a few degrees off the faces of a sampled box) and a twin turned a further 40 degrees:
    the first round's flips are all about 40 degrees off and ICP stops short; the flips of its
    result, aligned by that ICP, hold a nearer start."""
    T_gt, depth, mask, pts = scene
    wrong = flip(flip(T_gt, (0, 0, 1), 180), (1, 0, 0), 40)
    R0 = se3_exp(np.array([0.075, -0.079, 0.384, 0.0, 0.0, 0.0]))    # the model frame turned off the box's faces
    pts = pts @ R0[:3, :3].T
    T_gt, wrong = T_gt @ np.linalg.inv(R0), wrong @ np.linalg.inv(R0)
    V, _ = flip_axes(pts)
    assert not np.allclose(V, np.eye(3))                            # flipped about its principal axes
    icp = RefineConfig(enabled=True)
    one = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, refine_top=2), icp)
    two = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, refine_top=2, rounds=2), icp)
    assert (one.n_scored, two.n_scored) == (24, 24 + 23)
    assert two.score.score >= one.score.score
    assert adds(two.T_cam_obj, T_gt, pts) < adds(one.T_cam_obj, T_gt, pts) - 0.004


def test_verify_config_checks_rounds_coarse_tau_and_colour_weight():
    with pytest.raises(ConfigError, match="estimate.verify.rounds"):
        VerifyConfig.from_dict({"rounds": 0}, "estimate.verify")
    with pytest.raises(ConfigError, match="estimate.verify.coarse_tau"):
        VerifyConfig.from_dict({"coarse_tau": -0.01}, "estimate.verify")
    with pytest.raises(ConfigError, match="estimate.verify.colour_weight"):
        VerifyConfig.from_dict({"colour_weight": -1}, "estimate.verify")


def test_the_previous_frame_s_pose_is_a_candidate_when_the_network_is_lost(scene):
    """The network's candidate a wrong basin without flips to rescue it: the previous frame's
    pose (a little off, as after a small motion) is scored too and kept (index -2); with
    hold_margin 0 the previous pose is ignored (frames stay independent, as replicas need)."""
    T_gt, depth, mask, pts = scene
    lost = flip(T_gt, (1, 0, 0), 90) @ se3_exp(np.array([0.3, 0.2, -0.2, 0.02, 0.0, 0.0]))
    prev = T_gt @ se3_exp(np.array([0.03, -0.02, 0.02, 0.003, -0.002, 0.0]))
    cfg = VerifyConfig(enabled=True, axis_flips=False)
    v = verify_pose([lost], depth, K, mask, pts, cfg, RefineConfig(enabled=True), previous=prev)
    assert v.index == -2 and adds(v.T_cam_obj, T_gt, pts) < 0.006
    v0 = verify_pose([lost], depth, K, mask, pts, VerifyConfig(enabled=True, axis_flips=False, hold_margin=0.0),
                     RefineConfig(enabled=True), previous=prev)
    assert v0.index == 0 and np.degrees(rotation_angle(T_gt[:3, :3].T @ v0.T_cam_obj[:3, :3])) > 45


def test_the_searchs_median_is_numpys():
    from fitting.visibility import _median
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 4, 499, 500):
        a, b = rng.normal(size=n), rng.normal(size=(n, 3))
        assert _median(a) == np.median(a)
        np.testing.assert_array_equal(_median(b, axis=0), np.median(b, axis=0))
    with np.errstate(all="ignore"), pytest.warns(RuntimeWarning):
        assert np.isnan(_median(np.zeros(0)))


def test_the_observed_points_principal_axes_are_searched_when_nothing_near_the_network_fits(scene):
    """A hypothesis 45 degrees off about a diagonal: none of its flips is near enough for ICP;
    with ``principal_below`` the poses aligning the box's principal axes with the observed
    points' are searched as well (index -3), and one of them is."""
    from fitting.verify import principal_alignment
    T_gt, depth, mask, pts = scene
    wrong = flip(T_gt, np.ones(3) / np.sqrt(3), 45)
    icp = RefineConfig(enabled=True)
    lost = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, refine_top=2), icp)
    assert lost.score.score < 0.5 and adds(lost.T_cam_obj, T_gt, pts) > 0.015 and lost.n_scored == 24
    found = verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, refine_top=2, principal_below=0.5), icp)
    assert found.index == -3 and found.n_scored == 48 and found.score.score > 0.7
    assert adds(found.T_cam_obj, T_gt, pts) < 0.006
    # a good fit does not pay for the extra search
    good = verify_pose([T_gt], depth, K, mask, pts, VerifyConfig(enabled=True, refine_top=2, principal_below=0.5), icp)
    assert good.n_scored == 24 and good.score.score > 0.7
    # the alignment itself: a proper rotation, the model's centroid on the observed points'
    obs = backproject(depth, K, ~mask, 1e-6, 10.0)
    T0 = principal_alignment(obs, pts)
    assert np.isclose(np.linalg.det(T0[:3, :3]), 1.0) and np.allclose(T0[:3, :3] @ T0[:3, :3].T, np.eye(3), atol=1e-9)
    assert np.allclose(T0[:3, :3] @ pts.mean(axis=0) + T0[:3, 3], obs.mean(axis=0))


def test_brightness_ratio_tells_a_dark_surface_from_the_object(scene):
    """ln(image / model brightness) at the seen model points: about ln(0.6) for the box under
    render_rgbd's camera response (0.6 x + 20), far below for the same pose on a black surface;
    verify_pose reports it for the kept pose, NaN without colours."""
    from fitting.verify import brightness_ratio
    T_gt = scene[0]
    rgb, depth, mask = render_rgbd(T_gt)
    pts, cpts = box_surface(2000, seed=1), box_surface(3000, seed=3)
    cols = box_colours(cpts)
    b = brightness_ratio(T_gt, rgb, depth, K, mask, cpts, cols)
    expected = np.log((0.6 * cols.astype(float).mean() + 20 + 5) / (cols.astype(float).mean() + 5))
    assert abs(b - expected) < 0.1
    black = (rgb * 0 + 12).astype(np.uint8)                 # the same depth, a black keyboard's colour
    assert brightness_ratio(T_gt, black, depth, K, mask, cpts, cols) < -1.5
    assert np.isnan(brightness_ratio(T_gt, rgb, depth, K, np.zeros_like(mask), cpts, cols))
    v = verify_pose([T_gt], depth, K, mask, pts, VerifyConfig(enabled=True), RefineConfig(enabled=True), rgb=rgb,
                    colour_points=cpts, colours=cols)
    assert abs(v.brightness - expected) < 0.1
    assert np.isnan(verify_pose([T_gt], depth, K, mask, pts, VerifyConfig(enabled=True)).brightness)


def _zbuffer_reference(p, spacing, slack, K, neighbour_slack=None):
    """zbuffer_visible written out cell by cell (a dict of cells), for one posed point set."""
    z = p[:, 2]
    ok = z > 1e-3
    cell = max(1.0, 2.0 * K[0, 0] * spacing / float(np.median(z[ok])))
    u = np.floor((K[0, 0] * p[:, 0] / np.where(ok, z, 1) + K[0, 2]) / cell).astype(int)
    v = np.floor((K[1, 1] * p[:, 1] / np.where(ok, z, 1) + K[1, 2]) / cell).astype(int)
    nearest: dict = {}
    for k in np.flatnonzero(ok):
        nearest[(u[k], v[k])] = min(nearest.get((u[k], v[k]), np.inf), z[k])
    out = np.zeros(len(p), bool)
    for k in np.flatnonzero(ok):
        out[k] = z[k] <= nearest[(u[k], v[k])] + slack
        if neighbour_slack is not None:
            near = min(nearest.get((u[k] + a, v[k] + b), np.inf) for a in (-1, 0, 1) for b in (-1, 0, 1))
            out[k] &= z[k] <= near + neighbour_slack
    return out


def test_the_zbuffer_of_many_poses_gives_each_pose_its_own_cells(monkeypatch):
    import fitting.visibility
    from fitting.visibility import zbuffer_visible, zbuffer_visible_many
    pts = box_surface(600, seed=3)
    rng = np.random.default_rng(4)
    Ts = [se3_exp(np.r_[rng.normal(size=3), 0, 0, 0]) for _ in range(5)]
    for T, z in zip(Ts, (0.4, 0.6, 0.9, 1.3, 0.5)):
        T[:3, 3] = [rng.normal() * 0.05, rng.normal() * 0.05, z]
    P = np.stack([pts @ T[:3, :3].T + T[:3, 3] for T in Ts])
    P[4, :40, 2] = -0.2                                  # some points of one pose behind the camera
    for ns in (None, 0.005 + 4 * 0.004):
        many = zbuffer_visible_many(P, 0.004, 0.005, K, neighbour_slack=ns)
        for c in range(len(P)):
            ref = _zbuffer_reference(P[c], 0.004, 0.005, K, ns)
            assert np.array_equal(many[c], ref)
            assert np.array_equal(zbuffer_visible(P[c], 0.004, 0.005, K, neighbour_slack=ns), ref)
        assert not many[4, :40].any() and 0.2 < many.mean() < 0.8
        with monkeypatch.context() as m:                 # a common grid too large: one pose at a time, the same
            m.setattr(fitting.visibility, "_MAX_CELLS", 10)
            assert np.array_equal(zbuffer_visible_many(P, 0.004, 0.005, K, neighbour_slack=ns), many)


def test_many_poses_scored_and_recentred_at_once_as_one_at_a_time(scene):
    from fitting.refine import masked_points
    from fitting.verify import point_spacing, pose_scores, recentred, recentred_many
    T_gt, depth, mask, pts = scene
    obs = masked_points(depth, K, mask, 500)
    spacing = point_spacing(pts)
    Ts = [T_gt, flip(T_gt, (1, 0, 0), 90), flip(T_gt, (0, 0, 1), 180), flip(T_gt, (0, 1, 0), 30)]
    Ts.append(T_gt.copy())
    Ts[-1][:3, 3] += [0.03, -0.02, 0.04]
    far = T_gt.copy()
    far[:3, 3] = [0.0, 0.0, -1.0]                        # behind the camera: nothing visible
    Ts.append(far)
    Ts = np.stack(Ts)
    many = pose_scores(Ts, obs, depth, K, mask, pts, 0.01, spacing)
    assert many == [pose_score(T, obs, depth, K, mask, pts, 0.01, spacing) for T in Ts]
    assert many[0].score > 0.9 and many[-1].score == 0.0 and many[0].score > many[1].score + 0.3
    moved = recentred_many(Ts, obs, pts, K, spacing)
    for T, R in zip(Ts, moved):
        assert np.array_equal(R, recentred(T, obs, pts, K, spacing))
    assert np.array_equal(moved[-1], far)                # nothing to move it by
    assert np.linalg.norm(moved[4][:3, 3] - T_gt[:3, 3]) < 0.5 * np.linalg.norm(Ts[4][:3, 3] - T_gt[:3, 3])


def test_the_torch_scores_of_many_poses_are_the_numpy_scores(scene, monkeypatch):
    """fitting.torch_scores (estimate.verify.scoring_device: a GPU where there is one; here
    torch on the CPU): the same z-buffer, pixels and counts as numpy, the same coverage."""
    import torch
    import fitting.torch_scores
    from fitting.refine import masked_points
    from fitting.torch_scores import zbuffer_visible_many as zb_torch
    from fitting.verify import point_spacing, pose_scores
    from fitting.visibility import zbuffer_visible_many
    T_gt, depth, mask, pts = scene
    obs = masked_points(depth, K, mask, 500)
    spacing = point_spacing(pts)
    rng = np.random.default_rng(7)
    Ts = [T_gt, flip(T_gt, (1, 0, 0), 90), flip(T_gt, (0, 0, 1), 180)]
    Ts += [T_gt @ se3_exp(np.r_[rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.3]) for _ in range(14)]
    far = T_gt.copy()
    far[:3, 3] = [0.0, 0.0, -1.0]                        # behind the camera: nothing visible
    half = T_gt.copy()
    half[:3, 3] = [0.0, 0.0, 0.03]                       # straddling the camera plane: some points behind it
    Ts = np.stack(Ts + [far, half])
    numpy_scores = pose_scores(Ts, obs, depth, K, mask, pts, 0.01, spacing)
    torch_scores = pose_scores(Ts, obs, depth, K, mask, pts, 0.01, spacing, device="cpu")
    assert len(torch_scores) == len(Ts) and torch_scores[-2].score == 0.0
    for a, b in zip(numpy_scores, torch_scores):
        assert (a.agree, a.violate) == (b.agree, b.violate)
        assert abs(a.coverage - b.coverage) <= 1.0 / len(obs) and abs(a.score - b.score) <= 1.0 / len(obs)
    assert sum(a == b for a, b in zip(numpy_scores, torch_scores)) >= len(Ts) - 1
    P = np.stack([pts @ T[:3, :3].T + T[:3, 3] for T in Ts])
    want = zbuffer_visible_many(P, spacing, 0.005, K)
    assert np.array_equal(zb_torch(torch.as_tensor(P), spacing, 0.005, K).numpy(), want)
    monkeypatch.setattr(fitting.torch_scores, "_MAX_CELLS", 10)     # one pose at a time: the same
    assert np.array_equal(zb_torch(torch.as_tensor(P), spacing, 0.005, K).numpy(), want)


def test_the_search_with_torch_scores_keeps_the_pose_of_numpy_scores(scene):
    T_gt, depth, mask, pts = scene
    wrong = flip(T_gt, (0, 1, 0), 90) @ se3_exp(np.array([0.05, 0.04, -0.03, 0.01, -0.008, 0.006]))
    runs = [verify_pose([wrong], depth, K, mask, pts, VerifyConfig(enabled=True, scoring_device=d),
                        RefineConfig(enabled=True)) for d in ("numpy", "cpu")]
    assert runs[0].index == runs[1].index and runs[0].n_scored == runs[1].n_scored
    np.testing.assert_allclose(runs[1].T_cam_obj, runs[0].T_cam_obj, atol=1e-9)
    assert adds(runs[1].T_cam_obj, T_gt, pts) < 0.006
    with pytest.raises(ConfigError, match="scoring_device"):
        VerifyConfig(scoring_device="gpu")


def test_nearest_neighbours_are_the_kd_trees():
    """fitting.nearest: the distance matrix gives the KD-tree's neighbours and distances, the
    upper bound's misses (inf, index N) included, a metre away from the camera as at the origin."""
    from scipy.spatial import cKDTree
    from fitting import nearest as nn
    rng = np.random.default_rng(3)
    for offset in (np.zeros(3), np.array([0.1, -0.2, 1.2])):
        q = rng.normal(size=(500, 3)) * 0.05 + offset
        p = rng.normal(size=(300, 3)) * 0.05 + offset
        d, j = nn.nearest(q, p, upper=0.01)
        dk, jk = cKDTree(p).query(q, k=1, distance_upper_bound=0.01)
        miss = ~np.isfinite(dk)
        assert 0 < miss.sum() < len(q)
        assert np.array_equal(~np.isfinite(d), miss) and np.all(j[miss] == len(p))
        assert np.array_equal(j[~miss], jk[~miss])
        assert np.allclose(d[~miss], dk[~miss], atol=2e-6)
        d, j = nn.nearest(q, p)
        assert np.array_equal(j, cKDTree(p).query(q, k=1)[1])
        prepared = nn.Queries(q)            # the observed points prepared once for many poses
        assert np.array_equal(prepared.within(p, 0.01), ~miss) and np.array_equal(prepared.index(p), j)


def test_nearest_neighbours_of_large_sets_go_to_the_kd_tree(monkeypatch):
    from fitting import nearest as nn
    rng = np.random.default_rng(4)
    q, p = rng.normal(size=(50, 3)), rng.normal(size=(40, 3))
    small = nn.nearest(q, p)
    monkeypatch.setattr(nn, "BRUTE_MAX", 10)
    big = nn.nearest(q, p)
    assert np.array_equal(small[1], big[1]) and np.allclose(small[0], big[0], atol=1e-6)
    assert np.array_equal(nn.Queries(q).index(p), small[1])
    assert np.array_equal(nn.Queries(q).within(p, 0.5), np.isfinite(nn.nearest(q, p, 0.5)[0]))
    d, j = nn.nearest(np.zeros((0, 3)), p)
    assert d.shape == (0,) and j.shape == (0,)
