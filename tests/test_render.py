"""csa6d render: overlay video and PNG frames of a result."""
import subprocess
import sys

import cv2
import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.inprocess import run_inprocess
from pipeline.overlay import render_overlay
from tests.helpers import write_synth_recording


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    d = tmp_path_factory.mktemp("render")
    rec = write_synth_recording(d / "in.mcap", 8, 4, 160, 120)
    out = d / "out.mcap"
    run_inprocess(rec, str(out), load_config(overrides=["estimate.estimator=oracle"]))
    return rec, str(out)


def test_render_writes_the_frames_asked_for(result, tmp_path):
    rec, out = result
    n = render_overlay(out, rec, str(tmp_path / "o.mp4"), str(tmp_path / "png"), frames=(2, 5), progress=False)
    assert n == 4
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert [p.name for p in pngs] == ["000002.png", "000003.png", "000004.png", "000005.png"]
    img = cv2.imread(str(pngs[0]))
    assert img.shape == (120, 320, 3)                            # estimates | tracks
    cap = cv2.VideoCapture(str(tmp_path / "o.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
    cap.release()
    from recordings.reader import open_recording
    raw = cv2.cvtColor(next(iter(open_recording(rec).frames(2, 3))).rgb,
                       cv2.COLOR_RGB2BGR)
    assert np.mean(np.any(img[:, :160] != raw, axis=2)) > 0.01   # something was drawn


def test_render_cli_single_layout_and_errors(result, tmp_path):
    rec, out = result
    r = subprocess.run([sys.executable, "-m", "pipeline", "render", out, "--input", rec, "--png", str(tmp_path / "p"),
                        "--layout", "tracks", "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "p").glob("*.png"))) == 8
    assert cv2.imread(str(tmp_path / "p" / "000000.png")).shape == (120, 160, 3)
    r = subprocess.run([sys.executable, "-m", "pipeline", "render", rec, "--input", rec, "--png", str(tmp_path / "q")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not a csa6d result" in r.stderr
