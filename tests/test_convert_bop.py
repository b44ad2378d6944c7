import json

import cv2
import numpy as np
import pytest
import trimesh

from recordings.convert_bop import convert_bop
from recordings.errors import ConversionError
from recordings.reader import open_recording


def make_bop(tmp_path):
    scene, models = tmp_path / "000048", tmp_path / "models"
    for d in ("rgb", "depth", "mask_visib"):
        (scene / d).mkdir(parents=True)
    models.mkdir()
    box = trimesh.creation.box(extents=(100.0, 60.0, 40.0))  # millimetres
    box.export(models / "obj_000002.ply")
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    json.dump({"2": {"diameter": 124.0, "symmetries_discrete": [flip.ravel().tolist()]}},
              open(models / "models_info.json", "w"))
    rng = np.random.default_rng(0)
    cams, gts = {}, {}
    for im in range(3):
        rgb = rng.integers(0, 256, (30, 40, 3), dtype=np.uint8)
        cv2.imwrite(str(scene / "rgb" / f"{im:06d}.png"), rgb[..., ::-1])
        raw = rng.integers(4000, 9000, (30, 40)).astype(np.uint16)
        cv2.imwrite(str(scene / "depth" / f"{im:06d}.png"), raw)
        mask = np.zeros((30, 40), np.uint8)
        mask[5:15, 10:20] = 255
        cv2.imwrite(str(scene / "mask_visib" / f"{im:06d}_000000.png"), mask)
        cams[str(im)] = {"cam_K": [500.0, 0, 20, 0, 500.0, 15, 0, 0, 1], "depth_scale": 0.1}
        gts[str(im)] = [{"obj_id": 2, "cam_R_m2c": np.eye(3).ravel().tolist(), "cam_t_m2c": [10.0, -20.0, 700.0 + im]}]
    json.dump(cams, open(scene / "scene_camera.json", "w"))
    json.dump(gts, open(scene / "scene_gt.json", "w"))
    return scene, models


def test_bop_scene_converts_in_metres(tmp_path):
    scene, models = make_bop(tmp_path)
    out = tmp_path / "bop.mcap"
    assert convert_bop(str(scene), str(out), str(models)) == 3
    rec = open_recording(out)
    obj = rec.catalogue.by_name("obj_000002")
    assert obj.index == 2 and obj.diameter == pytest.approx(0.124)
    assert obj.symmetry.kind == "discrete"
    assert np.abs(obj.points).max() == pytest.approx(0.05)
    frames = list(rec.frames())
    f = frames[2]
    np.testing.assert_allclose(f.gt.objects[0].T_cam_obj[:3, 3], [0.010, -0.020, 0.702], atol=1e-12)
    raw = cv2.imread(str(scene / "depth" / "000002.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(f.depth, raw * 0.1 / 1000.0, atol=1e-7)
    assert (f.gt.label[5:15, 10:20] == 2).all() and f.gt.label.sum() == 2 * 100
    np.testing.assert_allclose(f.K[0, 0], 500.0)


def test_bop_missing_files_are_named(tmp_path):
    scene, models = make_bop(tmp_path)
    (scene / "scene_gt.json").unlink()
    with pytest.raises(ConversionError, match="scene_gt.json"):
        convert_bop(str(scene), str(tmp_path / "x.mcap"), str(models))
