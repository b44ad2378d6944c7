import json

import numpy as np
import pytest

from evaluation.format import format_report, json_report
from evaluation.summary import report
from pipeline.evaluate import collect, evaluate
from recordings import ros2_msgs as M, topics
from recordings.writer import RecordingWriter
from tests.helpers import make_frames, tiny_catalogue


def smooth_frames(n=30):
    """Static objects, smoothly moving camera: GT poses vary slowly (for jitter/lag)."""
    frames = make_frames(n)
    for i, f in enumerate(frames):
        for k, o in enumerate(f.gt.objects):
            T = np.eye(4)
            T[:3, 3] = [0.1 * k + 0.002 * i, 0.05 * np.sin(i / 5), 0.8]
            o.T_cam_obj = T
        f.gt.T_world_cam = np.eye(4)
        f.gt.T_world_cam[:3, 3] = [-0.002 * i, -0.05 * np.sin(i / 5), 0]
    return frames


@pytest.fixture
def gt_file(tmp_path):
    frames = smooth_frames()
    p = tmp_path / "gt.mcap"
    with RecordingWriter(p, tiny_catalogue()) as w:
        for f in frames:
            w.write_frame(f)
    return p, frames


def write_result(path, frames, pose_fn):
    with RecordingWriter(path) as w:
        for f in frames:
            dets = []
            for o in f.gt.objects:
                T = pose_fn(f, o)
                if T is not None:
                    dets.append({"name": o.name, "T": T, "score": 0.9, "id": o.name})
            for topic in (topics.ESTIMATES, topics.TRACKS):
                w.write(topic, M.DETECTION3D_ARRAY, M.detection3d_array_msg(f.stamp_ns, "cam", dets), f.stamp_ns)


def test_perfect_result_scores_100(gt_file, tmp_path):
    gt, frames = gt_file
    write_result(tmp_path / "r.mcap", frames, lambda f, o: o.T_cam_obj)
    r = evaluate(str(gt), str(tmp_path / "r.mcap"))
    for src in ("estimates", "tracks"):
        m = r["all"][src]
        assert m["adds_auc"] == pytest.approx(100) and m["add_or_adds_auc"] == pytest.approx(100)
        assert m["below_2cm"] == 100 and m["missed"] == 0
        assert m["jitter_t_rms_mm"] == pytest.approx(0, abs=1e-6) and m["jitter_r_rms_deg"] == pytest.approx(0, abs=1e-4)
        assert m["world_spread_mm"] == pytest.approx(0, abs=1e-6)
        assert m["lag_frames"] == pytest.approx(0, abs=0.05)
    assert set(r) >= {"all", "alpha", "beta"}


def test_known_offset_and_misses(gt_file, tmp_path):
    """A constant 1 cm offset: ADD = 1 cm everywhere (AUC by hand), no jitter; a missing half counts inf."""
    gt, frames = gt_file
    off = np.eye(4)
    off[0, 3] = 0.01

    def pose(f, o):
        if o.name == "beta" and f.index % 2:
            return None
        return off @ o.T_cam_obj
    write_result(tmp_path / "r.mcap", frames, pose)
    r = evaluate(str(gt), str(tmp_path / "r.mcap"), smooth=False)
    a = r["alpha"]["estimates"]
    # n equal distances d: VOCap = (1 - d / 0.1) * 100 up to the right-endpoint step d_max / (0.1 n)
    assert a["add_auc"] == pytest.approx(90.0, abs=1.0)
    assert a["jitter_t_rms_mm"] == pytest.approx(0, abs=1e-6)
    b = r["beta"]["estimates"]
    assert b["missed"] == 15 and b["instances"] == 30
    assert b["adds_auc"] < 50
    allm = r["all"]["estimates"]
    assert allm["missed"] == 15 and allm["instances"] == 60


