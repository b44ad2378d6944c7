"""CSA6D network: exact parameter counts, config handling, batching, attention, CLI."""
import subprocess
import sys

import numpy as np
import pytest
import torch

from csa6d.attention import AttentionModule, ChannelGate, SpatialGate
from csa6d.config import ModelConfig
from csa6d.errors import ConfigError
from csa6d.network import build_model
from csa6d.rotations import quat_multiply_wxyz, quat_wxyz_to_matrix
from csa6d.summary import count_parameters, parameter_table
from geometry.transforms import quat_wxyz_to_matrix as np_quat_to_matrix


def tiny_config(**kw) -> ModelConfig:
    base = dict(n_objects=3, n_points=64, backbone_width=8, norm_groups=4, psp_channels=32, up_channels=(16, 16, 16),
                embed_dim=8, geometry_channels=(8, 16), global_channels=(32, 64), head_widths=(32, 16),
                refiner_global=(16, 32), refiner_widths=(16,))
    base.update(kw)
    return ModelConfig.small(**base)


# --- parameter counts (docs/csa6d-architecture.md) ----------------------------------------------

@pytest.mark.parametrize("objects, refiner, channel, spatial, total", [
    (13, True, True, True, 23_624_227),
    (21, True, True, True, 23_639_707),
    (21, False, False, False, 21_449_056),
    (13, False, False, False, 21_440_800),
    (13, True, False, True, 23_374_923),
    (21, True, True, False, 23_639_691),
])
def test_paper_counts(objects, refiner, channel, spatial, total):
    cfg = ModelConfig.paper(n_objects=objects, refiner=refiner, channel_attention=channel, spatial_attention=spatial)
    model = build_model(cfg)
    assert count_parameters(model) == total
    assert count_parameters(model.pose.appearance) == 17_455_224
    if refiner:
        assert count_parameters(model.refiner) == {13: 1_934_107, 21: 1_941_331}[objects]


def test_paper_per_block_counts():
    model = build_model(ModelConfig.paper(n_objects=13, refiner=True))
    rows = {r.part: r.parameters for r in parameter_table(model)}
    assert rows["attention: channel block"] == 249_304
    assert rows["attention: spatial block"] == 16
    assert rows["appearance: ResNet-18 stem"] == 9_408
    assert rows["appearance: ResNet-18 layer4"] == 8_388_608
    assert rows["appearance: pyramid pooling"] == 3_671_040
    assert rows["appearance: classifier (unused)"] == 71_189
    assert rows["geometry + dense fusion"] == 675_904
    assert rows["total"] == 23_624_227
    assert model.config.fusion_dim == 1408


def test_small_preset_size():
    n = count_parameters(build_model(ModelConfig.preset("small", n_objects=6)))
    assert 300_000 < n < 2_000_000


# --- config ---------------------------------------------------------------------------------------

def test_config_dict_round_trip_and_presets():
    cfg = ModelConfig.small(n_objects=6, refiner=True)
    d = cfg.to_dict()
    assert isinstance(d["up_channels"], list)
    assert ModelConfig.from_dict(d) == cfg
    assert ModelConfig.from_dict({"preset": "small", "n_objects": 6, "refiner": True}) == cfg
    assert ModelConfig.preset("paper") == ModelConfig()


def test_config_rejects_unknown_and_bad_values(tmp_path):
    with pytest.raises(ConfigError, match=r"model\.n_object\b"):
        ModelConfig.from_dict({"n_object": 3})
    with pytest.raises(ConfigError, match="backbone_norm"):
        ModelConfig.from_dict({"backbone_norm": "layer"})
    with pytest.raises(ConfigError, match=r"model\.refiner"):
        ModelConfig.from_dict({"refiner": 1})
    with pytest.raises(ConfigError, match="spatial_kernel"):
        ModelConfig(spatial_kernel=4)
    with pytest.raises(ConfigError, match="preset"):
        ModelConfig.preset("huge")
    toml = tmp_path / "m.toml"
    toml.write_text('[model]\npreset = "small"\nn_objects = 4\nhead_widths = [64, 32]\n')
    assert ModelConfig.from_toml(toml) == ModelConfig.small(n_objects=4, head_widths=(64, 32))
    toml.write_text('[model]\nn_objects = 4\nwidth = 3\n')
    with pytest.raises(ConfigError, match=r"model\.width"):
        ModelConfig.from_toml(toml)


# --- batching -------------------------------------------------------------------------------------

