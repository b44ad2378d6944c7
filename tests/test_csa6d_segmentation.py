"""`csa6d train-seg` and the Segmenter API the pipeline uses."""
import numpy as np
import pytest
import torch

from csa6d.errors import CheckpointError
from evaluation.metrics import confusion, iou_from_confusion
from csa6d.segmentation import Segmenter, save_segmenter
from csa6d.segnet import SegNet, depth_features
from csa6d.training_config import TrainConfig, TrainConfigError
from pipeline.cli import main as cli_main
from tests.helpers import SYNTH_TRAIN_VAL_TOML, YCBV

needs_ycbv = pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/data/ycbv-sample missing")

NAMES = ["box", "can", "mug", "bowl", "block", "drill"]


def seg_config(tmp_path, data, epochs=1, extra=""):
    text = data + f"""
[run]
seed = 2
progress = false
threads = 1

[seg]
widths = [16, 16, 16, 16]
epochs = {epochs}
batch_size = 2
crop = [96, 128]
out = "{tmp_path / 'seg' / 'seg.pt'}"
{extra}
"""
    p = tmp_path / "seg.toml"
    p.write_text(text)
    return p


SYNTH = SYNTH_TRAIN_VAL_TOML


def test_segmenter_api_and_weights_only_checkpoint(tmp_path):
    torch.manual_seed(0)
    model = SegNet((16, 16, 16, 16), len(NAMES) + 1)
    save_segmenter(tmp_path / "s.pt", model, NAMES)
    raw = torch.load(tmp_path / "s.pt", weights_only=True)
    assert raw["names"] == NAMES
    seg = Segmenter.from_checkpoint(tmp_path / "s.pt", device="cpu")
    assert seg.names == NAMES
    rgb = np.random.default_rng(0).integers(0, 256, (120, 150, 3), dtype=np.uint8)   # not a multiple of 16
    label = seg.predict(rgb)
    assert label.shape == (120, 150) and label.dtype == np.uint8 and label.max() <= len(NAMES)
    masks = seg.masks(rgb)
    assert set(masks) <= set(NAMES)
    for name, m in masks.items():
        assert m.dtype == bool and np.array_equal(m, label == NAMES.index(name) + 1)
    with pytest.raises(CheckpointError):
        Segmenter.from_checkpoint(tmp_path / "missing.pt")


def test_loaded_segmenter_runs_channels_last_with_the_trained_network_s_results(tmp_path):
    """A checkpoint loaded for inference on CPU runs its convolutions channels-last and
    resizes its logits with the classes innermost; the labels and probabilities are those of
    the network as trained (NCHW, the module the training's validation wraps), up to rounding."""
    torch.manual_seed(1)
    model = SegNet((16, 16, 16, 16), len(NAMES) + 1)
    save_segmenter(tmp_path / "s.pt", model, NAMES, scale=0.5)          # logits resized 2x to the frame
    seg = Segmenter.from_checkpoint(tmp_path / "s.pt")
    ref = Segmenter(model, NAMES, 0.5)
    assert seg.channels_last and not ref.channels_last
    assert seg.model.down[0][0].weight.is_contiguous(memory_format=torch.channels_last)
    assert model.down[0][0].weight.is_contiguous()                      # the wrapped module is left as it was
    rgb = np.random.default_rng(1).integers(0, 256, (120, 150, 3), dtype=np.uint8)
    z = seg.logits(rgb, classes_innermost=True)
    assert z.shape == (len(NAMES) + 1, 120, 150) and z.stride(0) == 1   # a pixel's classes side by side
    P, P_ref = seg.probabilities(rgb), ref.probabilities(rgb)
    assert P.flags["C_CONTIGUOUS"] and P.shape == P_ref.shape
    np.testing.assert_allclose(P, P_ref, atol=1e-4)
    label, label_ref = seg.predict(rgb), ref.predict(rgb)
    top2 = np.sort(P_ref, axis=0)[-2:]
    clear = top2[1] - top2[0] > 1e-3                                     # no near tie the rounding could flip
    assert clear.mean() > 0.9 and np.array_equal(label[clear], label_ref[clear])
    assert np.array_equal(label[clear], P.argmax(axis=0)[clear])


