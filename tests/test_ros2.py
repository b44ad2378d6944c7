"""ROS 2 over rmw_zenoh (pipeline.ros2), checked against rmw_zenoh's specification.

The peers of the end-to-end tests -- a listener of the run's ROS 2 topics and a camera publisher --
are benchmarks.ros2_peers: written from rmw_zenoh_cpp's docs/design.md and liveliness_utils.cpp
with plain Zenoh, struct, xxhash and mcap-ros2-support's CDR codec, using none of pipeline.ros2's
code; its type hashes come from rosbags (an independent REP 2011 implementation).
"""
import dataclasses
import json
import os
import struct
import time

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.ros2 import rmw
from pipeline.ros2.typehash import type_hash
from benchmarks.ros2_peers import HASH, SpecCamera, SpecListener
from recordings import ros2_msgs as M
from tests.helpers import default_sigint, write_synth_recording

DESIGN_TALKER = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
                 "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
DESIGN_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"


# --- the format, unit by unit ---------------------------------------------------------------------

def test_type_hashes_are_rep_2011s():
    assert type_hash("std_msgs/msg/String", "string data\n") == HASH["std_msgs/msg/String"]
    for name, definition in M.MSGDEFS.items():
        assert type_hash(name, definition) == HASH[name], name
    # comments, defaults and constants are not part of a type's description; a field's type is
    assert type_hash("std_msgs/msg/String", "# text\nuint8 KIND=3\nstring data 'x'  # data\n") == HASH["std_msgs/msg/String"]
    assert type_hash("std_msgs/msg/String", "string<=10 data\n") != HASH["std_msgs/msg/String"]


def test_tokens_and_keys_are_the_design_documents_examples():
    assert rmw.endpoint_token("MP", 2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "/", "talker", "/chatter",
                              "std_msgs/msg/String", HASH["std_msgs/msg/String"], rmw.QoS(depth=7)) == DESIGN_TALKER
    assert rmw.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == DESIGN_LISTENER_NODE
    assert rmw.topic_key(0, "/chatter", "std_msgs/msg/String", HASH["std_msgs/msg/String"]) == \
        "0/chatter/std_msgs::msg::dds_::String_/" + HASH["std_msgs/msg/String"]
    e = rmw.parse_token(DESIGN_TALKER)
    assert (e.kind, e.domain, e.node, e.namespace, e.topic, e.ros_type, e.qos.depth, e.qos.reliability) == \
        ("MP", 2, "talker", "/", "/chatter", "std_msgs/msg/String", 7, rmw.RELIABLE)
    assert rmw.parse_token(DESIGN_LISTENER_NODE) is None
    assert rmw.qos_keyexpr(rmw.SENSOR_DATA_QOS) == "2::,5:,:,:,,"
    for q in (rmw.DEFAULT_QOS, rmw.SENSOR_DATA_QOS, rmw.QoS(durability=rmw.TRANSIENT_LOCAL, history=rmw.KEEP_ALL,
                                                             deadline=(1, 5), lease=(3, 0))):
        assert rmw.parse_qos(rmw.qos_keyexpr(q)) == q
    for bad in ("@ros2_lv/0/z/0/1/MP/%/%/n/%t/pkg::msg::dds_::T_/RIHS01_x", "@ros2_lv/0/z/0/1/XX/%/%/n",
                "@ros2_lv/0/z/0/1/MP/%/%/n/%t/NotAType/RIHS01_x/::,:,:,:,,", "other/0/z", "@ros2_lv/0//0/0/NN/%/%/n",
                "@ros2_lv/0/z/0/1/MS/%/%/n/%t/pkg::msg::dds_::T_/RIHS01_x/1:2"):
        with pytest.raises(ValueError):
            rmw.parse_token(bad)
    assert rmw.fully_qualified("tracks", "/csa6d") == "/csa6d/tracks" and rmw.fully_qualified("/tf", "/x") == "/tf"


