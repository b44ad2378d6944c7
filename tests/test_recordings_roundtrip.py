import numpy as np
import pytest

from recordings.catalogue import Catalogue, Symmetry, symmetry_transforms
from recordings.foxglove import FoxgloveWriter
from recordings.reader import open_recording
from recordings.writer import RecordingWriter
from tests.helpers import make_frames, tiny_catalogue


def write(path, frames, cat=None, **kw):
    with RecordingWriter(path, cat, **kw) as w:
        for f in frames:
            w.write_frame(f)
    return path


def assert_same_frames(a, b, depth_atol=0.0, pose_atol=1e-12):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.stamp_ns == y.stamp_ns and x.index == y.index
        np.testing.assert_array_equal(x.rgb, y.rgb)
        np.testing.assert_allclose(x.depth, y.depth, atol=depth_atol, rtol=0)
        np.testing.assert_allclose(x.K, y.K)
        if x.gt is not None and y.gt is not None:
            np.testing.assert_array_equal(x.gt.label, y.gt.label)
            for p, q in zip(x.gt.objects, y.gt.objects):
                assert p.name == q.name
                np.testing.assert_allclose(p.T_cam_obj, q.T_cam_obj, atol=pose_atol)
            np.testing.assert_allclose(x.gt.T_world_cam, y.gt.T_world_cam, atol=pose_atol)


def test_round_trip_exact(tmp_path):
    frames = make_frames(5)
    cat = tiny_catalogue()
    rec = open_recording(write(tmp_path / "a.mcap", frames, cat))
    out = list(rec.frames())
    assert_same_frames(frames, out)
    assert rec.stats.unpaired_color == rec.stats.unpaired_depth == 0
    assert rec.catalogue.names == ["alpha", "beta"]
    np.testing.assert_array_equal(rec.catalogue.by_name("alpha").points, cat.by_name("alpha").points)
    assert rec.catalogue.by_name("beta").symmetry.kind == "continuous"
    assert rec.has_ground_truth


def test_depth_16uc1_is_millimetres(tmp_path):
    frames = make_frames(2)
    out = list(open_recording(write(tmp_path / "a.mcap", frames, depth_encoding="16UC1")).frames())
    assert_same_frames(frames, out, depth_atol=0.0005 + 1e-6)


def test_png_and_jpeg_colour(tmp_path):
    frames = make_frames(2)
    out = list(open_recording(write(tmp_path / "p.mcap", frames, color_format="png")).frames())
    assert_same_frames(frames, out)
    smooth = make_frames(1)
    smooth[0].rgb[:] = 120
    out = list(open_recording(write(tmp_path / "j.mcap", smooth, color_format="jpeg")).frames())
    assert np.abs(out[0].rgb.astype(int) - 120).max() <= 3


def test_frame_range_and_stream_is_lazy(tmp_path):
    frames = make_frames(6)
    rec = open_recording(write(tmp_path / "a.mcap", frames))
    out = list(rec.frames(start=2, stop=4))
    assert [f.index for f in out] == [2, 3]
    np.testing.assert_array_equal(out[0].rgb, frames[2].rgb)


def test_pairing_tolerance_counts_unpaired(tmp_path):
    """Depth 4 ms after colour pairs; 30 ms after does not and is counted."""
    from recordings import ros2_msgs as M, topics
    frames = make_frames(4)
    offsets = [4_000_000, 0, 30_000_000, 0]
    with RecordingWriter(tmp_path / "s.mcap") as w:
        for f, off in zip(frames, offsets):
            w.write(topics.COLOR, M.IMAGE, M.image_msg(f.rgb, "rgb8", f.stamp_ns, "cam"), f.stamp_ns)
            w.write(topics.CAMERA_INFO, M.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "cam"), f.stamp_ns)
            w.write(topics.DEPTH, M.IMAGE, M.image_msg(f.depth, "32FC1", f.stamp_ns + off, "cam"), f.stamp_ns + off)
    rec = open_recording(tmp_path / "s.mcap")
    out = list(rec.frames())
    assert [f.stamp_ns for f in out] == [frames[0].stamp_ns, frames[1].stamp_ns, frames[3].stamp_ns]
    assert rec.stats.unpaired_color == 1 and rec.stats.unpaired_depth == 1


def test_truncated_file_yields_readable_prefix(tmp_path, caplog):
    frames = make_frames(8, h=48, w=64)
    p = write(tmp_path / "a.mcap", frames, chunk_size=4096)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rec = open_recording(cut)
    out = list(rec.frames())
    assert 2 <= len(out) < 8
    assert_same_frames(frames[: len(out)], out)
    assert rec.stats.truncated
    assert "truncated" in caplog.text


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_foxglove_schema_reads_same_frames(tmp_path, encoding):
    frames = make_frames(3)
    ros = list(open_recording(write(tmp_path / "r.mcap", frames)).frames())
    with FoxgloveWriter(tmp_path / "f.mcap", encoding) as w:
        for f in frames:
            w.write_frame(f)
    fox = list(open_recording(tmp_path / "f.mcap").frames())
    for f in ros:
        f.gt = None
    assert_same_frames(ros, fox)


