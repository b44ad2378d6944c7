"""Synthetic scenes from real meshes (recordings.synth.meshes): YCB-Video and BOP folders."""
import json
import logging
import shutil

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from recordings.synth import SynthConfig, generate
from recordings.synth.meshes import MAX_FACES_OFF_ATLAS, MeshError, faces_off_atlas, load_mesh_set
from geometry.transforms import invert_T, transform_points

from helpers import YCBV

pytestmark = pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/data/ycbv-sample missing")

TEXTURED, PLAIN = "003_cracker_box", "025_mug"   # one with a texture_map.png that fits its UVs, one without
MISFIT = "004_sugar_box"                          # given an atlas of another UV unwrap in the copy


def _ycb_folder(tmp_path, names=(TEXTURED, PLAIN), name="models"):
    """Copies of ycbv-sample's models: PLAIN without its texture (file and map_Kd line), MISFIT
    with an atlas painted only where its UVs are not (the case of a texture of another unwrap)."""
    import cv2
    root = tmp_path / name
    root.mkdir()
    for n in names:
        shutil.copytree(YCBV / "models" / n, root / n)
        (root / n).chmod(0o755)
        for f in (root / n).iterdir():
            f.chmod(0o644)
        if n == PLAIN:
            (root / n / "texture_map.png").unlink()
            mtl = root / n / "textured_simple.obj.mtl"
            mtl.write_text("".join(l for l in mtl.read_text().splitlines(True) if not l.strip().startswith("map_Kd")))
        if n == MISFIT:
            m = trimesh.load(str(root / n / "textured_simple.obj"), force="mesh", process=False)
            atlas = np.full((256, 256, 3), 150, np.uint8)
            uv = np.asarray(m.visual.uv)
            rows = np.minimum(((1 - np.mod(uv[:, 1], 1)) * 256).astype(int), 255)
            cols = np.minimum((np.mod(uv[:, 0], 1) * 256).astype(int), 255)
            used = np.zeros((256, 256), np.uint8)
            used[rows, cols] = 1
            atlas[cv2.dilate(used, np.ones((25, 25), np.uint8)) > 0] = 0        # black where this mesh's UVs land
            cv2.imwrite(str(root / n / "texture_map.png"), atlas)
    return root


def _surface_distance(frame, catalogue, mesh_set):
    """Median distance (m) of each object's back-projected depth to its posed mesh surface."""
    K, label, depth = frame.K, frame.gt.label, frame.depth
    out = {}
    for pose in frame.gt.objects:
        mask = (label == catalogue.by_name(pose.name).index) & (depth > 0)
        if mask.sum() < 30:
            continue
        v, u = np.nonzero(mask)
        z = depth[v, u].astype(float)
        q = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)
        m = mesh_set.model(pose.name)
        surface = trimesh.sample.sample_surface(trimesh.Trimesh(m.vertices, m.faces, process=False), 40000, seed=0)[0]
        d = cKDTree(surface).query(transform_points(invert_T(pose.T_cam_obj), q))[0]
        out[pose.name] = float(np.median(d))
    return out


def test_ycb_meshes_render_with_consistent_ground_truth(tmp_path, caplog):
    models = _ycb_folder(tmp_path)
    with caplog.at_level(logging.WARNING):
        ms = load_mesh_set(str(models))
    assert ms.names == [TEXTURED, PLAIN] and ms.untextured == (PLAIN,)
    assert PLAIN in caplog.text and "randomised appearance" in caplog.text
    assert ms.model(TEXTURED).texture is not None and ms.model(PLAIN).texture is None
    cat, frames = generate(SynthConfig(frames=2, seed=3, width=160, height=120, models=str(models),
                                       depth_noise=False, distractors=1))
    assert cat.names == [TEXTURED, PLAIN]
    assert all(o.points is not None and len(o.points) > 2000 for o in cat)     # points.xyz
    frames = list(frames)
    seen = 0
    for f in frames:
        assert [o.name for o in f.gt.objects] == [TEXTURED, PLAIN]           # distractors are not ground truth
        assert set(np.unique(f.gt.label)) <= {0, 1, 2}
        dist = _surface_distance(f, cat, ms)
        seen += len(dist)
        for name, d in dist.items():
            assert d <= 0.002, (name, d)
    assert seen >= 3


