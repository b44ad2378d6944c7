"""Data path (crops), checkpoints and the Estimator on tiny synthetic frames."""
import numpy as np
import pytest
import torch

from csa6d.checkpoint import load_checkpoint, save_checkpoint
from csa6d.config import ModelConfig
from csa6d.crops import (Box, crop_box, normalise_rgb, prepare_crop, sample_farthest,
                         sample_uniform)
from csa6d.errors import CheckpointError, CSA6DError, TooFewPointsError, UnknownObjectError
from csa6d.inference import Estimate, Estimator
from csa6d.network import build_model
from geometry.camera import pixel_points
from recordings.catalogue import Catalogue, ObjectInfo, Symmetry

K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])
H, W = 120, 160


def tiny_config(**kw) -> ModelConfig:
    base = dict(n_objects=3, n_points=64, backbone_width=8, norm_groups=4, psp_channels=32, up_channels=(16, 16, 16),
                embed_dim=8, geometry_channels=(8, 16), global_channels=(32, 64), head_widths=(32, 16),
                refiner_global=(16, 32), refiner_widths=(16,))
    base.update(kw)
    return ModelConfig.small(**base)


def catalogue(n=3) -> Catalogue:
    rng = np.random.default_rng(0)
    sym = [Symmetry(), Symmetry("continuous", axis=(0, 0, 1)), Symmetry()]
    return Catalogue([ObjectInfo(i + 1, f"obj{i}", 0.1 + 0.01 * i, sym[i % 3],
                                 points=rng.normal(size=(50, 3)) * 0.03) for i in range(n)])


def frame():
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = (0.8 + 0.01 * rng.random((H, W))).astype(np.float32)
    masks = {}
    for name, (r0, r1, c0, c1) in {"obj0": (10, 40, 10, 50), "obj1": (50, 110, 70, 150), "obj2": (60, 90, 5, 40)}.items():
        m = np.zeros((H, W), bool)
        m[r0:r1, c0:c1] = True
        masks[name] = m
    return rgb, depth, masks


# --- crops ----------------------------------------------------------------------------------------

def _mask(r0, r1, c0, c1, shape=(480, 640)):
    m = np.zeros(shape, bool)
    m[r0:r1, c0:c1] = True
    return m


def test_crop_box_rounding_and_centre():
    b = crop_box(_mask(100, 140, 200, 241))               # 40 rows stay 40, 41 columns become 80
    assert (b.height, b.width) == (40, 80)
    assert (b.top, b.bottom) == (100, 140)
    assert b.left == 220 - 40 and b.right == 260           # centred on the mask's middle column
    assert crop_box(_mask(5, 6, 5, 6)) == Box(0, 40, 0, 40)  # at least 40, shifted inside the image


def test_crop_box_clamped_at_image_borders():
    b = crop_box(_mask(0, 70, 600, 640))                  # 70 -> 80 rows would start at -5
    assert (b.top, b.bottom, b.left, b.right) == (0, 80, 600, 640)
    b = crop_box(_mask(430, 480, 0, 10))                  # 50 -> 80 rows, pushed up from the bottom
    assert (b.top, b.bottom) == (400, 480)
    b = crop_box(_mask(0, 100, 0, 100, shape=(100, 100)))  # 100 -> 120 > image: whole image (multiple of 8)
    assert (b.height, b.width) == (96, 96) and b.top >= 0 and b.bottom <= 100


def test_backproject_and_sampling():
    depth = np.full((4, 4), 2.0)
    p = pixel_points(depth, np.array([[100.0, 0, 1], [0, 50.0, 2], [0, 0, 1]]), np.array([3]), np.array([2]))
    np.testing.assert_allclose(p, [[(2 - 1) * 2 / 100, (3 - 2) * 2 / 50, 2.0]])
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(sample_uniform(3, 7, rng), [0, 1, 2, 0, 1, 2, 0])
    s = sample_uniform(100, 10, rng)
    assert len(set(s)) == 10 and np.all(np.diff(s) > 0)
    line = np.stack([np.arange(11.0), np.zeros(11), np.zeros(11)], 1)
    f = sample_farthest(line, 3, np.random.default_rng(0))
    assert f[1] == np.argmax(np.abs(line[:, 0] - line[f[0], 0]))        # the farthest from the start
    gaps = np.abs(line[f][:, None, 0] - line[f][None, :, 0])[np.triu_indices(3, 1)]
    assert gaps.min() >= 4                                              # well spread over 0..10
    np.testing.assert_array_equal(sample_farthest(line[:2], 5, rng), [0, 1, 0, 1, 0])