def _inputs(sizes, objs, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = [torch.randn(3, h, w, generator=g) for h, w in sizes]
    points = torch.randn(len(sizes), n, 3, generator=g) * 0.05 + torch.tensor([0.0, 0.0, 0.8])
    choose = torch.stack([torch.randint(0, h * w, (n,), generator=g) for h, w in sizes])
    return rgb, points, choose, torch.tensor(objs)


def test_batched_forward_equals_per_sample_small_preset():
    torch.manual_seed(0)
    model = build_model(ModelConfig.small(n_objects=6)).eval()
    rgb, points, choose, obj = _inputs([(80, 80), (80, 120), (80, 80)], [4, 0, 2], 500)
    with torch.no_grad():
        batched = model(rgb, points, choose, obj)
        for i in range(3):
            single = model(rgb[i][None], points[i:i + 1], choose[i:i + 1], obj[i:i + 1])
            for a, b in zip(batched, single):
                torch.testing.assert_close(a[i:i + 1], b, atol=1e-5, rtol=1e-5)


def test_same_size_tensor_batch_and_object_slice():
    torch.manual_seed(1)
    cfg = tiny_config()
    model = build_model(cfg).eval()
    rgb, points, choose, obj = _inputs([(40, 40)] * 3, [2, 0, 1], 64, seed=3)
    with torch.no_grad():
        out = model(torch.stack(rgb), points, choose, obj)
        as_list = model(rgb, points, choose, obj)
        torch.testing.assert_close(out.trans, as_list.trans, atol=1e-5, rtol=1e-5)
        # the object slice of sample i is the slot obj[i] of the full head output
        emb = model.pose.embed(torch.stack(rgb), choose)
        feat = model.pose.attention(model.pose.fusion(points.transpose(1, 2), emb))
        full_t = model.pose.heads.translation(feat).view(3, cfg.n_objects, 3, 64)
        for i, k in enumerate(obj.tolist()):
            torch.testing.assert_close(out.trans[i], points[i] + full_t[i, k].T)
    assert out.quat_wxyz.shape == (3, 64, 4) and out.conf.shape == (3, 64) and out.emb.shape == (3, 8, 64)
    torch.testing.assert_close(out.quat_wxyz.norm(dim=2), torch.ones(3, 64))
    assert bool(((out.conf > 0) & (out.conf < 1)).all())


def test_refiner_outputs():
    model = build_model(tiny_config(refiner=True, refiner_attention=True)).eval()
    q, t = model.refine(torch.randn(2, 64, 3), torch.randn(2, 8, 64), torch.tensor([0, 2]))
    assert q.shape == (2, 4) and t.shape == (2, 3)
    torch.testing.assert_close(q.norm(dim=1), torch.ones(2))


# --- attention ----------------------------------------------------------------------------------

def test_attention_blocks():
    x = torch.rand(2, 32, 50)
    gate = ChannelGate(32, reduction=4)
    assert count_parameters(gate) == 32 * 8 + 8 + 8 * 32 + 32
    w = gate.weights(x)
    assert w.shape == (2, 32, 1) and bool(((w > 0) & (w < 1)).all())
    sg = SpatialGate(7).eval()
    assert count_parameters(sg) == 16 and sg.weights(x).shape == (2, 1, 50)
    assert count_parameters(SpatialGate(1, relu=True)) == 4
    with torch.no_grad():   # per point: relu'd map >= 0 -> weight >= 0.5
        assert bool((SpatialGate(3, relu=True).eval().weights(x) >= 0.5).all())
    off = AttentionModule(32, channel=False, spatial=False)
    assert torch.equal(off(x), x) and count_parameters(off) == 0


# --- rotations -------------------------------------------------------------------------------------

def test_torch_quaternions_match_numpy_reference():
    q = torch.randn(5, 4, dtype=torch.float64)
    R = quat_wxyz_to_matrix(q)
    for i in range(5):
        np.testing.assert_allclose(R[i].numpy(), np_quat_to_matrix(q[i].numpy()), atol=1e-12)
    a, b = q[0], q[1]
    torch.testing.assert_close(quat_wxyz_to_matrix(quat_multiply_wxyz(a, b)),
                               quat_wxyz_to_matrix(a) @ quat_wxyz_to_matrix(b))


# --- CLI --------------------------------------------------------------------------------------------

def test_cli_summary_prints_counts(capsys):
    from pipeline.cli import main
    assert main(["model", "summary", "--objects", "13", "--refiner"]) == 0
    out = capsys.readouterr().out
    assert "23,624,227" in out and "249,304" in out and "1,934,107" in out
    assert main(["model", "summary", "--objects", "21", "--no-attention"]) == 0
    assert "21,449,056" in capsys.readouterr().out.splitlines()[-1]
    assert main(["model", "summary", "--objects", "0"]) == 2
    assert "n_objects" in capsys.readouterr().err


def test_cli_import_is_light():
    code = "import sys, pipeline.cli as c; c.build_parser(); import csa6d, evaluation.metrics, csa6d.crops; " \
           "assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("channel, spatial, relu", [(True, True, False), (True, False, False), (False, True, True),
                                                    (False, False, False)])
