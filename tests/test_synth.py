"""Tests of the procedural synthetic scene generator (recordings.synth)."""
import itertools

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.distance import pdist

from recordings.errors import RecordingError
from recordings.frame import Frame
from recordings.synth import OBJECT_NAMES, SynthConfig, generate, procedural_catalogue
from recordings.synth.camera_path import camera_path
from recordings.synth.objects import object_model
from geometry.transforms import invert_T, transform_points

SMALL = dict(width=160, height=120)


def _frames(**kw):
    cat, it = generate(SynthConfig(**kw))
    return cat, list(it)


def _rot_z(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _vertex_materials(m):
    vm = np.zeros(len(m.vertices), np.int64)
    for k in range(3):
        vm[m.faces[:, k]] = m.face_material
    return vm


# --- catalogue -----------------------------------------------------------------------------

def test_catalogue_has_the_six_objects_with_declared_symmetries():
    cat = procedural_catalogue()
    assert cat.names == list(OBJECT_NAMES) == ["box", "can", "mug", "bowl", "block", "drill"]
    assert [o.index for o in cat] == [1, 2, 3, 4, 5, 6]
    kinds = {o.name: o.symmetry.kind for o in cat}
    assert kinds == {"box": "none", "can": "continuous", "mug": "none", "bowl": "continuous",
                     "block": "discrete", "drill": "none"}
    assert len(cat.by_name("block").symmetry.transforms) == 3
    for o in cat:
        assert o.points.shape == (2000, 3)
        assert 0.1 < o.diameter < 0.3, (o.name, o.diameter)
        assert o.diameter == pytest.approx(pdist(o.points).max())
        assert 500 <= len(o.mesh_faces) <= 3000
        assert o.mesh_colors.shape == o.mesh_vertices.shape and o.mesh_colors.dtype == np.uint8
        extent = o.mesh_vertices.max(0) - o.mesh_vertices.min(0)
        assert extent.max() <= 0.25 and extent.min() >= 0.05, (o.name, extent)
        assert np.abs(o.mesh_vertices.max(0) + o.mesh_vertices.min(0)).max() < 0.05   # centred
    # a subset keeps the fixed indices; the catalogue round-trips through its MCAP form
    sub = procedural_catalogue(["mug", "can"])
    assert sub.names == ["can", "mug"] and [o.index for o in sub] == [2, 3]
    back = type(cat).from_metadata(cat.metadata(), cat.attachments())
    assert back.by_name("block").symmetry == cat.by_name("block").symmetry
    np.testing.assert_allclose(back.by_name("drill").points, cat.by_name("drill").points)


def test_catalogue_is_deterministic_and_unknown_names_are_rejected():
    a, b = procedural_catalogue(), procedural_catalogue()
    for oa, ob in zip(a, b):
        np.testing.assert_array_equal(oa.points, ob.points)
        np.testing.assert_array_equal(oa.mesh_colors, ob.mesh_colors)
    with pytest.raises(RecordingError, match="drill"):
        procedural_catalogue(["box", "banana"])


@pytest.mark.parametrize("name", ["block", "can", "bowl"])
def test_symmetries_hold_for_geometry_and_texture(name):
    m = object_model(name)
    vm = _vertex_materials(m)
    if name == "block":
        Rs = [np.asarray(T)[:3, :3] for T in m.symmetry.transforms]
        grid_steps = Rs
    else:
        Rs = [_rot_z(a) for a in (0.37, 1.9, 4.1)]                    # any angle: texture
        grid_steps = [_rot_z(2 * np.pi * k / 48) for k in (1, 7)]     # mesh segments: geometry
    tree = cKDTree(m.vertices)
    for R in grid_steps:
        assert tree.query(m.vertices @ R.T)[0].max() < 1e-9
    base = m.albedo(m.vertices, m.normals, vm)
    for R in Rs:
        moved = m.albedo(m.vertices @ R.T, m.normals @ R.T, vm)
        assert np.mean(np.all(np.abs(moved - base) < 1e-5, axis=1)) > 0.995


def test_non_symmetric_objects_have_distinguishable_sides():
    for name in ("box", "mug", "drill"):
        m = object_model(name)
        vm = _vertex_materials(m)
        base = m.albedo(m.vertices, m.normals, vm)
        for R in (_rot_z(np.pi / 2), _rot_z(np.pi), _rot_z(-np.pi / 2)):
            # colour of the point that lands where each vertex was, after turning the object
            moved_pts = m.vertices @ R.T
            j = cKDTree(moved_pts).query(m.vertices)[1]
            diff = np.abs(base[j] - base).max(axis=1)
            assert np.mean(diff > 0.1) > 0.05, (name, R)


# --- frames ----------------------------------------------------------------------------------

def test_frame_fields_stamps_and_laziness():
    cfg = SynthConfig(frames=3, seed=2, fps=15.0, start_stamp_ns=10, **SMALL)
    cat, frames = _frames(**vars(cfg))
    assert 3 <= len(cat) <= 6
    for i, f in enumerate(frames):
        assert isinstance(f, Frame) and f.index == i
        assert f.stamp_ns == 10 + round(i * 1e9 / 15.0)
        assert f.rgb.shape == (120, 160, 3) and f.rgb.dtype == np.uint8
        assert f.depth.shape == (120, 160) and f.depth.dtype == np.float32 and np.isfinite(f.depth).all()
        assert f.K.dtype == np.float64 and f.K[0, 0] == pytest.approx(1066.778 / 4)
        assert f.K[0, 2] == pytest.approx(80, abs=3) and f.K[1, 2] == pytest.approx(60, abs=3)
        assert f.frame_id == "camera_color_optical_frame"
        assert [p.name for p in f.gt.objects] == cat.names
        assert all(p.instance_id == p.name and p.T_cam_obj.shape == (4, 4) for p in f.gt.objects)
        assert f.gt.label.dtype == np.uint8 and set(np.unique(f.gt.label)) <= {0, *[o.index for o in cat]}
        assert f.gt.T_world_cam.shape == (4, 4)
        assert 0.01 < np.mean(f.depth == 0) < 0.3
    # a very long sequence is produced lazily
    _, it = generate(SynthConfig(frames=100_000, **SMALL))
    assert next(it).index == 0


def test_determinism():
    kw = dict(frames=3, seed=11, camera="handheld", motion="moving", **SMALL)
    (ca, a), (cb, b) = _frames(**kw), _frames(**kw)
    assert ca.names == cb.names
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.depth, fb.depth)
        np.testing.assert_array_equal(fa.gt.label, fb.gt.label)
        for pa, pb in zip(fa.gt.objects, fb.gt.objects):
            np.testing.assert_array_equal(pa.T_cam_obj, pb.T_cam_obj)
    _, c = _frames(**{**kw, "seed": 12})
    assert not np.array_equal(a[0].rgb, c[0].rgb)