def test_objects_rest_on_the_table_in_stable_poses(tmp_path):
    models = _ycb_folder(tmp_path)
    ms = load_mesh_set(str(models))
    lying = 0
    for seed in range(6):
        cat, frames = generate(SynthConfig(frames=1, seed=seed, width=64, height=48, models=str(models), distractors=0))
        f = next(frames)
        for pose in f.gt.objects:
            T_world_obj = f.gt.T_world_cam @ pose.T_cam_obj
            z = transform_points(T_world_obj, ms.model(pose.name).vertices)[:, 2]
            assert abs(z.min()) < 1e-6                                  # touches the table, not inside it
            up = T_world_obj[:3, :3].T @ np.array([0.0, 0.0, 1.0])     # world up in the model frame
            lying += abs(up[2]) < 0.9                                   # not the upright mesh z
    assert lying >= 1                                                   # stable poses other than upright occur


def test_textures_and_white_balance_make_the_image(tmp_path):
    models = _ycb_folder(tmp_path, names=(TEXTURED,))
    cat, frames = generate(SynthConfig(frames=1, seed=1, width=160, height=120, models=str(models), distractors=0,
                                       camera="static"))
    f = next(frames)
    m = f.gt.label == 1
    assert m.sum() > 200
    colours = f.rgb[m].reshape(-1, 3)
    assert colours.std(axis=0).mean() > 20            # a printed texture, not one flat colour


def test_a_colour_prior_dresses_untextured_objects_in_their_colours(tmp_path):
    """The mug (no texture) wears its known red in the share ``colour_prior`` of scenes."""
    models = _ycb_folder(tmp_path, names=(PLAIN,))
    prior = tmp_path / "colours.toml"
    prior.write_text(f"[{PLAIN}]\ncolours = [[185, 35, 40]]\n")
    red = []
    for share in (1.0, 0.0):
        hue_red = 0
        for seed in range(4):
            cfg = SynthConfig(frames=1, seed=seed, width=160, height=120, models=str(models), distractors=0,
                              camera="static", colours=str(prior), colour_prior=share)
            f = next(generate(cfg)[1])
            rgb = f.rgb[f.gt.label == 1].astype(float)
            r, g, b = np.median(rgb, axis=0)
            hue_red += r > 1.4 * g and r > 1.4 * b                    # a lit or shaded red, whatever the light
        red.append(hue_red)
    assert red[0] == 4 and red[1] <= 1                                  # always red with the prior; random without
    prior.write_text("[025_mugg]\ncolours = [[185, 35, 40]]\n")
    with pytest.raises(Exception, match="'025_mugg', not objects of"):
        generate(SynthConfig(frames=1, models=str(models), colours=str(prior)))
    prior.write_text(f"[{PLAIN}]\ncolours = [[185, 35]]\n")
    with pytest.raises(MeshError, match=r"colours.toml: 025_mug.colours: expected a list of \[r, g, b\]"):
        generate(SynthConfig(frames=1, models=str(models), colours=str(prior)))
    with pytest.raises(Exception, match="colours"):
        SynthConfig(colours=str(prior))                                  # a prior needs a models folder


def test_the_shipped_ycb_colour_prior_names_untextured_ycb_objects():
    from pathlib import Path
    from recordings.synth.meshes import load_colour_prior
    prior = load_colour_prior(str(Path(__file__).resolve().parents[1] / "configs" / "colours" / "ycbv.toml"))
    ms = load_mesh_set(str(YCBV / "models"))
    assert set(prior) <= set(ms.names) and len(prior) == 15      # (the sample's objects are all textured now)
    assert all(c.shape[1] == 3 and c.dtype == np.uint8 for c in prior.values())


def test_scene_objects_are_chosen_by_seed_and_unknown_names_refused(tmp_path):
    models = _ycb_folder(tmp_path)
    with pytest.raises(Exception, match="'nope' not in"):
        generate(SynthConfig(frames=1, models=str(models), objects=("nope",)))
    cat, frames = generate(SynthConfig(frames=1, seed=0, width=64, height=48, models=str(models)))
    assert {o.name for o in next(frames).gt.objects} == {TEXTURED, PLAIN}


