"""`csa6d train`: config, datasets, augmentation, smoke runs, resume, determinism, overfitting."""
from pathlib import Path

import numpy as np
import pytest
import torch

from csa6d import augment as A
from csa6d.checkpoint import load_checkpoint
from csa6d.datasets import DatasetError, ObjectDataset, SynthSource, YcbvSource, merge_catalogues
from csa6d.errors import CSA6DError
from csa6d.inference import Estimator
from csa6d.train import make_batches, train
from csa6d.training_config import TrainConfig, TrainConfigError
from pipeline.cli import main as cli_main
from tests.helpers import SYNTH_TRAIN_VAL_TOML, YCBV

needs_ycbv = pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/data/ycbv-sample missing")

TINY_MODEL = """
[model]
preset = "small"
n_objects = {n}
n_points = 64
backbone_width = 16   # width 8 crashes torch 2.13 CPU backward with 2 threads (segfault in the conv backward)
norm_groups = 4
psp_channels = 32
up_channels = [16, 16, 16]
embed_dim = 8
geometry_channels = [8, 16]
global_channels = [32, 64]
head_widths = [32, 16]
refiner = {refiner}
refiner_global = [16, 32]
refiner_widths = [16]
"""

SYNTH_DATA = SYNTH_TRAIN_VAL_TOML + """
[data]
n_model_points = 32
"""


def write_config(tmp_path, data=SYNTH_DATA, n=6, refiner="false", run="", extra=""):
    lines = {"epochs": "1", "batch_size": "4", "seed": "3", "out_dir": f'"{tmp_path / "run"}"',
             "progress": "false", "tensorboard": "false", "threads": "1"}
    for line in run.splitlines():
        if line.strip():
            k, v = line.split("=", 1)
            lines[k.strip()] = v.strip()
    text = TINY_MODEL.format(n=n, refiner=refiner) + data + extra + "\n[run]\n" + "".join(
        f"{k} = {v}\n" for k, v in lines.items())
    path = tmp_path / "train.toml"
    path.write_text(text)
    return path


# --- configuration ------------------------------------------------------------------------------

def test_bad_key_is_refused_with_its_path(tmp_path):
    path = write_config(tmp_path, extra="[optim]\nlrr = 1e-3\n")
    with pytest.raises(TrainConfigError, match=r"optim\.lrr"):
        TrainConfig.from_toml(path)
    with pytest.raises(TrainConfigError, match=r"model\.backbone_widht"):
        TrainConfig.from_toml(write_config(tmp_path), ["model.backbone_widht=8"])
    with pytest.raises(TrainConfigError, match=r"data\.train\[0\]\.seedz"):
        TrainConfig.from_toml(write_config(tmp_path), ["data.train.seedz=[1]"])


def test_cli_reports_bad_key_and_bad_path_before_work(tmp_path, capsys):
    path = write_config(tmp_path)
    assert cli_main(["train", "--config", str(path), "--set", "run.epoch=3"]) == 2
    assert "run.epoch" in capsys.readouterr().err
    bad = write_config(tmp_path, data='[[data.train]]\nkind = "mcap"\npaths = ["/nonexistent/x.mcap"]\n')
    assert cli_main(["train", "--config", str(bad)]) == 2
    assert "/nonexistent/x.mcap" in capsys.readouterr().err
    assert not (tmp_path / "run" / "last.pt").exists()


def test_overrides_are_typed_and_config_round_trips(tmp_path):
    cfg = TrainConfig.from_toml(write_config(tmp_path), ["optim.lr=3e-4", "run.batch_size=2", "model.refiner=true"])
    assert cfg.optim.lr == 3e-4 and cfg.run.batch_size == 2 and cfg.model.refiner
    again = TrainConfig.from_dict(__import__("tomllib").loads(cfg.to_toml()))
    assert again.model == cfg.model and again.optim == cfg.optim and again.data == cfg.data


# --- augmentation -------------------------------------------------------------------------------