def test_labels_and_depth_agree_with_the_ground_truth_poses():
    cat, frames = _frames(frames=1, seed=4, objects=OBJECT_NAMES, camera="static", width=320, height=240)
    f = frames[0]
    K, label, depth = f.K, f.gt.label, f.depth
    H, W = label.shape
    seen = 0
    for pose in f.gt.objects:
        o = cat.by_name(pose.name)
        # model points project onto pixels of this object or of an occluding object
        p = transform_points(pose.T_cam_obj, o.points)
        uv = p @ K.T
        u, v = np.rint(uv[:, 0] / uv[:, 2]).astype(int), np.rint(uv[:, 1] / uv[:, 2]).astype(int)
        ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        hit = label[v[ok], u[ok]]
        assert np.mean(hit != 0) > 0.97, pose.name
        mask = label == o.index
        if mask.sum() < 50:
            continue
        seen += 1
        assert np.mean(hit == o.index) > 0.2, pose.name
        # measured depth at this object's pixels lies on its posed model (median < 1 cm)
        vv, uu = np.nonzero(mask & (depth > 0))
        z = depth[vv, uu].astype(float)
        q = np.stack([(uu - K[0, 2]) / K[0, 0] * z, (vv - K[1, 2]) / K[1, 1] * z, z], 1)
        d = cKDTree(o.points).query(transform_points(invert_T(pose.T_cam_obj), q))[0]
        assert np.median(d) < 0.01, (pose.name, np.median(d))
        # and the label region is where the projected points are
        assert np.mean(mask[v[ok], u[ok]] | (hit != 0)) > 0.97
    assert seen >= 4