@pytest.mark.parametrize("train", [False, True])
def test_factorised_heads_equal_reference(channel, spatial, relu, train):
    torch.manual_seed(2)
    model = build_model(tiny_config(channel_attention=channel, spatial_attention=spatial, spatial_relu=relu))
    model.train(train)
    g = torch.Generator().manual_seed(5)
    emb, points, obj = torch.randn(3, 8, 64, generator=g), torch.randn(3, 64, 3, generator=g), torch.tensor([1, 0, 2])
    ref = model.pose.predict_reference(emb, points, obj)
    fast = model.pose.predict_factorised(emb, points, obj)
    for a, b in zip(ref, fast):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("train", [False, True])
def test_embedding_at_the_chosen_pixels_equals_the_full_map_gathered(train):
    """PSPNet.at runs the last upsampling conv, the embedding conv and the log-softmax on the
    chosen pixels only: the same values (and, training, the same gradients) as the whole map
    gathered there, also at the crop's borders (the conv's zero padding)."""
    def gathered(emb, choose):         # (B, E, H, W) at flat pixel indices -> (B, E, N)
        flat = emb.flatten(2)
        return torch.gather(flat, 2, choose.unsqueeze(1).expand(-1, flat.shape[1], -1))
    torch.manual_seed(2)
    app = build_model(ModelConfig.small(n_objects=3)).pose.appearance
    app.train(train)
    h, w = 40, 56
    rgb = torch.randn(2, 3, h, w)
    choose = torch.randint(0, h * w, (2, 200))
    choose[0, :4] = torch.tensor([0, w - 1, (h - 1) * w, h * w - 1])       # the four corners
    choose[1, :2] = torch.tensor([w, 2 * w - 1])                          # left and right edges
    seed = torch.seed()
    torch.manual_seed(seed)                                               # the same dropout masks
    full = gathered(app(rgb), choose)
    torch.manual_seed(seed)
    at = app.at(rgb, choose)
    torch.testing.assert_close(at, full, atol=1e-4, rtol=1e-5)
    if train:
        g = torch.randn_like(full)
        grads = [torch.autograd.grad((out * g).sum(), app.up3.conv.weight)[0] for out in (full, at)]
        torch.testing.assert_close(grads[1], grads[0], atol=1e-4, rtol=1e-4)
    with pytest.raises(ValueError, match="outside"):
        app.at(rgb, torch.full((2, 3), h * w))


def test_frozen_appearance_branch_gives_the_same_embedding_and_is_dropped_by_training():
    """PSPNet.freeze_for_inference (what the Estimator does on CPU): the same embedding at
    any crop size, parameters and state dict values untouched (the convolution weights
    channels-last); train() or new weights drop it."""
    torch.manual_seed(3)
    model = build_model(ModelConfig.small(n_objects=3)).eval()
    app = model.pose.appearance
    n_params, state = count_parameters(model), {k: v.clone() for k, v in model.state_dict().items()}
    rgb, choose = torch.randn(2, 3, 48, 64), torch.randint(0, 48 * 64, (2, 100))
    with torch.no_grad():
        eager = app.at(rgb, choose)
        app.freeze_for_inference(torch.zeros(1, 3, 32, 32))
        assert "_frozen_half" in app.__dict__
        torch.testing.assert_close(app.at(rgb, choose), eager, atol=1e-5, rtol=1e-5)
    assert count_parameters(model) == n_params and set(model.state_dict()) == set(state)
    assert all(torch.equal(v, state[k]) for k, v in model.state_dict().items())      # the values; only the layout moved
    assert app.up2.conv.weight.is_contiguous(memory_format=torch.channels_last)      # as the crops are: no reorder per call
    model.train()
    assert "_frozen_half" not in app.__dict__
    model.eval()
    app.freeze_for_inference(torch.zeros(1, 3, 32, 32))
    with torch.no_grad():
        app.up2.conv.weight.mul_(0.5)
    model.load_state_dict(model.state_dict())
    assert "_frozen_half" not in app.__dict__
    with torch.no_grad():
        assert not torch.allclose(app.at(rgb, choose), eager)      # the new weights, not the frozen copy