def test_bad_mesh_folders_name_the_file(tmp_path, caplog):
    models = _ycb_folder(tmp_path)
    (models / PLAIN / "points.xyz").write_text("1 2\nthree four five\n")
    with pytest.raises(MeshError, match="points.xyz"):
        load_mesh_set(str(models))
    load_mesh_set.cache_clear()
    models = _ycb_folder(tmp_path, name="m2")
    (models / PLAIN / "textured_simple.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="textured_simple.obj: the mesh has no faces"):
        load_mesh_set(str(models))
    models = _ycb_folder(tmp_path, name="m3")
    (models / PLAIN / "textured_simple.obj").unlink()
    (models / PLAIN / "textured_simple.obj").mkdir()             # unreadable: a folder where the file should be
    with pytest.raises(MeshError, match="textured_simple.obj"):
        load_mesh_set(str(models))
    models = _ycb_folder(tmp_path, name="m4")
    (models / TEXTURED / "texture_map.png").write_bytes(b"not a png")
    with caplog.at_level(logging.WARNING):
        ms = load_mesh_set(str(models))
    assert "texture cannot be loaded" in caplog.text and "texture_map.png" in caplog.text
    assert ms.untextured == (TEXTURED, PLAIN)
    with pytest.raises(MeshError, match="not a folder"):
        load_mesh_set(str(tmp_path / "missing"))


def test_faces_off_atlas_counts_faces_on_the_empty_background():
    tex = np.zeros((100, 100, 3), np.uint8)
    tex[:50] = 200                                   # the upper half of the image is painted: v in (0.5, 1]
    uv = np.array([[0.2, 0.9], [0.3, 0.9], [0.25, 0.8], [0.2, 0.1], [0.3, 0.1], [0.25, 0.2]])
    faces = np.array([[0, 1, 2], [3, 4, 5], [0, 1, 2], [0, 1, 2]])
    assert faces_off_atlas(tex, uv, faces) == 0.25
    assert faces_off_atlas(np.full_like(tex, 90), uv, faces) == 0.0


def test_a_texture_of_another_unwrap_is_refused_with_a_warning(tmp_path, caplog):
    models = _ycb_folder(tmp_path, names=(TEXTURED, MISFIT))
    with caplog.at_level(logging.WARNING):
        ms = load_mesh_set(str(models))
    assert ms.untextured == (MISFIT,) and ms.model(MISFIT).texture is None
    assert f"{MISFIT}/texture_map.png" in caplog.text and "does not fit this mesh's UVs" in caplog.text
    assert "counts as untextured" in caplog.text
    from recordings.convert_ycbv import _load_obj
    assert _load_obj(str(models / MISFIT / "textured_simple.obj"))[2] is None       # no colours in catalogues
    assert _load_obj(str(models / TEXTURED / "textured_simple.obj"))[2] is not None
    import cv2
    tex = cv2.imread(str(models / TEXTURED / "texture_map.png"))
    m = trimesh.load(str(models / TEXTURED / "textured_simple.obj"), force="mesh", process=False)
    assert faces_off_atlas(tex, np.asarray(m.visual.uv), m.faces) < MAX_FACES_OFF_ATLAS


def test_bop_models_folder(tmp_path):
    models = tmp_path / "bop_models"
    models.mkdir()
    box = trimesh.creation.box((80.0, 50.0, 30.0))                    # millimetres, as BOP
    cyl = trimesh.creation.cylinder(radius=30.0, height=90.0, sections=32)
    box.export(models / "obj_000001.ply")
    cyl.export(models / "obj_000002.ply")
    info = {"1": {"diameter": float(np.linalg.norm([80, 50, 30]))},
            "2": {"diameter": float(np.hypot(60, 90)), "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}
    (models / "models_info.json").write_text(json.dumps(info))
    ms = load_mesh_set(str(models))
    assert ms.names == ["obj_000001", "obj_000002"]
    assert ms.catalogue.by_name("obj_000002").symmetry.kind == "continuous"
    assert abs(ms.model("obj_000001").vertices[:, 0].max() - 0.04) < 1e-9          # metres
    cat, frames = generate(SynthConfig(frames=1, seed=2, width=160, height=120, models=str(models),
                                       depth_noise=False, distractors=0))
    f = next(frames)
    dist = _surface_distance(f, cat, ms)
    assert dist and max(dist.values()) <= 0.002