def test_handheld_camera_moves_a_few_mm_per_frame_and_looks_at_the_scene():
    for seed in range(3):
        _, frames = _frames(frames=25, seed=seed, camera="handheld", width=32, height=24)
        T = np.stack([f.gt.T_world_cam for f in frames])
        step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
        assert 0.001 <= step.mean() <= 0.003, step.mean()
        assert step.max() < 0.004
        R_rel = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])
        angle = np.degrees(np.arccos(np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        assert angle.max() < 1.0
        # the objects stay in front of the camera at 0.5 - 1.2 m
        for f in frames:
            t = np.array([p.T_cam_obj[:3, 3] for p in f.gt.objects])
            assert np.all(t[:, 2] > 0.3) and 0.5 <= np.linalg.norm(t.mean(0)) <= 1.2


def test_orbit_and_static_paths():
    centre = np.array([0.02, -0.01, 0.06])
    T = camera_path("orbit", np.random.default_rng(0), 200, 30.0, centre)
    off = T[:, :3, 3] - centre
    r, h = np.linalg.norm(off[:, :2], axis=1), off[:, 2]
    assert np.ptp(r) < 1e-9 and np.ptp(h) < 1e-9
    step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    assert 0.0015 <= step.min() and step.max() <= 0.003
    fwd = T[:, :3, 2]
    to_c = -off / np.linalg.norm(off, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", fwd, to_c) > 0.9999)
    assert np.allclose(np.einsum("nij,nik->njk", T[:, :3, :3], T[:, :3, :3]), np.eye(3))
    S = camera_path("static", np.random.default_rng(0), 5, 30.0, centre)
    assert np.all(S == S[0])


def test_moving_objects_move_in_the_world_and_static_ones_stay():
    _, frames = _frames(frames=12, seed=3, objects=("box", "can", "mug", "bowl"), motion="moving",
                        camera="handheld", width=32, height=24)
    world = np.array([[f.gt.T_world_cam @ p.T_cam_obj for p in f.gt.objects] for f in frames])  # (N, O, 4, 4)
    travel = np.linalg.norm(world[-1, :, :3, 3] - world[0, :, :3, 3], axis=1)
    step = np.linalg.norm(np.diff(world[:, :, :3, 3], axis=0), axis=2)
    spread = np.abs(world - world[0]).max(axis=(0, 2, 3))
    moving = spread > 1e-6
    assert 1 <= moving.sum() <= 2
    assert np.all(spread[~moving] < 1e-9)
    assert np.all(travel[moving] > 0.003) and step.max() < 0.008
    assert np.all(np.abs(world[:, :, 2, 3] - world[0, :, 2, 3]) < 1e-9)   # they stay on the table
    _, still = _frames(frames=4, seed=3, objects=("box", "can"), motion="static", width=32, height=24)
    w = np.array([[f.gt.T_world_cam @ p.T_cam_obj for p in f.gt.objects] for f in still])
    assert np.abs(w - w[0]).max() < 1e-9


def test_objects_do_not_interpenetrate():
    from recordings.synth.scene import _overlap
    for seed in range(4):
        cat, it = generate(SynthConfig(frames=1, seed=seed, objects=OBJECT_NAMES, motion="moving", **SMALL))
        f = next(it)
        world = [f.gt.T_world_cam @ p.T_cam_obj for p in f.gt.objects]
        feet = []
        for T, o in zip(world, cat):
            m = object_model(o.name)
            assert abs(T[2, 3] + m.z_min) < 1e-9 and abs(T[2, 2] - 1) < 1e-9   # standing on z = 0
            feet.append(transform_points(T, np.c_[m.footprint, np.zeros(len(m.footprint))])[:, :2])
        for a, b in itertools.combinations(feet, 2):
            assert not _overlap(a, b, 0.0)


@pytest.mark.parametrize("field, value, words", [
    ("camera", "drone", ["camera", "handheld", "orbit", "static"]),
    ("motion", "fast", ["motion", "static", "moving"]),
    ("objects", ("box", "banana"), ["objects", "banana", "drill"]),
    ("objects", ("box", "box"), ["objects"]),
    ("objects", (), ["objects"]),
    ("frames", 0, ["frames"]),
    ("frames", 2.5, ["frames"]),
    ("width", -640, ["width"]),
    ("height", 0, ["height"]),
    ("fps", 0.0, ["fps"]),
    ("seed", -1, ["seed"]),
    ("start_stamp_ns", -5, ["start_stamp_ns"]),
])
def test_bad_config_values_raise_recording_errors_naming_the_field(field, value, words):
    with pytest.raises(RecordingError) as e:
        generate(SynthConfig(**{field: value}))
    for w in words:
        assert w in str(e.value)


def test_config_from_dict_rejects_unknown_keys():
    assert SynthConfig.from_dict({"frames": 5, "camera": "orbit"}) == SynthConfig(frames=5, camera="orbit")
    with pytest.raises(RecordingError, match="cammera"):
        SynthConfig.from_dict({"cammera": "orbit"})


def test_flat_clutter_lies_on_the_table_as_background_and_leaves_other_scenes_unchanged():
    """SynthConfig.flat_clutter: slabs (keyboards, books, mats) lie flat on the table, are
    background in the label image and no ground-truth object; 0 (the default) renders every
    seed as before."""
    from recordings.synth.generator import _flat_clutter
    seed = next(s for s in range(40) if len(_flat_clutter(SynthConfig(seed=s, flat_clutter=3))) >= 2)
    base = dict(frames=1, seed=seed, depth_noise=False, camera="static", **SMALL)
    _, [plain] = _frames(**base)
    _, [again] = _frames(**base, flat_clutter=0)
    assert np.array_equal(plain.rgb, again.rgb) and np.array_equal(plain.depth, again.depth)
    cat, [cluttered] = _frames(**base, flat_clutter=3)
    assert [o.name for o in cluttered.gt.objects] == [o.name for o in plain.gt.objects]
    assert set(np.unique(cluttered.gt.label)) <= {0} | {o.index for o in cat}

    def background_above_table(f, lo, hi):
        """Background pixels whose surface stands lo..hi metres above the table top (world z)."""
        v, u = np.nonzero((f.gt.label == 0) & (f.depth > 0))
        z = f.depth[v, u].astype(float)
        q = np.stack([(u - f.K[0, 2]) / f.K[0, 0] * z, (v - f.K[1, 2]) / f.K[1, 1] * z, z], 1)
        w = transform_points(f.gt.T_world_cam, q)
        return int(((w[:, 2] > lo) & (w[:, 2] < hi) & (np.abs(w[:, :2]) < 0.6).all(axis=1)).sum())

    assert background_above_table(cluttered, 0.008, 0.045) > 100          # the slabs are seen, as background
    assert background_above_table(plain, 0.008, 0.045) < 10


def test_flat_clutter_patterns():
    from recordings.synth.objects import flat_clutter
    rng = np.random.default_rng(0)
    keys = flat_clutter((0.4, 0.15, 0.03), "keys", rng)
    assert keys.index == 0 and keys.z_min == pytest.approx(-0.015)
    top = keys.normals[:, 2] > 0.5
    side = np.median(keys.colors[~top].astype(float), axis=0)      # the body: one colour and a little value noise
    assert np.abs(keys.colors[~top] - side).max() <= 0.2 * side.max() + 2
    far = np.abs(keys.colors[top] - side).max(axis=1) > 0.5 * side.max()
    assert 0.2 < far.mean() < 0.9                                  # keys on the body's top
    with pytest.raises(RecordingError, match="pattern 'bogus'"):
        flat_clutter((0.2, 0.1, 0.02), "bogus", rng)