def test_unindexed_file_reads_by_linear_scan(tmp_path):
    from mcap.writer import IndexType, Writer
    from mcap_ros2._dynamic import serialize_dynamic
    from recordings import ros2_msgs as M, topics
    frames = make_frames(3)
    with open(tmp_path / "u.mcap", "wb") as fh:
        w = Writer(fh, use_chunking=False, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                   use_statistics=False, use_summary_offsets=False)
        w.start(profile="ros2")
        chans = {}
        for topic, t in ((topics.COLOR, M.IMAGE), (topics.DEPTH, M.IMAGE), (topics.CAMERA_INFO, M.CAMERA_INFO)):
            sid = w.register_schema(t, "ros2msg", M.MSGDEFS[t].encode())
            chans[topic] = (w.register_channel(topic, "cdr", sid), serialize_dynamic(t, M.MSGDEFS[t])[t])
        for f in frames:
            for topic, msg in ((topics.COLOR, M.image_msg(f.rgb, "rgb8", f.stamp_ns, "cam")),
                               (topics.DEPTH, M.image_msg(f.depth, "32FC1", f.stamp_ns, "cam")),
                               (topics.CAMERA_INFO, M.camera_info_msg(f.K, f.width, f.height, f.stamp_ns, "cam"))):
                cid, enc = chans[topic]
                w.add_message(cid, log_time=f.stamp_ns, publish_time=f.stamp_ns, data=enc(msg))
        w.finish()
    rec = open_recording(tmp_path / "u.mcap")
    assert not rec.scan.indexed
    out = list(rec.frames())
    for f in frames:
        f.gt = None
    assert_same_frames(frames, out)


def test_catalogue_metadata_round_trip():
    cat = Catalogue([*tiny_catalogue()])
    T = np.eye(4)
    T[:3, :3] = np.diag([-1, -1, 1])
    from recordings.catalogue import ObjectInfo
    cat = Catalogue([*cat, ObjectInfo(3, "gamma", 0.1, Symmetry("discrete", (tuple(map(tuple, T)),)))])
    back = Catalogue.from_metadata(cat.metadata(), cat.attachments())
    assert [o.to_json() for o in back] == [o.to_json() for o in cat]
    Ts = symmetry_transforms(back.by_name("gamma").symmetry)
    assert Ts.shape == (2, 4, 4) and np.allclose(Ts[1], T)
    assert symmetry_transforms(back.by_name("beta").symmetry, 12).shape == (12, 4, 4)


def test_synth_to_mcap_round_trip_is_exact_and_deterministic(tmp_path):
    import subprocess
    import sys
    from recordings.synth import SynthConfig, generate
    cfg = SynthConfig(frames=4, seed=11, width=96, height=72, motion="moving")
    cat, frames = generate(cfg)
    frames = list(frames)
    for name in ("a", "b"):
        r = subprocess.run([sys.executable, "-m", "pipeline", "synth", str(tmp_path / f"{name}.mcap"), "--frames", "4",
                            "--seed", "11", "--width", "96", "--height", "72", "--motion", "moving"],
                           capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    rec = open_recording(tmp_path / "a.mcap")
    out = list(rec.frames())
    assert_same_frames(frames, out)
    assert rec.catalogue.names == cat.names
    for o in cat:
        np.testing.assert_array_equal(rec.catalogue.by_name(o.name).points, o.points)
        np.testing.assert_allclose(rec.catalogue.by_name(o.name).mesh_vertices, o.mesh_vertices)
    other = list(open_recording(tmp_path / "b.mcap").frames())
    assert_same_frames(out, other, pose_atol=0.0)


def test_binary_ply_reader_gives_what_trimesh_gives_and_leaves_other_files_to_it():
    """The catalogue reads its binary PLY attachments with numpy (no trimesh import in a stage
    that only needs the arrays): the same vertices, triangles and colours as trimesh's loader,
    also with extra vertex properties and without colours; ASCII files, polygons with more
    than three corners and truncated files are left to trimesh."""
    import io
    import trimesh
    from recordings.catalogue import _read_binary_ply, _read_ply, mesh_to_ply, points_to_ply
    rng = np.random.default_rng(4)
    V, F = rng.random((60, 3)), rng.integers(0, 60, (50, 3))
    C = rng.integers(0, 256, (60, 3)).astype(np.uint8)
    normals = trimesh.Trimesh(V, F, process=False, vertex_normals=rng.random((60, 3)))
    files = [mesh_to_ply(V, F, C), mesh_to_ply(V, F, None), points_to_ply(V),
             trimesh.exchange.ply.export_ply(normals, encoding="binary", vertex_normal=True)]
    assert b"property float nx" in files[3]
    for data in files:
        fast = _read_binary_ply(data)
        assert fast is not None
        m = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
        np.testing.assert_array_equal(fast[0], np.asarray(m.vertices, float))
        if fast[1] is not None:
            np.testing.assert_array_equal(fast[1], np.asarray(m.faces))
            np.testing.assert_array_equal(fast[2], np.asarray(m.visual.vertex_colors)[:, :3])
    np.testing.assert_array_equal(_read_binary_ply(files[0])[2], C)
    for c in (C, None):          # written with numpy: trimesh's own bytes, but for its comment line
        theirs = trimesh.exchange.ply.export_ply(trimesh.Trimesh(V, F, process=False, vertex_colors=c), encoding="binary")
        assert mesh_to_ply(V, F, c) == theirs.replace(b"comment https://github.com/mikedh/trimesh\n", b"")
    ascii_ply = trimesh.exchange.ply.export_ply(trimesh.Trimesh(V, F, process=False), encoding="ascii")
    quads = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
             b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
             + np.zeros(12, "<f4").tobytes() + bytes([4]) + np.arange(4, dtype="<i4").tobytes())
    assert _read_binary_ply(ascii_ply) is None and _read_binary_ply(quads) is None
    assert _read_binary_ply(files[0][:-5]) is None            # truncated: left to trimesh's error
    np.testing.assert_allclose(_read_ply(ascii_ply)[0], V, atol=1e-6)
