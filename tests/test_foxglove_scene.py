"""The Foxglove scene and image annotations the sink writes beside the ROS 2 topics."""
import json

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.inprocess import run_inprocess
from recordings.reader import open_recording
from tests.helpers import write_synth_recording

import foxglove_schemas_protobuf  # noqa: F401  (a declared dependency)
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
    """The field numbers the wire templates are built with are the schema's, and a template
    filled with a frame's values decodes to them."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from pipeline.foxglove_scene import _IA_POINTS, _IA_TEXTS, SceneBuilder
    from recordings.catalogue import Catalogue, ObjectInfo
    f = ImageAnnotations.DESCRIPTOR.fields_by_name
    assert (f["points"].number, f["texts"].number) == (_IA_POINTS, _IA_TEXTS)
    corners = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.03, 0.03) for z in (-0.02, 0.02)])
    b = SceneBuilder(Catalogue([ObjectInfo(1, "brick", 0.1, points=corners)]), outline_directions=8)
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.5]
    a = b.annotations(1_700_000_000_123_456_789, "cam", [{"track_id": 7, "name": "brick", "T": T.ravel().tolist()}],
                      np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), 640, 480)
    loop, box = a.points
    front = sorted({(q.x, q.y) for q in loop.points})          # the face towards the camera, z = 0.48 m
    u, v = 320 + 500 * 0.05 / 0.48, 240 + 500 * 0.03 / 0.48
    assert np.array(front) == pytest.approx(np.array(sorted((x, y) for x in (640 - u, u) for y in (480 - v, v))), abs=1e-3)
    assert len(loop.points) == 8 and len(box.points) == 24 and loop.type == loop.LINE_LOOP
    assert all((p.timestamp.seconds, p.timestamp.nanos) == (1_700_000_000, 123_456_789) for p in (loop, box, a.texts[0]))
    assert a.texts[0].text == "brick #7" and (a.texts[0].position.x, a.texts[0].position.y) == pytest.approx((640 - u, 480 - v))


def _on_boundary(points, poly):
    """Per point (M, 2): the distance to the closed polygon (V, 2) and its place along the
    boundary (arc length from vertex 0, in the polygon's order)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(-1) / np.maximum((ab ** 2).sum(-1), 1e-12)[None], 0, 1)
    d = np.linalg.norm(points[:, None] - (a[None] + t[..., None] * ab[None]), axis=-1)
    e = d.argmin(axis=1)
    length = np.linalg.norm(ab, axis=1)
    return d.min(axis=1), np.r_[0, np.cumsum(length)][e] + t[np.arange(len(points)), e] * length[e], length.sum()


def _area(xy):
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, 1)) - np.dot(y, np.roll(x, 1)))


