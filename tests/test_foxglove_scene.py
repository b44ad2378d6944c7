"""The Foxglove scene and image annotations the sink writes beside the ROS 2 topics."""
import json

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.inprocess import run_inprocess
from recordings.reader import open_recording
from tests.helpers import write_synth_recording

pytest.importorskip("foxglove_schemas_protobuf")
ORACLE = ["estimate.estimator=oracle"]


def decode_tf_children(path):
    """stamp -> set of /tf child frame ids."""
    from mcap_ros2.reader import read_ros2_messages
    out = {}
    for m in read_ros2_messages(path, topics=["/tf"]):
        out.setdefault(m.log_time_ns, set()).update(t.child_frame_id for t in m.ros_msg.transforms)
    return out


def messages(path, topic):
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        r = make_reader(fh)
        return [(m.log_time, m.data, s.name, c.message_encoding) for s, c, m in r.iter_messages(topics=[topic])]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    d = tmp_path_factory.mktemp("fox")
    rec = write_synth_recording(d / "in.mcap", 12, 3, 160, 120)
    summary = run_inprocess(rec, str(d / "out.mcap"), load_config(overrides=ORACLE))
    return rec, str(d / "out.mcap"), summary


def test_scene_has_one_model_entity_per_track_on_its_tf_frame(result):
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    rec, out, summary = result
    scene = messages(out, "/csa6d/scene")
    assert scene and all(n == "foxglove.SceneUpdate" and e == "protobuf" for _, _, n, e in scene)
    tf_children = decode_tf_children(out)
    models, live = {}, set()
    for stamp, data, _, _ in scene:
        u = SceneUpdate.FromString(data)
        for d in u.deletions:
            live.discard(d.id)
        for e in u.entities:
            live.add(e.id)
            assert e.frame_locked and e.frame_id in tf_children.get(stamp, set())   # moved by /tf of that frame
            if e.id.startswith("track/"):
                assert e.id not in models, "each mesh is sent once"
                models[e.id] = e
                assert len(e.models) == 1 and e.models[0].media_type == "model/gltf-binary"
                assert e.models[0].data[:4] == b"glTF"
            else:
                assert e.texts and e.texts[0].text.startswith(e.frame_id.rsplit("_", 1)[0])
    n_obj = len(open_recording(rec).catalogue.names)
    assert 1 <= len(models) <= n_obj + 2
    # the last frame's live entities are exactly its confirmed tracks (a model and a label each)
    last_tf = [c.rsplit("_", 1)[1] for c in tf_children[max(tf_children)]]      # <name>_<track id>; and the camera
    assert {e.split("/", 1)[1] for e in live if e.startswith("track/")} == {i for i in last_tf if i.isdigit()}


def test_annotations_lie_inside_the_image_on_every_frame(result):
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    rec, out, summary = result
    ann = messages(out, "/csa6d/annotations")
    frames = list(open_recording(rec).frames())
    assert [s for s, *_ in ann] == [f.stamp_ns for f in frames]
    n_lines = 0
    for (_, data, _, _), f in zip(ann, frames):
        a = ImageAnnotations.FromString(data)
        h, w = f.rgb.shape[:2]
        for p in a.points:
            if p.type == p.LINE_LOOP:
                n_lines += 1
                xy = np.array([[q.x, q.y] for q in p.points])
                assert (xy >= 0).all() and (xy[:, 0] <= w - 1).all() and (xy[:, 1] <= h - 1).all()
        assert all(t.text for t in a.texts)
    assert n_lines >= len(frames)
    assert summary["foxglove_ms"]["median_ms"] <= summary["sink_write_ms"]["median_ms"]


def test_an_object_without_mesh_gets_a_box_with_a_warning(caplog):
    from pipeline.foxglove_scene import SceneBuilder
    from recordings.catalogue import Catalogue, ObjectInfo
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, (100, 3))
    b = SceneBuilder(Catalogue([ObjectInfo(1, "thing", 0.17, points=pts)]))
    T = np.eye(4)
    T[2, 3] = 0.6
    u = b.scene_update(2_500_000_001, [{"track_id": 4, "name": "thing", "T": T.ravel().tolist(),
                                        "status": "confirmed", "confidence": 0.876}])
    ent = {e.id: e for e in u.entities}
    label = ent["label/4"]                                  # composed from serialised parts
    assert (label.timestamp.seconds, label.timestamp.nanos) == (2, 500_000_001)
    assert label.frame_id == "thing_4" and label.frame_locked and label.texts[0].text == "thing #4 0.88"
    assert label.texts[0].billboard and label.texts[0].pose.position.z == pytest.approx(pts[:, 2].max() + 0.02)
    assert ent["track/4"].cubes and not ent["track/4"].models and "no mesh" in caplog.text
    same = {"track_id": 4, "name": "thing", "T": T.ravel().tolist(), "status": "confirmed", "confidence": 0.876}
    for k in range(1, 12):                  # a label is sent again when it changed and is label_every (10) frames old
        t = dict(same, confidence=0.876 if k < 5 else 0.5)
        u = b.scene_update(2_500_000_001 + k, [t])
        assert [e.texts[0].text for e in u.entities] == (["thing #4 0.50"] if k == 10 else []), k
    assert b.scene_update_bytes(3_000_000_000, [same]) == b""
    u2 = b.scene_update(1, [])
    assert sorted(d.id for d in u2.deletions) == ["label/4", "track/4"]


def test_scene_can_be_switched_off(tmp_path, result):
    rec = result[0]
    run_inprocess(rec, str(tmp_path / "o.mcap"), load_config(overrides=ORACLE + ["sink.foxglove=false"]))
    assert messages(str(tmp_path / "o.mcap"), "/csa6d/scene") == []


def test_annotations_composed_from_wire_parts_decode_as_the_schema_says():
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
    from pipeline.foxglove_scene import _IA_POINTS, _IA_TEXTS, points_bytes
    f = ImageAnnotations.DESCRIPTOR.fields_by_name
    assert (f["points"].number, f["texts"].number) == (_IA_POINTS, _IA_TEXTS)
    uv = np.array([[0.0, 479.0], [12.25, -3.5], [639.0, 0.0]])
    a = PointsAnnotation(thickness=2)
    a.MergeFromString(points_bytes(uv))
    assert [(p.x, p.y) for p in a.points] == [tuple(r) for r in uv.tolist()] and a.thickness == 2
