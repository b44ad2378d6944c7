"""The shipped YCB-Video models (models/ycbv) load and work on a real ycbv-sample frame."""
from pathlib import Path

import numpy as np
import pytest

from helpers import YCBV

ROOT = Path(__file__).resolve().parents[1]
POSE, SEG = ROOT / "models" / "ycbv" / "csa6d-ycbv.pt", ROOT / "models" / "ycbv" / "seg-ycbv.pt"
SEG_RGBD = ROOT / "models" / "ycbv" / "seg-ycbv-rgbd.pt"
pytestmark = pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/data/ycbv-sample missing")


@pytest.fixture(scope="module")
def frame():
    from recordings.convert_ycbv import read_ycbv_frame, ycbv_catalogue
    cat = ycbv_catalogue(str(YCBV))
    return cat, read_ycbv_frame(str(YCBV / "data" / "0001" / "000001"), cat)


def test_shipped_pose_model_estimates_a_real_frame(frame):
    from evaluation import metrics as M
    from csa6d.inference import Estimator
    cat, f = frame
    est = Estimator.from_checkpoint(POSE)
    assert est.names == cat.names and est.config.focal_px == pytest.approx(533.389)
    masks = {o.name: f.gt.label == cat.by_name(o.name).index for o in f.gt.objects}
    out = est.estimate(f.rgb, f.depth, f.K, masks)
    assert [e.name for e in out] == list(masks) and all(e.ok for e in out)
    gt = {o.name: o.T_cam_obj for o in f.gt.objects}
    d = [M.adds(e.T_cam_obj, gt[e.name], cat.by_name(e.name).points) for e in out]
    assert np.median(d) < 0.05, d                     # real frame, network alone (ADD-S, metres)
    for e in out:                                     # boxes in the frame's own 640x480 pixels
        assert e.box.bottom <= 480 and e.box.right <= 640 and e.n_points > 1000


def object_ious(cat, f, pred):
    """IoU of the predicted label with each ground-truth object of the frame."""
    out = []
    for o in f.gt.objects:
        k = cat.by_name(o.name).index
        gt = f.gt.label == k
        out.append(np.sum((pred == k) & gt) / np.sum((pred == k) | gt))
    return out


def test_shipped_rgbd_segmentation_uses_depth_on_a_real_frame(frame):
    """The default YCB segmentation (manifest.toml) sees colour and depth."""
    from csa6d.errors import InputError
    from csa6d.segmentation import Segmenter
    cat, f = frame
    seg = Segmenter.from_checkpoint(SEG_RGBD)
    assert seg.uses_depth and seg.names == cat.names
    with pytest.raises(InputError, match="depth"):
        seg.predict(f.rgb, f.K)
    pred = seg.predict(f.rgb, f.K, np.asarray(f.depth, np.float32))
    assert pred.shape == (480, 640)
    ious = object_ious(cat, f, pred)
    assert max(ious) > 0.05, ious


def test_shipped_segmentation_finds_objects_of_a_real_frame(frame):
    from csa6d.segmentation import Segmenter
    cat, f = frame
    seg = Segmenter.from_checkpoint(SEG)
    assert seg.names == cat.names and seg.focal_px == pytest.approx(533.389)
    pred = seg.predict(f.rgb, f.K)
    assert pred.shape == (480, 640) and pred.max() <= len(cat)
    # trained on renders only, it is weak on real frames (models/ycbv/README.md: mean IoU 0.04 over
    # ycbv-sample); what it must do: find some of this frame's objects where they are
    ious = object_ious(cat, f, pred)
    assert max(ious) > 0.05, ious


def test_holdout_pools_real_recordings_with_icp_and_groups(tmp_path):
    from csa6d.holdout import evaluate_recording, format_holdout
    from recordings.convert_ycbv import convert_ycbv
    paths = []
    for v in ("0000", "0001"):
        paths.append(str(tmp_path / f"{v}.mcap"))
        convert_ycbv(str(YCBV / "data" / v), paths[-1], frames="1:2")
    res = evaluate_recording(str(POSE), paths, str(SEG), icp={}, progress=False,
                             groups={"round": ["002_master_chef_can", "025_mug"]})
    assert res["frames"] == 4
    for key in ("gt", "gt_icp", "seg", "seg_icp"):
        rows = {r["object"]: r for r in res[key]}
        assert rows["All"]["n"] == 2 * 3 + 2 * 4                  # 3 objects in 0000, 4 in 0001
        assert rows["round"]["n"] == 4 and rows["025_mug"]["n"] == 2
    assert res["gt"][-1]["missing"] == 0
    assert set(res["iou"]) >= {"background", "025_mug", "003_cracker_box"}
    text = format_holdout(res)
    assert "ground-truth masks + ICP" in text and "| **round** |" in text


def test_bf16_estimates_stay_close_to_fp32(frame):
    """estimate.csa6d.precision = "bf16": the same masks give nearly the same poses (an object whose
    most confident point changes under bf16 may jump to another hypothesis: median, not max)."""
    from evaluation import metrics as M
    from csa6d.inference import Estimator
    from csa6d.segmentation import Segmenter
    cat, f = frame
    masks = {o.name: f.gt.label == cat.by_name(o.name).index for o in f.gt.objects}
    a = Estimator.from_checkpoint(POSE, seed=1).estimate(f.rgb, f.depth, f.K, masks)
    b = Estimator.from_checkpoint(POSE, seed=1, bf16=True).estimate(f.rgb, f.depth, f.K, masks)
    d = [M.adds(y.T_cam_obj, x.T_cam_obj, cat.by_name(x.name).points) for x, y in zip(a, b)]
    assert np.median(d) < 0.01 and np.mean(np.array(d) < 0.01) >= 0.5, d
    seg = Segmenter.from_checkpoint(SEG)
    p32 = seg.predict(f.rgb, f.K)
    seg.bf16 = True
    assert np.mean(seg.predict(f.rgb, f.K) == p32) > 0.97
