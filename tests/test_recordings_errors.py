import subprocess
import sys

import pytest

from recordings import ros2_msgs as M, topics
from recordings.errors import MissingCameraInfoError, NoRgbdStreamError, UnsupportedEncodingError
from recordings.info import format_info, inspect
from recordings.reader import open_recording
from recordings.writer import RecordingWriter
from tests.helpers import THIRD_PARTY, make_frames

THIRD = sorted(THIRD_PARTY.glob("*.mcap"))


@pytest.mark.skipif(not THIRD, reason="needs ../shared/data/mcap-third-party (MCAP files written by other tools)")
@pytest.mark.parametrize("path", THIRD, ids=lambda p: p.name)
def test_info_lists_third_party_files(path):
    info = inspect(path)
    text = format_info(info)
    assert info.scan.channels and all(c.topic in text for c in info.scan.channels)
    assert info.streams is None and "rgb-d:     none" in text
    assert info.scan.message_count and info.scan.message_count > 0


@pytest.mark.parametrize("path", THIRD, ids=lambda p: p.name)
def test_reader_refuses_third_party_files(path):
    with pytest.raises(NoRgbdStreamError) as e:
        open_recording(path)
    msg = str(e.value)
    assert path.name in msg and "no RGB-D stream" in msg
    assert inspect(path).scan.channels[0].topic in msg  # names what it found


def test_missing_camera_info(tmp_path):
    f = make_frames(1)[0]
    with RecordingWriter(tmp_path / "a.mcap") as w:
        w.write(topics.COLOR, M.IMAGE, M.image_msg(f.rgb, "rgb8", f.stamp_ns, "c"), f.stamp_ns)
        w.write(topics.DEPTH, M.IMAGE, M.image_msg(f.depth, "32FC1", f.stamp_ns, "c"), f.stamp_ns)
    with pytest.raises(MissingCameraInfoError, match="camera info"):
        open_recording(tmp_path / "a.mcap")


def test_wrong_encoding_names_topic(tmp_path):
    f = make_frames(1)[0]
    with RecordingWriter(tmp_path / "a.mcap") as w:
        w.write(topics.COLOR, M.IMAGE, M.image_msg(f.rgb[..., :2].copy(), "yuv422", f.stamp_ns, "c"), f.stamp_ns)
        w.write(topics.DEPTH, M.IMAGE, M.image_msg(f.depth, "32FC1", f.stamp_ns, "c"), f.stamp_ns)
        w.write(topics.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "c"), f.stamp_ns)
    with pytest.raises(UnsupportedEncodingError, match=r"/camera/color/image_raw.*yuv422"):
        list(open_recording(tmp_path / "a.mcap").frames())


def test_cli_user_error_is_one_line_without_traceback():
    r = subprocess.run([sys.executable, "-m", "pipeline", "convert", "ycbv", "/no/such/dir", "/tmp/x.mcap"],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and r.stderr.strip().count("\n") == 0
    assert "/no/such/dir" in r.stderr


def test_cli_info_on_third_party():
    r = subprocess.run([sys.executable, "-m", "pipeline", "info", str(THIRD[0])], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "topics:" in r.stdout and "rgb-d:     none" in r.stdout


def test_not_an_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world")
    from recordings.errors import RecordingError
    with pytest.raises(RecordingError, match="not an MCAP"):
        inspect(p)