def test_normalise_rgb_ranges():
    px = np.full((1, 1, 3), 255, np.uint8)
    np.testing.assert_allclose(normalise_rgb(px, "0-255")[:, 0, 0], (255 - np.array([0.485, 0.456, 0.406])) /
                               np.array([0.229, 0.224, 0.225]), rtol=1e-6)
    np.testing.assert_allclose(normalise_rgb(px, "0-1")[:, 0, 0], (1 - np.array([0.485, 0.456, 0.406])) /
                               np.array([0.229, 0.224, 0.225]), rtol=1e-6)


@pytest.mark.parametrize("sampling", ["uniform", "farthest"])
def test_prepare_crop_and_skipping(sampling):
    rgb, depth, masks = frame()
    c = prepare_crop(rgb, depth, K, masks["obj0"], n_points=64, sampling=sampling, name="obj0")
    assert c.rgb.shape == (3, c.box.height, c.box.width) and c.points.shape == (64, 3) and c.n_valid == 30 * 40
    rows, cols = np.divmod(c.choose, c.box.width)
    assert masks["obj0"][rows + c.box.top, cols + c.box.left].all()
    np.testing.assert_allclose(c.points[:, 2], depth[rows + c.box.top, cols + c.box.left], rtol=1e-6)
    # invalid depth is excluded; 49 valid pixels are skipped with a reason, 50 are enough
    m = np.zeros((H, W), bool)
    m[20:30, 20:30] = True                                 # 100 pixels
    d = depth.copy()
    d[20:30, 20:25] = 0.0
    d[29, 25] = np.nan                                     # 100 - 50 - 1 = 49 valid
    with pytest.raises(TooFewPointsError, match="49 mask pixels"):
        prepare_crop(rgb, d, K, m, n_points=64, sampling=sampling)
    d[29, 25] = 0.8
    assert prepare_crop(rgb, d, K, m, n_points=64, sampling=sampling).n_valid == 50


# --- checkpoints ----------------------------------------------------------------------------------

def test_checkpoint_round_trip(tmp_path):
    cfg = tiny_config(refiner=True)
    model = build_model(cfg)
    cat = catalogue()
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, cfg, cat, {"epoch": 3, "loss": np.float32(0.5), "hist": [1, 2], "a": np.ones(2)})
    raw = torch.load(path, weights_only=True)              # plain types only
    assert raw["catalogue"]["points"]["obj1"].dtype == torch.float32
    ck = load_checkpoint(path, expect_names=["obj0", "obj1", "obj2"], expect_config=cfg)
    assert ck.config == cfg and ck.catalogue.names == cat.names and not ck.model.training
    assert ck.catalogue.by_name("obj1").symmetry.kind == "continuous"
    assert ck.catalogue.by_name("obj2").diameter == pytest.approx(0.12)
    np.testing.assert_allclose(ck.catalogue.by_name("obj0").points, cat.by_name("obj0").points, rtol=1e-6)
    assert ck.extra["epoch"] == 3 and ck.extra["loss"] == pytest.approx(0.5) and ck.extra["hist"] == [1, 2]
    for k, v in model.state_dict().items():
        assert torch.equal(ck.model.state_dict()[k], v)


def test_checkpoint_mismatches_are_refused(tmp_path):
    cfg = tiny_config()
    model = build_model(cfg)
    path = tmp_path / "m.pt"
    with pytest.raises(CheckpointError, match="n_objects=3"):
        save_checkpoint(path, model, cfg, catalogue(2))
    with pytest.raises(CheckpointError, match="another config"):
        save_checkpoint(path, model, tiny_config(refiner=True), catalogue())
    with pytest.raises(CheckpointError, match="cannot be stored"):
        save_checkpoint(path, model, cfg, catalogue(), {"x": object()})
    save_checkpoint(path, model, cfg, catalogue())
    with pytest.raises(CheckpointError, match="expected \\[obj0, obj2, obj1\\]"):
        load_checkpoint(path, expect_names=["obj0", "obj2", "obj1"])
    with pytest.raises(CheckpointError, match="head_widths"):
        load_checkpoint(path, expect_config=tiny_config(head_widths=(32, 8)))
    raw = torch.load(path, weights_only=True)
    del raw["state_dict"]["pose.heads.rotation.0.weight"]
    torch.save(raw, path)
    with pytest.raises(CheckpointError, match="missing keys pose.heads.rotation.0.weight"):
        load_checkpoint(path)
    raw["model_config"]["bogus"] = 1
    torch.save(raw, path)
    with pytest.raises(CSA6DError, match="model_config.bogus"):
        load_checkpoint(path)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path / "junk.pt")
    with pytest.raises(CheckpointError, match="no such"):
        load_checkpoint(tmp_path / "none.pt")


# --- estimator ------------------------------------------------------------------------------------

def _is_rigid(T):
    R = T[:3, :3]
    return (T.shape == (4, 4) and T.dtype == np.float64 and np.allclose(R.T @ R, np.eye(3), atol=1e-9)
            and np.isclose(np.linalg.det(R), 1.0) and np.allclose(T[3], [0, 0, 0, 1]))


