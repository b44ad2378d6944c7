"""Damaged and unusual recordings: one bad message costs its frame, depth at a fraction of
the colour size is upsampled (issue: reliability)."""
import numpy as np
import pytest

from recordings import ros2_msgs as M, topics
from recordings.errors import RecordingError
from recordings.reader import open_recording
from recordings.streams import StreamConfig
from recordings.writer import RecordingWriter
from tests.helpers import make_frames, tiny_catalogue


def _write(path, frames, color=None, depth=None):
    """A ROS 2 recording; ``color(i, f)`` / ``depth(i, f)`` may replace a message (None = skip it)."""
    with RecordingWriter(path, tiny_catalogue()) as w:
        for i, f in enumerate(frames):
            cm = M.image_msg(f.rgb, "rgb8", f.stamp_ns, "c")
            dm = M.image_msg(f.depth, "32FC1", f.stamp_ns, "c")
            cm = color(i, f, cm) if color else cm
            dm = depth(i, f, dm) if depth else dm
            w.write(topics.COLOR, M.IMAGE, cm, f.stamp_ns)
            w.write(topics.DEPTH, M.IMAGE, dm, f.stamp_ns)
            w.write(topics.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "c"),
                    f.stamp_ns)
    return path


def test_a_truncated_image_payload_costs_one_frame(tmp_path, caplog):
    frames = make_frames(12)

    def cut(i, f, msg):
        if i == 4:
            msg["data"] = bytes(msg["data"])[:100]
        return msg
    rec = open_recording(_write(tmp_path / "a.mcap", frames, color=cut))
    got = list(rec.frames())
    assert [g.stamp_ns for g in got] == [f.stamp_ns for k, f in enumerate(frames) if k != 4]
    assert rec.stats.bad_frames == 1 and rec.stats.dropped["bad_image"] == 1
    assert "topic /camera/color/image_raw" in caplog.text and "frame skipped" in caplog.text
    np.testing.assert_array_equal(got[4].rgb, frames[5].rgb)


def test_too_many_bad_frames_fail_the_read(tmp_path):
    frames = make_frames(12)

    def cut(i, f, msg):
        if i % 2 == 0:
            msg["data"] = bytes(msg["data"])[:10]
        return msg
    path = _write(tmp_path / "b.mcap", frames, color=cut)
    with pytest.raises(RecordingError, match="max_bad_fraction = 0.4"):
        list(open_recording(path, StreamConfig(max_bad_fraction=0.4)).frames())
    assert len(list(open_recording(path, StreamConfig(max_bad_fraction=0.6)).frames())) == 6
    with pytest.raises(RecordingError, match="no frame could be read"):
        list(open_recording(_write(tmp_path / "c.mcap", frames[:3], color=lambda i, f, m: {**m, "data": b"x"}),
                            StreamConfig(max_bad_fraction=1.0)).frames())


def test_depth_at_half_the_colour_size_is_upsampled(tmp_path, caplog):
    frames = make_frames(3, h=24, w=32)
    half = lambda i, f, m: M.image_msg(np.ascontiguousarray(f.depth[::2, ::2]), "32FC1", f.stamp_ns, "c")
    got = list(open_recording(_write(tmp_path / "d.mcap", frames, depth=half)).frames())
    assert len(got) == 3 and got[0].depth.shape == (24, 32)
    np.testing.assert_array_equal(got[1].depth[::2, ::2], frames[1].depth[::2, ::2])
    assert got[1].depth[1, 1] == frames[1].depth[0, 0]
    assert "upsampled (nearest)" in caplog.text
    odd = lambda i, f, m: M.image_msg(np.ascontiguousarray(f.depth[:20, :30]), "32FC1", f.stamp_ns, "c")
    with pytest.raises(RecordingError, match="registered to the colour camera"):
        list(open_recording(_write(tmp_path / "e.mcap", frames, depth=odd)).frames())


def _write_logged(path, frames, color_order):
    """Colour messages logged in ``color_order`` (indices), depth and camera info in order."""
    with RecordingWriter(path, tiny_catalogue()) as w:
        for f in frames:
            w.write(topics.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "c"),
                    f.stamp_ns)
        t = frames[0].stamp_ns
        for n, (i, f) in enumerate(zip(color_order, frames)):
            g = frames[i]
            w.write(topics.COLOR, M.IMAGE, M.image_msg(g.rgb, "rgb8", g.stamp_ns, "c"), t + n)
            w.write(topics.DEPTH, M.IMAGE, M.image_msg(f.depth, "32FC1", f.stamp_ns, "c"), t + n)
    return path