def test_annotation_outline_goes_once_around_the_hull_of_the_projected_points_and_the_box_its_corners():
    """Against an independent projection (float64, scipy's hull): the outline's 64 points lie on
    the hull of the object's projected outline candidates and go around it once, in its order,
    covering all but a sliver of it; the box's 12 edges join the projected corners; a track
    partly behind the camera keeps only the outline of its points in front and loses its box;
    labels sit at each outline's top left."""
    from scipy.spatial import ConvexHull
    from pipeline.foxglove_scene import SceneBuilder
    from recordings.catalogue import Catalogue, ObjectInfo
    rng = np.random.default_rng(3)
    cat = Catalogue([ObjectInfo(1, "blob", 0.2, points=rng.normal(0, 0.04, (400, 3)) * [1.0, 0.6, 0.3]),
                     ObjectInfo(2, "rod", 0.3, points=rng.uniform(-1, 1, (300, 3)) * [0.12, 0.01, 0.01])])
    b = SceneBuilder(cat, max_outline_points=60)
    K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])

    def pose(angle, t):
        c, s = np.cos(angle), np.sin(angle)
        T = np.eye(4)
        T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        T[:3, 3] = t
        return T

    tracks = [{"track_id": 1, "name": "blob", "T": pose(0.7, [0.05, -0.02, 0.6]).ravel().tolist()},
              {"track_id": 2, "name": "rod", "T": pose(1.3, [-0.1, 0.03, 0.8]).ravel().tolist()},
              {"track_id": 3, "name": "rod", "T": pose(np.pi / 2, [0.0, 0.0, 0.05]).ravel().tolist()}]   # across z = 0
    for some in (tracks[:2], tracks):          # all in front (one test for all), one partly behind
        a = b.annotations(7, "cam", some, K, 640, 480)
        loops = [p for p in a.points if p.type == p.LINE_LOOP]
        boxes = [p for p in a.points if p.type == p.LINE_LIST]
        assert len(loops) == len(some) and len(boxes) == 2 and len(a.texts) == len(some)
        for t, loop, text in zip(some, loops, a.texts):
            cand = b._annotated_points(t["name"])[:-8]
            x = (K @ (np.asarray(t["T"]).reshape(4, 4) @ np.c_[cand, np.ones(len(cand))].T)[:3]).T
            x = np.clip(x[x[:, 2] > 1e-3][:, :2] / x[x[:, 2] > 1e-3][:, 2:], 0, [639, 479])
            ref = x[ConvexHull(x).vertices]                            # counter-clockwise, as the directions turn
            got = np.array([[q.x, q.y] for q in loop.points])
            assert len(got) == 64
            d, along, perimeter = _on_boundary(got, ref)
            assert d.max() < 1e-3 * max(1.0, np.abs(ref).max()), t["track_id"]      # on the hull
            steps = np.diff(np.r_[along, along[0]]) % perimeter
            assert steps.sum() == pytest.approx(perimeter, rel=1e-6)                # once around, in order
            cut = _on_boundary(ref, got)[0].max()                # a hull vertex cut off: within a pixel
            assert cut < 1.0 and _area(ref) - perimeter * cut <= _area(got) <= _area(ref) * (1 + 1e-5)
            assert (text.position.x, text.position.y) == pytest.approx(tuple(ref.min(axis=0)), abs=1e-3)
        for t, box in zip(some, boxes):
            c = b.corners(t["name"])
            x = (K @ (np.asarray(t["T"]).reshape(4, 4) @ np.c_[c, np.ones(8)].T)[:3]).T
            x = np.clip(x[:, :2] / x[:, 2:], 0, [639, 479])
            got = np.array([[q.x, q.y] for q in box.points])
            edges = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
            assert got == pytest.approx(x[np.array(edges).ravel()], abs=1e-3)


def test_the_scene_s_glb_models_load_back_with_their_vertices_faces_and_colours(result):
    """The models embedded in the scene are GLB files that a glTF reader (trimesh's) loads back
    to the catalogue's mesh: its vertices, faces and vertex colours."""
    import io
    import trimesh
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from pipeline.foxglove_scene import glb_of
    rec, out, _ = result
    cat = open_recording(rec).catalogue
    entities = [e for _, data, _, _ in messages(out, "/csa6d/scene") for e in SceneUpdate.FromString(data).entities
                if e.id.startswith("track/")]
    assert entities
    for e in entities:
        obj = cat.by_name(e.frame_id.rsplit("_", 1)[0])
        m = trimesh.load(io.BytesIO(e.models[0].data), file_type="glb", force="mesh", process=False)
        assert np.allclose(m.vertices, obj.mesh_vertices, atol=1e-6) and np.array_equal(m.faces, obj.mesh_faces)
        if getattr(obj, "mesh_colors", None) is not None:
            assert np.array_equal(m.visual.vertex_colors[:, :3], np.asarray(obj.mesh_colors, np.uint8)[:, :3])
    with pytest.raises(ValueError, match="face index 3 beyond the 3 vertices"):
        glb_of(np.zeros((3, 3)), [[0, 1, 3]])
    with pytest.raises(ValueError, match=r"colours \(2, 3\) for 3 vertices"):
        glb_of(np.zeros((3, 3)), [[0, 1, 2]], np.zeros((2, 3)))