@pytest.mark.parametrize("refiner", [False, True])
def test_estimator_shapes_rigid_and_batching(refiner, tmp_path):
    torch.manual_seed(0)
    cfg = tiny_config(refiner=refiner)
    model = build_model(cfg)
    rgb, depth, masks = frame()
    tiny = np.zeros((H, W), bool)
    tiny[0:5, 150:155] = True                              # 25 pixels: skipped
    masks = {"obj1": masks["obj1"], "obj2": tiny, "obj0": masks["obj0"]}
    est = Estimator(model, ["obj0", "obj1", "obj2"], seed=3)
    out = est.estimate(rgb, depth, K, masks)
    assert [e.name for e in out] == ["obj1", "obj2", "obj0"]
    assert isinstance(out[0], Estimate)
    ok = [e for e in out if e.ok]
    assert len(ok) == 2 and out[1].T_cam_obj is None and "25 mask pixels" in out[1].skipped_reason
    assert out[1].n_points == 25
    for e in ok:
        assert _is_rigid(e.T_cam_obj) and 0 < e.confidence < 1 and e.n_points > 0
    assert est.refine_iterations == (2 if refiner else 0)
    # several objects in one forward equal one object per forward (same sampling sequence)
    one = Estimator(model, ["obj0", "obj1", "obj2"], seed=3)
    singles = [one.estimate(rgb, depth, K, {k: v})[0] for k, v in masks.items()]
    for a, b in zip(out, singles):
        assert a.skipped_reason == b.skipped_reason
        if a.ok:
            np.testing.assert_allclose(a.T_cam_obj, b.T_cam_obj, atol=1e-5)
            assert a.confidence == pytest.approx(b.confidence, abs=1e-6)
    # from a checkpoint
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, cfg, catalogue())
    loaded = Estimator.from_checkpoint(path, seed=3)
    again = loaded.estimate(rgb, depth, K, masks)
    np.testing.assert_allclose(again[0].T_cam_obj, out[0].T_cam_obj, atol=1e-6)
    with pytest.raises(UnknownObjectError, match="nope"):
        loaded.estimate(rgb, depth, K, {"nope": masks["obj0"]})


@pytest.mark.parametrize("refiner", [False, True])
def test_warm_up_leaves_sampling_and_results_as_they_were(refiner):
    torch.manual_seed(0)
    model = build_model(tiny_config(refiner=refiner))
    rgb, depth, masks = frame()
    warm, cold = (Estimator(model, ["obj0", "obj1", "obj2"], seed=3) for _ in range(2))
    warm.warm_up()
    assert warm.rng.bit_generator.state == cold.rng.bit_generator.state
    for a, b in zip(warm.estimate(rgb, depth, K, masks), cold.estimate(rgb, depth, K, masks)):
        assert a.ok and b.ok
        np.testing.assert_allclose(a.T_cam_obj, b.T_cam_obj, atol=1e-6)
        assert a.confidence == pytest.approx(b.confidence, abs=1e-6)


def test_estimator_bf16_runs():
    model = build_model(tiny_config())
    rgb, depth, masks = frame()
    out = Estimator(model, ["obj0", "obj1", "obj2"], bf16=True).estimate(rgb, depth, K, masks)
    assert all(e.ok and _is_rigid(e.T_cam_obj) for e in out)


def test_focal_px_resizes_frames_to_the_training_focal_length():
    """A network trained at fx = 200 px sees a 2x frame (fx = 400 px) exactly as the 1x frame."""
    from csa6d.rescale import frame_scale, scale_intrinsics
    torch.manual_seed(0)
    model = build_model(tiny_config(focal_px=200.0))
    rgb, depth, masks = frame()
    big = lambda a: np.repeat(np.repeat(a, 2, axis=0), 2, axis=1)
    K2 = scale_intrinsics(K, 2.0, 2.0)
    assert frame_scale(200.0, K2) == 0.5 and frame_scale(200.0, K) == 1.0 and frame_scale(0.0, K2) == 1.0
    small = Estimator(model, ["obj0", "obj1", "obj2"], seed=5).estimate(rgb, depth, K, masks)
    large = Estimator(model, ["obj0", "obj1", "obj2"], seed=5).estimate(
        big(rgb), big(depth), K2, {k: big(m) for k, m in masks.items()})
    for a, b in zip(small, large):
        assert a.ok and b.ok
        np.testing.assert_allclose(b.T_cam_obj, a.T_cam_obj, atol=1e-6)
        assert b.n_points == 4 * a.n_points                       # counted in the frame's own pixels
        assert (b.box.top, b.box.left, b.box.height) == (2 * a.box.top, 2 * a.box.left, 2 * a.box.height)
    with pytest.raises(Exception, match="focal_px"):
        tiny_config(focal_px=-1.0)