def test_the_attachment_is_33_bytes_and_the_gid_the_tokens_xxh3():
    import xxhash
    gid = rmw.gid_of(DESIGN_TALKER)
    h = xxhash.xxh3_128_intdigest(DESIGN_TALKER.encode())
    assert gid == (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")
    a = rmw.attachment(7, 1_700_000_000_123_456_789, gid)
    assert len(a) == 33 and a[:8] == (7).to_bytes(8, "little") and a[16] == 16 and a[17:] == gid
    got = rmw.parse_attachment(a)
    assert (got.sequence_number, got.source_timestamp_ns, got.gid) == (7, 1_700_000_000_123_456_789, gid)
    for bad in (None, a[:32], a + b"\0", a[:16] + b"\x08" + a[17:]):
        with pytest.raises(rmw.AttachmentError):
            rmw.parse_attachment(bad)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_synth_recording(tmp_path_factory.mktemp("rec") / "synth.mcap", 10, 5, 160, 120)


@pytest.mark.slow
def test_a_runs_results_reach_a_ros2_listener_in_rmw_zenohs_format(recording, tmp_path):
    import xxhash
    from mcap.reader import make_reader
    from pipeline.orchestrator import run_pipeline
    listener = SpecListener()
    try:
        cfg = load_config(overrides=["estimate.estimator=oracle", "ros2.publish=true",
                                     f'ros2.connect=["{listener.endpoint}"]'])
        out = tmp_path / "out.mcap"
        res = run_pipeline(recording, str(out), cfg, progress=False)
        assert res.exit_code == 0, res.error
        time.sleep(0.5)
    finally:
        listener.close()
    assert res.summary["ros2"]["messages"] >= 20 and res.summary["ros2"]["errors"] == 0
    puts = [k for kind, k in listener.tokens if kind == "PUT"]
    deletes = {k for kind, k in listener.tokens if kind == "DELETE"}
    node = [k for k in puts if k.split("/")[5] == "NN"]
    assert len(node) == 1 and node[0].endswith("/NN/%/%/csa6d") and node[0] in deletes      # gone when the run ends
    zid = node[0].split("/")[2]
    topics = {"/csa6d/estimates": "vision_msgs/msg/Detection3DArray", "/csa6d/tracks": "vision_msgs/msg/Detection3DArray",
              "/tf": "tf2_msgs/msg/TFMessage"}
    token_of = {}
    for topic, typ in topics.items():
        dds = typ.replace("/msg/", "::msg::dds_::") + "_"
        mine = [k for k in puts if k.split("/")[5] == "MP" and k.split("/")[9] == topic.replace("/", "%")]
        assert len(mine) == 1, topic
        parts = mine[0].split("/")
        assert parts[:3] == ["@ros2_lv", "0", zid] and parts[3] == "0" and parts[6:9] == ["%", "%", "csa6d"]
        assert parts[10:] == [dds, HASH[typ], "::,10:,:,:,,"]        # reliable, volatile, keep last 10
        token_of[f"0/{topic.strip('/')}/{dds}/{HASH[typ]}"] = mine[0]
    with open(out, "rb") as f:            # the output's own messages: schema and CDR bytes
        written = {}
        for schema, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            written.setdefault(channel.topic, []).append(message.data)
    for key, token in token_of.items():
        got = [s for s in listener.samples if s[0] == key]
        topic = "/" + key.split("/", 1)[1].rsplit("/", 2)[0]
        assert [p for _, p, _, _ in got] == written[topic], topic      # every message, in order, byte for byte
        gid = xxhash.xxh3_128_intdigest(token.encode())
        for i, (_, payload, att, t_recv) in enumerate(got, start=1):
            assert payload[:4] == b"\x00\x01\x00\x00"
            seq, ts, n = struct.unpack_from("<qqB", att)
            assert len(att) == 33 and seq == i and n == 16
            assert struct.unpack("<QQ", att[17:]) == (gid & (2**64 - 1), gid >> 64)
            assert 0 <= t_recv - ts < 10e9
    from mcap_ros2._dynamic import generate_dynamic
    with open(out, "rb") as f:
        schema = next(s for s in make_reader(f).get_summary().schemas.values() if s.name == topics["/csa6d/tracks"])
    decode = generate_dynamic(schema.name, schema.data.decode())[schema.name]
    from recordings.results import read_detections
    first = [s for s in listener.samples if s[0].startswith("0/csa6d/tracks/")]
    ref = read_detections(out, "/csa6d/tracks")
    msg = decode(first[-1][1])
    assert [d.results[0].hypothesis.class_id for d in msg.detections] == [d.name for d in ref[-1][1]]


@pytest.fixture(scope="module")
def frames(recording):
    from recordings.reader import open_recording
    return list(open_recording(recording).frames())


def _foreign(cam):
    """A peer that breaks the rules beside the camera: samples without or with a malformed attachment
    and payloads that are not CDR on the camera's keys, a publisher of the colour type with another
    hash, one of a type the pipeline does not know, and a malformed token."""
    s = cam.session
    if not hasattr(cam, "_foreign"):
        zid = str(s.info.zid())
        bad_hash = "RIHS01_" + "0" * 64
        cam._foreign = [
            s.liveliness().declare_token(f"@ros2_lv/0/{zid}/0/7/MP/%/%camera/camera/%camera%color%image_raw/"
                                         f"sensor_msgs::msg::dds_::Image_/{bad_hash}/2::,5:,:,:,,"),
            s.liveliness().declare_token(f"@ros2_lv/0/{zid}/0/8/MP/%/%camera/camera/%camera%points/"
                                         f"sensor_msgs::msg::dds_::PointCloud2_/RIHS01_{'1' * 64}/2::,5:,:,:,,"),
            s.liveliness().declare_token(f"@ros2_lv/0/{zid}/0/9/MP/%/garbage")]
    key = f"0/camera/color/image_raw/sensor_msgs::msg::dds_::Image_/{HASH['sensor_msgs/msg/Image']}"
    s.put(key, b"\x00\x01\x00\x00garbage")                                    # no attachment
    s.put(key, b"\x00\x01\x00\x00garbage", attachment=b"\x01\x02\x03")       # malformed attachment
    s.put(key, b"not cdr at all", attachment=struct.pack("<qqB", 1, time.time_ns(), 16) + b"\0" * 16)
    s.put(key, b"\x00\x01\x00\x00\x05", attachment=struct.pack("<qqB", 2, time.time_ns(), 16) + b"\0" * 16)


@pytest.mark.slow
def test_csa6d_run_ros2_poses_a_live_camera_as_the_offline_run_poses_the_same_frames(frames, tmp_path, capsys):
    """A camera on ROS 2 at 5 Hz, with a foreign peer beside it -> ``csa6d run ros2`` -> OUT (the frames
    it took and their results); the offline run of OUT's frames gives the same estimates."""
    from pipeline.cli import main as cli
    from recordings.reader import open_recording
    from recordings.results import read_detections
    cam = SpecCamera(frames, hz=5.0, extra=_foreign, lockstep=True)
    cam.thread.start()
    out = tmp_path / "live.mcap"
    # per frame alike live and offline: estimated on its own (no tracking by refinement), the search inline
    common = ["--objects", "box,can,bowl,drill", "--set", 'track.mode="estimate"', "--set", 'estimate.live_search="inline"',
              "--no-progress"]
    try:
        code = cli(["run", "ros2", "-o", str(out), "--duration", "8", "--ros2", "--set",
                    f'ros2.connect=["{cam.endpoint}"]', *common])
    finally:
        cam.close()
    text = capsys.readouterr().out
    assert code == 0, text
    assert "colour /camera/color/image_raw (sensor_msgs/msg/Image), depth /camera/aligned_depth_to_color/image_raw" in text
    assert "ROS 2 camera" in text and "bad attachment" in text and "not CDR" in text
    got = list(open_recording(out).frames())
    assert len(got) >= 4
    i0 = cam.sent.index(got[0].stamp_ns)
    assert [f.stamp_ns for f in got] == cam.sent[i0:i0 + len(got)]          # none dropped (lockstep)
    by_stamp = {s: f for s, f in zip(cam.sent, frames * (len(cam.sent) // len(frames) + 1))}
    for g in got:                                        # the frames as the camera sent them
        ref = by_stamp[g.stamp_ns]
        np.testing.assert_array_equal(g.rgb, ref.rgb)
        np.testing.assert_allclose(g.depth, np.round(ref.depth * 1000) / 1000, atol=1e-6)
    again = tmp_path / "again.mcap"
    assert cli(["run", str(out), "-o", str(again), *common]) == 0
    live, offline = read_detections(out, "/csa6d/estimates"), read_detections(again, "/csa6d/estimates")
    assert [s for s, _ in live] == [s for s, _ in offline] == [f.stamp_ns for f in got]
    assert sum(len(d) for _, d in live) >= len(got)
    for (_, a), (_, b) in zip(live, offline):
        assert [d.name for d in a] == [d.name for d in b]
        for x, y in zip(a, b):
            np.testing.assert_allclose(x.T_cam_obj, y.T_cam_obj, atol=1e-5)


def test_csa6d_run_ros2_without_a_camera_says_what_the_graph_has(tmp_path, capsys):
    from pipeline.cli import main as cli
    listener = SpecListener()          # a peer with nothing on it
    try:
        code = cli(["run", "ros2", "-o", str(tmp_path / "o.mcap"), "--objects", "demo", "--no-progress",
                    "--set", f'ros2.connect=["{listener.endpoint}"]', "--set", "ros2.discovery_timeout_s=1"])
    finally:
        listener.close()
    err = capsys.readouterr().err
    assert code == 2 and "ROS 2 domain 0" in err and "no RGB-D stream" in err and "ros2.discovery_timeout_s" in err
    assert not os.path.exists(tmp_path / "o.mcap")


def test_ros_domain_id_comes_from_the_environment_unless_configured(monkeypatch):
    cfg = load_config().ros2
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert cfg.resolved_domain() == 7
    assert dataclasses.replace(cfg, domain_id=3).resolved_domain() == 3
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(Exception, match="ROS_DOMAIN_ID"):
        cfg.resolved_domain()
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert cfg.resolved_domain() == 0


@pytest.mark.slow
def test_ctrl_c_ends_a_live_camera_run_cleanly(frames, tmp_path):
    """The first Ctrl-C ends the live stream: the run finishes what it has, OUT is complete, exit 0."""
    import signal
    import subprocess
    import sys
    from recordings.results import read_detections, read_metadata
    cam = SpecCamera(frames, hz=5.0)
    listener = SpecListener()
    cam.thread.start()
    out = tmp_path / "live.mcap"
    p = subprocess.Popen([sys.executable, "-m", "pipeline", "run", "ros2", "-o", str(out), "--objects", "demo", "--ros2",
                          "--no-progress", "--set", 'track.mode="estimate"',
                          "--set", f'ros2.connect=["{cam.endpoint}", "{listener.endpoint}"]'],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and p.poll() is None:
            with listener.lock:
                posed = sum(1 for k, *_ in listener.samples if k.startswith("0/csa6d/estimates/"))
            if posed >= 2:
                break
            time.sleep(0.2)
        assert posed >= 2, p.stderr.read() if p.poll() is not None else "no estimates within 90 s"
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
        cam.close()
        listener.close()
    assert p.returncode == 0, stderr[-2000:]
    assert "the live stream ends here" in stderr
    summary = json.loads(read_metadata(out, "csa6d.run")["summary_json"])
    assert summary["complete"] is True and summary["frames"] >= 2
    assert len(read_detections(out, "/csa6d/estimates")) == summary["frames"]
    assert not os.path.exists(str(out) + ".part")


def test_the_live_source_takes_compressed_colour_and_pairs_by_stamp(frames):
    """image_transport's PNG colour beside raw depth: decoded to the camera's frames, in order."""
    from pipeline.ros2.camera import Ros2Camera
    cam = SpecCamera(frames[:4], hz=10.0, png_color=True)
    cfg = load_config(overrides=[f'ros2.connect=["{cam.endpoint}"]', "ros2.discovery_timeout_s=5"])
    src = Ros2Camera(cfg)
    try:
        assert src.streams.color.topic == "/camera/color/image_raw/compressed" and src.streams.color_compressed
        assert src.streams.depth.topic == SpecCamera.DEPTH
        cam.thread.start()
        got = list(src.frames(stop=6))
    finally:
        cam.close()
    assert len(got) == 6
    assert [g.stamp_ns for g in got] == sorted({g.stamp_ns for g in got})          # each once, in order
    by_stamp = dict(zip(cam.sent, frames[:4] * 10))
    for g in got:
        ref = by_stamp[g.stamp_ns]
        np.testing.assert_array_equal(g.rgb, ref.rgb)
        np.testing.assert_allclose(g.depth, np.round(ref.depth * 1000) / 1000, atol=1e-6)
        np.testing.assert_allclose(g.K, ref.K)
    assert src.summary()["frames"] == 6


def test_in_client_mode_the_results_go_through_the_router():
    """ros2.mode = "client": the node reaches the graph only through the router (a router on
    another machine, whose nodes cannot connect to this machine's loopback)."""
    import zenoh
    from benchmarks.ros2_peers import free_endpoint
    from pipeline.ros2.node import Node
    ep = free_endpoint()
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", f'["{ep}"]')
    router = zenoh.open(c)
    got = []
    c = zenoh.Config()                                     # a peer connected to the router, not listening
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", f'["{ep}"]')
    viewer = zenoh.open(c)
    sub = viewer.declare_subscriber("0/csa6d/tracks/**", lambda s: got.append(s.attachment.to_bytes()))
    node = Node(dataclasses.replace(load_config().ros2, mode="client", connect=(ep,)))
    try:
        pub = node.publisher("/csa6d/tracks", M.DETECTION3D_ARRAY)
        time.sleep(0.5)
        pub.publish(M.detection3d_array_msg(5, "cam", []))
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        node.close()
        sub.undeclare()
        viewer.close()
        router.close()
    assert len(got) == 1 and len(got[0]) == 33