def test_log_order_within_the_reorder_window_pairs_by_header_stamp(tmp_path):
    frames = make_frames(12)
    order = [1, 0, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10]          # neighbours swapped: 33 ms out of order
    rec = open_recording(_write_logged(tmp_path / "s.mcap", frames, order))
    got = list(rec.frames())
    assert [g.stamp_ns for g in got] == [f.stamp_ns for f in frames]
    for g, f in zip(got, frames):
        np.testing.assert_array_equal(g.rgb, f.rgb)
        np.testing.assert_array_equal(g.depth, f.depth)
    assert sum(rec.stats.dropped.values()) == 0


def test_reversed_log_order_is_counted_not_silent(tmp_path, caplog):
    frames = make_frames(40)
    rec = open_recording(_write_logged(tmp_path / "r.mcap", frames, list(range(39, -1, -1))),
                         StreamConfig(reorder_window_s=0.1))
    got = list(rec.frames())
    st = rec.stats
    assert len(got) + st.out_of_order + st.unpaired_color == 40 and st.out_of_order >= 10   # every frame accounted for
    assert "input frames dropped" in caplog.text and "out_of_order" in caplog.text


def _multi_chunk(tmp_path, compression):
    from recordings.synth import SynthConfig, generate
    cat, it = generate(SynthConfig(frames=12, seed=3, width=64, height=48))
    path = tmp_path / f"m-{compression}.mcap"
    with RecordingWriter(path, cat, compression=compression, chunk_size=20_000) as w:
        for f in it:
            w.write_frame(f)
    return path


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_a_damaged_chunk_costs_its_frames_and_is_named(tmp_path, caplog, compression):
    import subprocess
    import sys
    from mcap.reader import SeekingReader
    path = _multi_chunk(tmp_path, compression)
    with open(path, "rb") as fh:
        chunks = sorted(SeekingReader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 4
    ci = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid:mid + 2000] = bytes(b ^ 0x5A for b in data[mid:mid + 2000])
    path.write_bytes(bytes(data))
    rec = open_recording(path)
    got = list(rec.frames())
    st = rec.stats
    assert len(st.damaged_chunks) == 1 and st.damaged_frames >= 1
    assert 0 < len(got) < 12 and len(got) + sum(st.dropped.values()) >= 12 - 1
    assert f"chunk at byte {ci.chunk_start_offset}" in caplog.text and "damaged" in caplog.text
    r = subprocess.run([sys.executable, "-m", "pipeline", "info", "--check", str(path)], capture_output=True, text=True)
    assert r.returncode == 1 and "1 damaged chunk" in r.stdout and str(ci.chunk_start_offset) in r.stdout


def test_info_check_passes_an_intact_file(tmp_path):
    import subprocess
    import sys
    path = _multi_chunk(tmp_path, "lz4")
    r = subprocess.run([sys.executable, "-m", "pipeline", "info", "--check", str(path)], capture_output=True, text=True)
    assert r.returncode == 0 and "every chunk matches its CRC" in r.stdout
    assert len(list(open_recording(path).frames())) == 12


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_a_chunk_whose_compressed_payload_is_damaged_costs_its_frames_not_the_run(tmp_path, compression, capsys):
    """The first bytes of one chunk's compressed records flipped, as a bad disk block would: zstd
    cannot even read its frame header (zstandard's ZstdError derives from Exception only)."""
    from mcap.reader import SeekingReader
    from pipeline.cli import main as cli
    from recordings.synth import SynthConfig, generate
    cat, it = generate(SynthConfig(frames=60, seed=3, width=64, height=48))
    path = tmp_path / f"d-{compression}.mcap"
    with RecordingWriter(path, cat, compression=compression, chunk_size=50_000) as w:
        for f in it:
            w.write_frame(f)
    with open(path, "rb") as fh:
        chunks = sorted(SeekingReader(fh).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    ci = chunks[len(chunks) // 2]
    data = bytearray(path.read_bytes())
    # chunk record: opcode, length, start, end, uncompressed size, CRC, compression string, records length
    records = ci.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len(compression) + 8
    data[records:records + 16] = bytes(b ^ 0xFF for b in data[records:records + 16])
    path.write_bytes(bytes(data))
    rec = open_recording(path)
    got = list(rec.frames())
    assert len(rec.stats.damaged_chunks) == 1 and 50 <= len(got) < 60
    assert len(got) + rec.stats.damaged_frames == 60
    out = tmp_path / "out.mcap"
    assert cli(["run", str(path), "-o", str(out), "--in-process", "--no-progress", "--estimator", "oracle"]) == 0
    text = capsys.readouterr().out
    assert f"frames written   {len(got)} of {len(got)}" in text and f"damaged_chunk {60 - len(got)}" in text
