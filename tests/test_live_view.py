"""The live Foxglove view: a WebSocket client against the server the sink runs."""
import asyncio
import json
import socket
import struct

import numpy as np
import pytest

import foxglove  # noqa: F401  (a declared dependency: a broken install fails here)
import websockets

from pipeline.errors import PipelineError
from pipeline.live_view import IMAGE_TOPIC, LiveView, check_port_free, parse_endpoint
from pipeline.wire import Packet
from recordings.catalogue import Catalogue, ObjectInfo


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def packet(k, tracks):
    K = [500.0, 0, 80, 0, 500.0, 60, 0, 0, 1]
    rgb = np.full((120, 160, 3), 40 + k, np.uint8)
    return Packet("frame", k, stamp_ns=1_000_000_000 + k * 33_333_333, frame_id="cam",
                  meta={"K": K, "width": 160, "height": 120, "tracks": tracks}, arrays={"rgb": rgb})


def track(k):
    T = np.eye(4)
    T[:3, 3] = [0.01 * k, 0.0, 0.6]
    return {"track_id": 1, "name": "box", "T": T.ravel().tolist(), "status": "confirmed", "confidence": 0.9}


async def client(port, view, n_frames):
    """Connect, read the channel list, subscribe to everything, publish frames, collect messages."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
        channels = {}
        while len(channels) < 4:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            if msg.get("op") == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        subs = [{"id": i, "channelId": c["id"]} for i, c in enumerate(channels.values())]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        await asyncio.sleep(0.3)
        for k in range(n_frames):
            view.publish(packet(k, [track(k)]), [track(k)])
            await asyncio.sleep(0.02)
        got = {}
        sub_topic = {s["id"]: t for s, t in zip(subs, channels)}
        try:
            while True:
                m = await asyncio.wait_for(ws.recv(), 1.0)
                if isinstance(m, bytes) and m[0] == 1:
                    sid = struct.unpack("<I", m[1:5])[0]
                    got.setdefault(sub_topic[sid], []).append(m[13:])
        except asyncio.TimeoutError:
            pass
        return channels, got


def test_live_server_advertises_and_streams_the_channels():
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    mesh_v = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05]], float)
    cat = Catalogue([ObjectInfo(1, "box", 0.1, points=mesh_v, mesh_vertices=mesh_v,
                                mesh_faces=np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))])
    port = free_port()
    view = LiveView(f"127.0.0.1:{port}", cat, image_hz=1000)
    try:
        channels, got = asyncio.run(client(port, view, 5))
    finally:
        view.close()
    assert set(channels) == {IMAGE_TOPIC, "/csa6d/scene", "/csa6d/annotations", "/tf"}
    assert all(c["encoding"] == "protobuf" for c in channels.values())
    assert len(got.get("/tf", [])) == 5
    assert len(got.get("/csa6d/scene", [])) == 1        # the model and label once: nothing changed after
    first = SceneUpdate.FromString(got["/csa6d/scene"][0])
    assert any(e.models and e.models[0].data[:4] == b"glTF" for e in first.entities)
    img = CompressedImage.FromString(got[IMAGE_TOPIC][0])
    assert img.format == "jpeg" and img.data[:2] == b"\xff\xd8"


def test_a_viewer_joining_mid_run_gets_the_meshes_again():
    cat = Catalogue([ObjectInfo(1, "box", 0.1, points=np.random.default_rng(0).uniform(-0.05, 0.05, (50, 3)))])
    port = free_port()
    view = LiveView(f"127.0.0.1:{port}", cat)
    try:
        for k in range(3):                  # nobody watching yet
            view.publish(packet(k, [track(k)]), [track(k)])
        assert view.scene.live == {1: "box"}
        view._resend.set()                  # what a new subscription to the scene does
        u = view.scene.scene_update(0, [track(0)])
        assert not any(e.id == "track/1" for e in u.entities)      # the builder alone would not resend
        view.publish(packet(3, [track(3)]), [track(3)])
        assert view.scene.meshes_sent == 0 and view.frames == 4    # (a box: this object has no mesh)
    finally:
        view.close()


def test_endpoint_errors_name_the_port():
    assert parse_endpoint("8766") == ("127.0.0.1", 8766)
    assert parse_endpoint("0.0.0.0:9000") == ("0.0.0.0", 9000)
    with pytest.raises(PipelineError, match="HOST:PORT"):
        parse_endpoint("localhost:http")
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    port = s.getsockname()[1]
    try:
        with pytest.raises(PipelineError, match=f"127.0.0.1:{port}"):
            check_port_free("127.0.0.1", port)
    finally:
        s.close()
