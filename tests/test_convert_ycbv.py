import cv2
import numpy as np
import pytest
import scipy.io

from recordings.convert_ycbv import SYMMETRIC_POSECNN, convert_ycbv, ycbv_catalogue
from recordings.errors import ConversionError
from recordings.reader import open_recording
from tests.helpers import YCBV

pytestmark = pytest.mark.skipif(not YCBV.is_dir(), reason="../shared/data/ycbv-sample missing")


@pytest.mark.parametrize("video", ["0000", "0001"])
def test_convert_and_read_back(tmp_path, video):
    vdir = YCBV / "data" / video
    out = tmp_path / f"{video}.mcap"
    n = convert_ycbv(str(vdir), str(out))
    assert n == 20
    rec = open_recording(out)
    names = rec.catalogue.names
    frames = list(rec.frames())
    assert len(frames) == 20
    for i, f in enumerate(frames, start=1):
        base = vdir / f"{i:06d}"
        meta = scipy.io.loadmat(str(base) + "-meta.mat")
        depth = cv2.imread(str(base) + "-depth.png", cv2.IMREAD_UNCHANGED) / float(meta["factor_depth"][0, 0])
        assert np.abs(f.depth - depth).max() <= 0.05e-3
        np.testing.assert_array_equal(f.gt.label, cv2.imread(str(base) + "-label.png", cv2.IMREAD_UNCHANGED))
        np.testing.assert_array_equal(f.rgb, cv2.imread(str(base) + "-color.png")[..., ::-1])
        np.testing.assert_allclose(f.K, meta["intrinsic_matrix"])
        cls = meta["cls_indexes"].ravel()
        assert [o.name for o in f.gt.objects] == [names[c - 1] for c in cls]
        for k, o in enumerate(f.gt.objects):
            # meta.mat rotations are orthonormal to ~1e-6 only; a quaternion is exactly orthonormal
            R = meta["poses"][:, :3, k]
            ortho_err = np.abs(R.T @ R - np.eye(3)).max()
            np.testing.assert_allclose(o.T_cam_obj[:3, :3], R, atol=max(2 * ortho_err, 1e-12))
            np.testing.assert_allclose(o.T_cam_obj[:3, 3], meta["poses"][:, 3, k], atol=1e-12)
        Tcw = np.vstack([meta["rotation_translation_matrix"], [0, 0, 0, 1]])
        np.testing.assert_allclose(f.gt.T_world_cam @ Tcw, np.eye(4), atol=2e-6)  # same orthonormality limit
    assert frames[1].stamp_ns - frames[0].stamp_ns == pytest.approx(1e9 / 30, abs=1)


def test_catalogue_symmetries_and_points():
    cat = ycbv_catalogue(str(YCBV))
    assert len(cat) == 21 and cat.by_index(1).name == "002_master_chef_can"
    assert {o.name for o in cat if o.symmetry.symmetric} == set(SYMMETRIC_POSECNN)
    assert cat.by_name("024_bowl").symmetry.kind == "continuous"
    pts = np.loadtxt(YCBV / "models" / "002_master_chef_can" / "points.xyz")
    np.testing.assert_array_equal(cat.by_name("002_master_chef_can").points, pts)
    assert 0.05 < cat.by_name("061_foam_brick").diameter < 0.15
    bop = ycbv_catalogue(str(YCBV), symmetry="bop")
    assert bop.by_name("002_master_chef_can").symmetry.symmetric


def test_frame_range_and_errors(tmp_path):
    out = tmp_path / "a.mcap"
    assert convert_ycbv(str(YCBV / "data" / "0000"), str(out), frames="3:5") == 3
    with pytest.raises(ConversionError, match="FIRST:LAST"):
        convert_ycbv(str(YCBV / "data" / "0000"), str(out), frames="abc")
    with pytest.raises(ConversionError, match="no NNNNNN-color.png"):
        convert_ycbv(str(YCBV / "models"), str(out))