def test_shuffled_stamps_are_detected(gt_file, tmp_path):
    """Results whose poses belong to other stamps score worse and jitter more."""
    gt, frames = gt_file
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(frames))
    write_result(tmp_path / "ok.mcap", frames, lambda f, o: o.T_cam_obj)
    write_result(tmp_path / "sh.mcap", frames,
                 lambda f, o: next(p.T_cam_obj for p in frames[perm[f.index]].gt.objects if p.name == o.name))
    ok = evaluate(str(gt), str(tmp_path / "ok.mcap"), smooth=False)["all"]["estimates"]
    sh = evaluate(str(gt), str(tmp_path / "sh.mcap"), smooth=False)["all"]["estimates"]
    assert sh["add_auc"] < ok["add_auc"] - 5
    assert sh["jitter_t_rms_mm"] > 5 and ok["jitter_t_rms_mm"] < 1e-6


def test_json_keys_and_markdown(gt_file, tmp_path):
    gt, frames = gt_file
    write_result(tmp_path / "r.mcap", frames, lambda f, o: o.T_cam_obj)
    data = collect(str(gt), str(tmp_path / "r.mcap"))
    rep = report(data)
    js = json.loads(json.dumps(json_report(rep)))
    for key in ("all", "alpha"):
        for src in ("estimates", "tracks"):
            assert set(js[key][src]) >= {"adds_auc", "add_or_adds_auc", "add_auc", "below_2cm", "jitter_t_rms_mm",
                                         "jitter_r_rms_deg", "lag_frames", "missed"}
    text = format_report(rep)
    assert "| **All** |" in text and "Temporal stability" in text
    assert js["symmetric"] == ["beta"]


def test_eval_commands_on_synthetic_and_ycbv_sample(gt_file, tmp_path):
    import subprocess
    import sys
    from tests.helpers import YCBV
    gt, frames = gt_file
    write_result(tmp_path / "r.mcap", frames, lambda f, o: o.T_cam_obj)
    r = subprocess.run([sys.executable, "-m", "pipeline", "eval", str(gt), str(tmp_path / "r.mcap"),
                        "--json", str(tmp_path / "r.json"), "--plots", str(tmp_path / "plots")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "| **All** | 100.0 | 100.0 | 100.0" in r.stdout
    assert (tmp_path / "plots" / "accuracy_threshold.png").stat().st_size > 1000
    if not YCBV.is_dir():
        pytest.skip("no ycbv sample")
    r = subprocess.run([sys.executable, "-m", "pipeline", "eval", "ycbv", str(YCBV), "--videos", "0000-0001",
                        "--frames", "1:8", "--estimator", "oracle", "--in-process", "--json", str(tmp_path / "y.json")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "## video 0000" in r.stdout and "## video 0001" in r.stdout and "pooled" in r.stdout
    js = json.load(open(tmp_path / "y.json"))
    assert js["all"]["estimates"]["instances"] == 8 * 3 + 8 * 4   # 3 objects in 0000, 4 in 0001
    assert js["all"]["tracks"]["jitter_t_rms_mm"] < js["all"]["estimates"]["jitter_t_rms_mm"]


def test_offset_free_jitter_takes_out_a_constant_turn_but_not_shuffled_poses(gt_file, tmp_path):
    """Each estimate turned by the same 40 deg about the object's x axis: a steady but wrong pose.
    The field notes' jitter (RPE in the object frame) grows with the camera's motion; the
    offset-free jitter stays ~0. Shuffled stamps stay jittery in both."""
    from geometry.lie import so3_exp
    gt, frames = gt_file
    D = np.eye(4)
    D[:3, :3] = so3_exp([np.radians(40.0), 0, 0])
    write_result(tmp_path / "turned.mcap", frames, lambda f, o: o.T_cam_obj @ D)
    a = evaluate(str(gt), str(tmp_path / "turned.mcap"), smooth=False)["all"]["estimates"]
    assert a["jitter_t_rms_mm"] > 0.2
    assert a["jitter_t_offset_free_rms_mm"] < 1e-6 and a["jitter_r_offset_free_rms_deg"] < 1e-4
    perm = np.random.default_rng(0).permutation(len(frames))
    write_result(tmp_path / "sh.mcap", frames,
                 lambda f, o: next(p.T_cam_obj for p in frames[perm[f.index]].gt.objects if p.name == o.name))
    sh = evaluate(str(gt), str(tmp_path / "sh.mcap"), smooth=False)["all"]["estimates"]
    assert sh["jitter_t_offset_free_rms_mm"] > 5