def test_iou_ignores_classes_absent_from_ground_truth():
    gt = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([0, 3, 1, 1, 2, 0])
    iou = iou_from_confusion(confusion(pred, gt, 4))
    assert iou[1] == 1.0 and iou[2] == 0.5 and np.isnan(iou[3])


def test_train_seg_synthetic_smoke_and_resume(tmp_path):
    path = seg_config(tmp_path, SYNTH)
    assert cli_main(["train-seg", "--config", str(path)]) == 0
    out = tmp_path / "seg" / "seg.pt"
    seg = Segmenter.from_checkpoint(out)
    assert seg.names == NAMES
    assert seg.predict(np.zeros((120, 160, 3), np.uint8)).shape == (120, 160)
    log = (tmp_path / "seg" / "seg-log.csv").read_text().splitlines()
    assert len(log) == 2
    assert cli_main(["train-seg", "--config", str(path), "--set", "seg.epochs=2", "--resume"]) == 0
    log2 = (tmp_path / "seg" / "seg-log.csv").read_text().splitlines()
    assert log2[:2] == log and log2[2].startswith("2,")
    assert torch.load(tmp_path / "seg" / "seg-state.pt", weights_only=True)["train"]["epoch"] == 2


@needs_ycbv
def test_train_seg_ycbv_sample_smoke(tmp_path):
    data = f"""
[[data.train]]
kind = "ycbv"
paths = ["{YCBV}"]
max_frames = 2
"""
    path = seg_config(tmp_path, data)
    assert cli_main(["train-seg", "--config", str(path)]) == 0
    seg = Segmenter.from_checkpoint(tmp_path / "seg" / "seg.pt")
    assert len(seg.names) == 21 and seg.names[0] == "002_master_chef_can"


def test_train_seg_bad_key(tmp_path, capsys):
    path = seg_config(tmp_path, SYNTH, extra="widthz = [8]")
    with pytest.raises(TrainConfigError, match=r"seg\.widthz"):
        TrainConfig.from_toml(path)
    assert cli_main(["train-seg", "--config", str(path)]) == 2
    assert "seg.widthz" in capsys.readouterr().err


def test_depth_features_show_what_stands_out_of_a_plane():
    depth = np.full((120, 160), 1.0, np.float32)
    depth[40:80, 60:100] = 0.9            # a box 10 cm in front of a wall
    depth[0:5, 0:5] = 0.0                 # a hole
    f = depth_features(depth)
    assert f.shape == (3, 120, 160) and f.dtype == np.float32
    relief, disp, valid = f
    assert relief[60, 80] == pytest.approx(0.1 / 0.15, abs=0.05) and abs(relief[10, 10]) < 0.05
    assert disp[60, 80] == pytest.approx(0.5 / 0.9, abs=1e-3) and valid[2, 2] == 0 and relief[2, 2] == 0


def test_train_seg_with_depth_needs_depth_at_inference(tmp_path):
    path = seg_config(tmp_path, SYNTH, extra="depth = true")
    assert cli_main(["train-seg", "--config", str(path)]) == 0
    seg = Segmenter.from_checkpoint(tmp_path / "seg" / "seg.pt")
    assert seg.uses_depth and seg.model.in_channels == 6
    rgb = np.zeros((120, 160, 3), np.uint8)
    assert seg.predict(rgb, depth=np.ones((120, 160), np.float32)).shape == (120, 160)
    from csa6d.errors import InputError
    with pytest.raises(InputError, match="uses depth"):
        seg.predict(rgb)
    # an RGB network starts an RGB-D one: its colour filters are copied, the depth filters start at 0
    rgb_net = SegNet((16, 16, 16, 16), len(NAMES) + 1)
    save_segmenter(tmp_path / "rgb.pt", rgb_net, NAMES)
    from csa6d.segmentation_train import _init_segnet
    net = SegNet((16, 16, 16, 16), len(NAMES) + 1, 6)
    _init_segnet(net, str(tmp_path / "rgb.pt"), NAMES, "cpu")
    w = net.state_dict()["down.0.0.weight"]
    assert torch.equal(w[:, :3], rgb_net.state_dict()["down.0.0.weight"]) and not w[:, 3:].any()