def test_augmentations_keep_shapes_and_bounds():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (40, 80, 3), dtype=np.uint8)
    out = A.colour_jitter(rgb, rng)
    assert out.shape == rgb.shape and out.dtype == np.uint8 and not np.array_equal(out, rgb)
    noise = np.stack([A.translation_noise(rng, 0.03) for _ in range(200)])
    assert np.abs(noise).max() <= 0.03 and np.abs(noise).max() > 0.02
    mask = np.zeros((40, 80), bool)
    mask[5:35, 10:70] = True
    occ_mask = np.ones((20, 20), bool)
    new_rgb, new_mask = A.paste_occluder(rgb, mask, np.zeros((20, 20, 3), np.uint8), occ_mask, rng, 0.5, 10)
    assert new_mask.sum() < mask.sum() and (new_mask <= mask).all()
    assert (new_rgb[mask & ~new_mask] == 0).all()
    bg = A.random_background(rgb, mask, rng)
    assert np.array_equal(bg[mask], rgb[mask])


# --- datasets ------------------------------------------------------------------------------------

def test_synthetic_samples_match_inference_inputs():
    src = SynthSource([1], frames=1, width=160, height=120)
    ds = ObjectDataset([src], src.catalogue, n_points=64, n_model_points=32, colour_range="0-1")
    assert len(ds) >= 2
    rng = np.random.default_rng(0)
    s = ds.sample(0, rng, augment=False)
    h, w = ds.crop_shape(0)
    assert s.rgb.shape == (3, h, w) and s.points.shape == (64, 3) and s.choose.max() < h * w
    assert s.model_points.shape == (32, 3) and s.target.shape == (32, 3)
    # without noise the target is the model posed by the ground truth, and the cloud lies on it
    R, t = s.T_cam_obj[:3, :3], s.T_cam_obj[:3, 3]
    assert np.allclose(s.target, s.model_points @ R.T + t, atol=1e-5)
    assert np.linalg.norm(s.points.mean(0) - t) < 0.2
    batches = make_batches(ds, 3, rng)
    assert sorted(i for b in batches for i in b) == list(range(len(ds)))
    assert all(len({ds.crop_shape(i) for i in b}) == 1 for b in batches)


@needs_ycbv
def test_ycbv_layout_source():
    src = YcbvSource(str(YCBV), max_frames=2)
    assert len(src.catalogue) == 21 and len(src.items) == 40
    frames = list(src.frames())
    assert len(frames) == 2 and frames[0].gt.objects and frames[0].gt.label is not None
    with pytest.raises(DatasetError, match="list file"):
        YcbvSource(str(YCBV), split="image_sets/train.txt")


def test_bop_and_mcap_sources_yield_samples(tmp_path):
    from csa6d.datasets import BopSource, McapSource
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    from tests.test_convert_bop import make_bop
    scene, models = make_bop(tmp_path)
    bop = BopSource([str(scene)], str(models))
    ds = ObjectDataset([bop], bop.catalogue, n_points=16, n_model_points=8, min_pixels=20)
    assert len(ds) == 3 and ds.sample(0, np.random.default_rng(0)).name == "obj_000002"
    cat, frames = generate(SynthConfig(frames=2, seed=4, width=160, height=120))
    with RecordingWriter(tmp_path / "s.mcap", cat) as w:
        for f in frames:
            w.write_frame(f)
    src = McapSource([str(tmp_path)])
    assert src.catalogue.names == cat.names
    ds = ObjectDataset([src], merge_catalogues([src.catalogue]), n_points=16, n_model_points=8)
    assert ds.n_frames == 2 and len(ds) >= 2
    with pytest.raises(DatasetError, match="no .mcap"):
        McapSource([str(tmp_path / "000048")])


def test_merge_catalogues_restricts_and_checks():
    src = SynthSource([1], frames=1, width=160, height=120)
    cat = merge_catalogues([src.catalogue], ["can", "mug"])
    assert cat.names == ["can", "mug"]
    with pytest.raises(DatasetError, match="teapot"):
        merge_catalogues([src.catalogue], ["teapot"])


# --- training runs -------------------------------------------------------------------------------

