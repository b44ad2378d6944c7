"""checkpoint = "auto": the shipped model set whose objects cover the recording's catalogue."""
from pathlib import Path

import pytest

from pipeline.errors import PipelineError
from pipeline.model_choice import choose_model_set, find_model_sets, resolve_checkpoint

ROOT = Path(__file__).resolve().parents[1]


def _set(tmp_path, name, objects, pose="p.pt", seg=None):
    d = tmp_path / name
    d.mkdir(parents=True)
    lines = [f'pose = "{pose}"'] + ([f'segmentation = "{seg}"'] if seg else [])
    lines.append("objects = [" + ", ".join(f'"{o}"' for o in objects) + "]")
    (d / "manifest.toml").write_text("\n".join(lines) + "\n")
    return d


def test_shipped_sets_cover_ycbv_and_the_demo():
    sets = {s.name: s for s in find_model_sets([ROOT / "models"])}
    assert {"demo", "ycbv"} <= set(sets)
    assert len(sets["ycbv"].objects) == 21 and "025_mug" in sets["ycbv"].objects
    ycb = resolve_checkpoint("auto", "pose", str(ROOT), ["002_master_chef_can", "025_mug", "061_foam_brick"])
    assert ycb.endswith("models/ycbv/csa6d-ycbv.pt")
    assert resolve_checkpoint("auto", "segmentation", str(ROOT), ["009_gelatin_box"]).endswith("models/ycbv/seg-ycbv-textured.pt")
    demo = resolve_checkpoint("auto", "pose", str(ROOT), ["box", "can", "mug"])
    assert demo.endswith("models/demo/csa6d-small.pt")
    assert resolve_checkpoint("auto", "segmentation", str(ROOT), ["box"]).endswith("models/demo/seg-small.pt")


def test_a_pinned_checkpoint_is_used_as_given(tmp_path):
    assert resolve_checkpoint("models/demo/csa6d-small.pt", "pose", str(ROOT), ["025_mug"]) == \
        str(ROOT / "models" / "demo" / "csa6d-small.pt")
    assert resolve_checkpoint("/abs/x.pt", "pose", str(ROOT), None) == "/abs/x.pt"


def test_smallest_covering_set_wins_and_partial_cover_warns(tmp_path, caplog):
    _set(tmp_path, "big", ["a", "b", "c", "d"])
    _set(tmp_path, "small", ["a", "b"], seg="s.pt")
    sets = find_model_sets([tmp_path])
    assert choose_model_set(sets, ["a"], "pose").name == "small"
    assert choose_model_set(sets, ["a", "c"], "pose").name == "big"
    assert choose_model_set(sets, ["a"], "segmentation").name == "small"     # only it has a segmentation network
    assert choose_model_set(sets, ["c", "x"], "pose").name == "big"
    assert "knows 1 of the recording's 2 objects" in caplog.text and "x" in caplog.text


def test_unknown_objects_get_a_clear_error(tmp_path):
    _set(tmp_path, "only", ["a", "b"])
    with pytest.raises(PipelineError, match=r"no shipped pose network knows any object.*\(zzz\).*only: a, b"):
        choose_model_set(find_model_sets([tmp_path]), ["zzz"], "pose")
    with pytest.raises(PipelineError, match="needs the recording's object catalogue"):
        resolve_checkpoint("auto", "pose", str(ROOT), None)


def test_bad_manifests_name_the_file_and_key(tmp_path):
    d = tmp_path / "bad"
    d.mkdir()
    (d / "manifest.toml").write_text('pose = "p.pt"\nobject = ["a"]\n')
    with pytest.raises(PipelineError, match=r"bad/manifest.toml: unknown key\(s\) object"):
        find_model_sets([tmp_path])
    (d / "manifest.toml").write_text('pose = "p.pt"\nobjects = []\n')
    with pytest.raises(PipelineError, match="manifest.toml: objects: expected a non-empty list"):
        find_model_sets([tmp_path])