def test_synthetic_smoke_run_writes_loadable_checkpoint(tmp_path):
    cfg = TrainConfig.from_toml(write_config(tmp_path, run="max_steps = 2"))
    res = train(cfg)
    ck_path = tmp_path / "run" / "last.pt"
    raw = torch.load(ck_path, weights_only=True)
    assert raw["format"] == "csa6d-checkpoint"
    ck = load_checkpoint(ck_path)
    assert ck.catalogue.names == ["box", "can", "mug", "bowl", "block", "drill"]
    assert res.epochs_done == 1 and np.isfinite(res.last_val_dis)
    est = Estimator.from_checkpoint(ck_path)
    f = next(iter(SynthSource([5], frames=1, width=160, height=120).frames()))
    masks = {o.name: f.gt.label == ck.catalogue.by_name(o.name).index for o in f.gt.objects}
    out = est.estimate(f.rgb, f.depth, f.K, masks)
    assert any(e.ok for e in out)
    log = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert log[0].startswith("epoch,stage") and len(log) == 2


@needs_ycbv
def test_ycbv_sample_smoke_run_with_refiner_through_cli(tmp_path):
    data = f"""
[[data.train]]
kind = "ycbv"
paths = ["{YCBV}"]
max_frames = 2

[[data.val]]
kind = "ycbv"
paths = ["{YCBV}"]
videos = ["0001"]
max_frames = 1

[data]
n_model_points = 32
"""
    path = write_config(tmp_path, data=data, n=21, refiner="true", extra="[optim]\nrefine_epoch = 1\n",
                        run="epochs = 2\nmax_steps = 3")
    assert cli_main(["train", "--config", str(path)]) == 0
    ck = load_checkpoint(tmp_path / "run" / "last.pt")
    assert len(ck.catalogue) == 21 and ck.model.refiner is not None
    assert ck.extra["stage"] == "refine"
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]
    assert [r.split(",")[1] for r in rows] == ["pose", "refine"]
    Estimator.from_checkpoint(tmp_path / "run" / "last.pt")


def test_resume_continues_from_saved_epoch(tmp_path):
    path = write_config(tmp_path, run="epoch_samples = 4")
    train(TrainConfig.from_toml(path))
    first = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert len(first) == 2
    assert cli_main(["train", "--config", str(path), "--set", "run.epochs=2", "--resume"]) == 0
    rows = (tmp_path / "run" / "log.csv").read_text().splitlines()
    assert rows[:2] == first and rows[2].startswith("2,")
    state = torch.load(tmp_path / "run" / "state.pt", weights_only=True)
    assert state["train"]["epoch"] == 2
    with pytest.raises(CSA6DError, match="resume"):
        train(TrainConfig.from_toml(path, [f'run.out_dir="{tmp_path / "other"}"']), resume=True)


def test_two_seeded_runs_give_identical_weights(tmp_path):
    weights = []
    for k in range(2):
        d = tmp_path / f"r{k}"
        d.mkdir()
        cfg = TrainConfig.from_toml(write_config(d, run="max_steps = 2"))
        train(cfg)
        weights.append(torch.load(d / "run" / "last.pt", weights_only=True)["state_dict"])
    assert weights[0].keys() == weights[1].keys()
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])


def test_loss_decreases_on_tiny_overfit_set(tmp_path):
    data = """
[[data.train]]
kind = "synth"
seeds = [2]
frames = 1
width = 160
height = 120

[data]
n_model_points = 32
objects = ["box", "can", "mug", "bowl", "block", "drill"]
"""
    path = write_config(tmp_path, data=data, extra="[augment]\nenabled = false\n[optim]\nlr = 2e-3\n",
                        run="epochs = 16\nbatch_size = 8")
    res = train(TrainConfig.from_toml(path))
    losses = [r["train_loss"] for r in res.history]
    assert len(losses) == 16
    assert np.mean(losses[-3:]) < 0.7 * np.mean(losses[:3])


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).resolve().parents[1] / "configs").glob("*.toml")))
def test_every_shipped_training_config_loads(name):
    """configs/*.toml stay valid as the config code changes (paths need not exist to load)."""
    cfg = TrainConfig.from_toml(Path(__file__).resolve().parents[1] / "configs" / name)
    if "ycbv" in name and "seg" not in name:
        assert cfg.model.n_objects == 21 and cfg.model.focal_px > 0
    if name == "train-ycbv-full.toml":
        from csa6d.network import build_model
        assert sum(p.numel() for p in build_model(cfg.model).parameters()) == 23_639_707   # paper, 21 objects + refiner
