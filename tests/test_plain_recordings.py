"""A user's own recording: plain RGB-D bags as camera drivers write them (no catalogue, labels or
ground truth), the drivers' topic names and encodings, the pre-flight refusals, --objects and
the model sets' catalogues."""
import json
import os

import numpy as np
import pytest

from pipeline.cli import main as cli
from recordings import ros2_msgs as M
from recordings.plain import COLOR_CHOICES, DEPTH_CHOICES, DRIVERS, write_plain
from recordings.reader import open_recording
from recordings.writer import RecordingWriter
from tests.helpers import write_synth_recording


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A synthetic recording of the demo objects (catalogue, labels, ground truth)."""
    return write_synth_recording(tmp_path_factory.mktemp("scene") / "scene.mcap", 4, 7, 160, 120)


def _frames(path):
    return list(open_recording(path).frames())


@pytest.mark.parametrize("driver", sorted(DRIVERS))
def test_each_drivers_topics_are_found_and_the_decoys_left(scene, tmp_path, driver):
    d = DRIVERS[driver]
    plain = tmp_path / f"{driver}.mcap"
    write_plain(scene, plain, driver=driver, decoys=True)
    rec = open_recording(plain)
    assert rec.catalogue is None and not rec.has_ground_truth and rec.streams.gt_label is None
    assert rec.scan.attachments == {} and "csa6d.objects" not in rec.scan.metadata
    st = rec.streams
    assert (st.color.topic, st.depth.topic, st.camera_info.topic) == (d.color, d.depth, d.camera_info)
    for decoy in (d.decoy_depth, d.decoy_ir):
        if decoy:
            assert decoy in rec.scan.by_topic() and decoy in st.why       # written, and named as not taken
    got, ref = _frames(plain), _frames(scene)
    assert len(got) == len(ref) == 4
    np.testing.assert_array_equal(got[2].rgb, ref[2].rgb)
    np.testing.assert_allclose(got[2].depth, np.round(ref[2].depth * 1000) / 1000, atol=1e-6)
    np.testing.assert_array_equal(got[2].K, ref[2].K)


def test_the_same_frames_in_every_encoding_decode_alike(scene, tmp_path):
    ref = _frames(scene)
    depth_mm = [np.round(f.depth * 1000) / 1000 for f in ref]
    for ce in COLOR_CHOICES:
        for de in DEPTH_CHOICES:
            p = tmp_path / f"{ce}-{de}.mcap"
            write_plain(scene, p, color_encoding=ce, depth_encoding=de)
            got = _frames(p)
            assert len(got) == 4, (ce, de)
            rec = open_recording(p)
            assert rec.streams.color.topic.endswith("/compressed") == (ce in ("jpeg", "png"))
            assert rec.streams.depth.topic.endswith("/compressedDepth") == (de == "compressedDepth")
            for g, f, dm in zip(got, ref, depth_mm):
                np.testing.assert_allclose(g.depth, dm, atol=1e-6, err_msg=f"{ce} {de}")
                if ce == "mono8":
                    grey = np.round(f.rgb @ [0.299, 0.587, 0.114])
                    assert np.abs(g.rgb[..., 0] - grey).max() <= 1 and (g.rgb[..., 0] == g.rgb[..., 2]).all()
                elif ce == "jpeg":
                    assert np.abs(g.rgb.astype(int) - f.rgb).mean() < 4
                else:
                    np.testing.assert_array_equal(g.rgb, f.rgb, err_msg=ce)


def _estimates(path):
    from recordings import topics as T
    from recordings.results import read_detections
    return {s: sorted((d.name, tuple(np.round(d.T_cam_obj.ravel(), 6))) for d in dets)
            for s, dets in read_detections(path, T.ESTIMATES)}


def test_plain_bags_in_different_encodings_give_the_same_poses(scene, tmp_path):
    outs = []
    for ce, de in (("rgb8", "16UC1"), ("bgra8", "compressedDepth"), ("png", "32FC1")):
        p = tmp_path / f"{ce}.mcap"
        write_plain(scene, p, color_encoding=ce, depth_encoding=de)
        out = tmp_path / f"{ce}-out.mcap"
        assert cli(["run", str(p), "-o", str(out), "--objects", "demo", "--in-process", "--no-progress",
                    "--set", "source.max_frames=3"]) == 0
        outs.append(_estimates(out))
    assert outs[0] and sum(len(v) for v in outs[0].values()) >= 3
    assert outs[0] == outs[1]
    for s in outs[0]:            # 32FC1 of the millimetres: the same depth to float rounding
        assert [n for n, _ in outs[2][s]] == [n for n, _ in outs[0][s]]
        np.testing.assert_allclose([t for _, t in outs[2][s]], [t for _, t in outs[0][s]], atol=1e-4)


def test_a_plain_bag_runs_with_objects_and_its_output_carries_the_catalogue(scene, tmp_path, capsys):
    from recordings.results import read_metadata
    plain = tmp_path / "plain.mcap"
    write_plain(scene, plain, driver="realsense", decoys=True)
    out = tmp_path / "out.mcap"
    assert cli(["run", str(plain), "-o", str(out), "--objects", "box,can,bowl", "--in-process", "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "segmenter        network models/demo/seg-small.pt (model set demo)" in text
    assert "objects from     model set box,can,bowl" in text
    assert "topics chosen    depth registered to the colour camera by its name" in text
    assert "not taken: /camera/depth/image_rect_raw" in text
    from recordings.catalogue import METADATA_NAME, Catalogue
    from recordings.mcap_io import scan_file
    sc = scan_file(out)
    res_cat = Catalogue.from_metadata(sc.metadata[METADATA_NAME], sc.attachments)
    assert res_cat.names == ["box", "can", "bowl"]
    from recordings.synth.objects import procedural_catalogue
    demo = procedural_catalogue()
    for o in res_cat:                         # the model set's objects, with its indices and meshes
        ref = demo.by_name(o.name)
        assert o.index == ref.index and o.mesh_vertices is not None and o.points is not None
        np.testing.assert_allclose(o.points, ref.points)
    md = read_metadata(str(out), "csa6d.models")
    assert md["segmenter"] == "network" and md["model_set"] == "demo" and md["objects"] == "model set box,can,bowl"
    assert md["segmentation_checkpoint"] == os.path.join("models", "demo", "seg-small.pt")
    names = {d.name for _, dets in __import__("recordings.results", fromlist=["x"]).read_detections(
        str(out), "/csa6d/estimates") for d in dets}
    assert names and names <= {"box", "can", "bowl"}
    # someone else's ground truth: the converted recording of the same frames evaluates the result
    assert cli(["eval", scene, str(out), "--json", str(tmp_path / "ev.json")]) == 0
    ev = json.loads((tmp_path / "ev.json").read_text())
    gt_names = set(open_recording(scene).catalogue.names)
    assert gt_names == {"box", "can", "bowl", "drill"}
    e = ev["all"]["estimates"]
    assert e["instances"] == 16 and e["missed"] >= 4            # the drill was not looked for
    assert ev["box"]["estimates"]["adds_auc"] > 50 and ev["box"]["estimates"]["missed"] == 0
    assert cli(["info", str(out)]) == 0 and "box" in capsys.readouterr().out
    assert cli(["render", str(out), "--input", str(plain), "-o", str(tmp_path / "o.mp4"), "--png",
                str(tmp_path / "png"), "--frames", "0:1"]) == 0
    assert len(os.listdir(tmp_path / "png")) >= 1


def test_a_recording_with_labels_keeps_them_by_default(scene, tmp_path, capsys):
    out = tmp_path / "out.mcap"
    assert cli(["run", scene, "-o", str(out), "--in-process", "--no-progress", "--set", "source.max_frames=2"]) == 0
    text = capsys.readouterr().out
    assert "segmenter chosen label: auto: the recording's label topic /ground_truth/label" in text
    assert "objects from     the recording's catalogue" in text


# --- pre-flight refusals: one line naming file and topic, exit 2, no output ------------------

def _replace_schema(path, name, text):
    """Rewrite ``path`` with schema ``name``'s text replaced (messages, channels kept)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer
    with open(path, "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        msgs = [(ch.id, m.log_time, m.publish_time, m.data) for _, ch, m in r.iter_messages()]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = {s.id: w.register_schema(s.name, s.encoding, text if s.name == name else s.data)
               for s in summ.schemas.values()}
        cid = {c.id: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id]) for c in summ.channels.values()}
        for c, lt, pt, data in msgs:
            w.add_message(cid[c], lt, data, pt)
        w.finish()


def _write(path, color=True, depth=True, info=True, K=None, color_enc="rgb8", depth_shape=None, schema_text=None):
    rng = np.random.default_rng(0)
    with RecordingWriter(path, None) as w:
        for i in range(3):
            st = 1_000_000_000 + i * 33_333_333
            if color:
                rgb = rng.integers(0, 255, (24, 32, 3 if color_enc != "yuv422" else 2), dtype=np.uint8)
                w.write("/camera/color/image_raw", M.IMAGE, M.image_msg(rgb, color_enc, st, "c"), st)
            if depth:
                d = np.full(depth_shape or (24, 32), 900, np.uint16)
                w.write("/camera/aligned_depth_to_color/image_raw", M.IMAGE, M.image_msg(d, "16UC1", st, "c"), st)
            if info:
                k = np.array(K if K is not None else [[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]])
                w.write("/camera/color/camera_info", M.CAMERA_INFO, M.camera_info_msg(k, 32, 24, st, "c"), st)
    if schema_text is not None:                 # the Image schema's text replaced by one its decoder cannot parse
        _replace_schema(path, "sensor_msgs/msg/Image", schema_text)
    return str(path)


@pytest.mark.parametrize("case, match", [
    ("no colour", r"no RGB-D stream: found no colour image topic"),
    ("no depth", r"no RGB-D stream: found no depth image topic"),
    ("no camera info", r"no camera info"),
    ("zero K", r"topic /camera/color/camera_info: intrinsics k = \[0\.0, .* are zero or not finite"),
    ("nan K", r"topic /camera/color/camera_info: intrinsics .* are zero or not finite"),
    ("encoding", r"topic /camera/color/image_raw: encoding 'yuv422' is not a supported colour encoding"),
    ("sizes", r"depth /camera/aligned_depth_to_color/image_raw is 30x20 but colour /camera/color/image_raw is "
              r"32x24: expected depth registered"),
    ("no catalogue", r"has no object catalogue .* --objects SET .* demo: box, can"),
    ("unknown objects", r"--objects 'box,teapot': no model set knows teapot; the model sets and their objects: demo"),
    ("schema", r"topic /camera/color/image_raw: messages of type sensor_msgs/msg/Image cannot be decoded"),
])
def test_every_refusal_comes_before_any_stage_and_leaves_no_output(tmp_path, capsys, case, match):
    import re
    kw = {"no colour": dict(color=False), "no depth": dict(depth=False), "no camera info": dict(info=False),
          "zero K": dict(K=np.zeros((3, 3))), "nan K": dict(K=[[np.nan, 0, 16], [0, 40, 12], [0, 0, 1]]),
          "encoding": dict(color_enc="yuv422"), "sizes": dict(depth_shape=(20, 30)),
          "schema": dict(schema_text=b"wstring label\nuint32 height\n")}.get(case, {})
    rec = _write(tmp_path / "in.mcap", **kw)
    out = tmp_path / "out.mcap"
    args = ["run", rec, "-o", str(out), "--no-progress"]
    args += {"no catalogue": [], "unknown objects": ["--objects", "box,teapot"]}.get(case, ["--objects", "demo"])
    assert cli(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("csa6d run: error: "), err
    assert re.search(match, err[0]), err[0]
    if case not in ("unknown objects",):
        assert rec in err[0]
    assert not out.exists() and not (tmp_path / "out.mcap.part").exists()
    assert os.listdir(tmp_path) == ["in.mcap"]


def test_info_names_a_topic_whose_schema_cannot_be_parsed(tmp_path, capsys):
    rec = _write(tmp_path / "in.mcap", schema_text=b"wstring label\nuint32 height\n")
    rc = cli(["info", rec])
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err and rc in (0, 2)
    assert "/camera/color/image_raw" in out + err


def test_rvl_compressed_depth_is_refused_by_name(scene, tmp_path, capsys):
    from recordings.plain import DRIVERS, plain_messages
    rvl = tmp_path / "rvl.mcap"
    with RecordingWriter(rvl, None) as w:
        for f in _frames(scene):
            for topic, typ, msg in plain_messages(f, DRIVERS["realsense"], "rgb8", "compressedDepth"):
                if typ == M.COMPRESSED_IMAGE:
                    msg = {**msg, "format": "16UC1; compressedDepth rvl"}
                w.write(topic, typ, msg, f.stamp_ns)
    assert cli(["run", str(rvl), "-o", str(tmp_path / "o.mcap"), "--objects", "demo"]) == 2
    err = capsys.readouterr().err
    assert "compressedDepth RVL is not supported" in err and DRIVERS["realsense"].depth + "/compressedDepth" in err
    assert not (tmp_path / "o.mcap").exists()


def test_objects_spec_takes_a_set_or_a_list_from_one_set():
    from pipeline.errors import PipelineError
    from pipeline.model_choice import objects_catalogue
    from pipeline.config import DEFAULT_CONFIG
    base = os.path.dirname(DEFAULT_CONFIG)
    cat, s = objects_catalogue("ycbv", base)
    assert s.name == "ycbv" and len(cat) == 21 and cat.by_name("025_mug").index == 14
    mug = cat.by_name("025_mug")
    assert mug.mesh_vertices.shape[0] > 7000 and mug.mesh_colors is not None and mug.points.shape == (2621, 3)
    assert cat.by_name("061_foam_brick").symmetry.symmetric and not mug.symmetry.symmetric
    cat, s = objects_catalogue("025_mug, 006_mustard_bottle", base)
    assert s.name == "ycbv" and cat.names == ["006_mustard_bottle", "025_mug"] and cat.by_name("025_mug").index == 14
    with pytest.raises(PipelineError, match="no one model set knows all of box, 025_mug"):
        objects_catalogue("box,025_mug", base)


def test_print_config_names_the_file_it_used(capsys, tmp_path):
    from pipeline.config import DEFAULT_CONFIG
    assert cli(["run", "--print-config", "--objects", "ycbv"]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"# csa6d run --print-config: {DEFAULT_CONFIG} with --set source.objects=\"ycbv\"")
    assert 'objects = "ycbv"' in out and 'segmenter = "auto"' in out


def test_objects_the_network_masks_are_dropped_when_no_pose_explains_their_depth(scene):
    """estimate.verify.min_score: with the network's masks a poor fit is not reported; the
    recording's label masks name objects that are there and are never dropped."""
    import copy
    _, est, p = _stages(scene, "estimate.verify.min_score=0.999", 'track.mode="estimate"')
    assert p.meta["masks_by"] == "label" and len(p.meta["masks"]) >= 3
    by_label = est.step(copy.deepcopy(p))[0]
    scores = [e["verify"]["score"] for e in by_label.meta["estimates"]]
    assert len(scores) >= 3 and max(scores) < 0.999            # all kept although none fits that well
    p.meta["masks_by"] = "network"
    by_net = est.step(p)[0]
    assert by_net.meta["estimates"] == []
    reasons = [s["reason"] for s in by_net.meta["skipped"]]
    assert len(reasons) == len(scores) and all("poor fit: verification score" in r for r in reasons)
    assert est.counts["poor_fit"] == len(scores)
    est.close()


def test_an_object_fitted_to_a_sliver_of_its_mask_is_dropped_by_its_support(scene):
    """estimate.verify.min_support: at the ground-truth pose most of an object's camera-facing
    model points fall in its full mask, few in a narrow strip of it; with the network's masks an
    object so posed on a strip is dropped (the reason names the key), with label masks kept."""
    import copy
    from fitting.verify import mask_support
    src, est, p = _stages(scene, 'track.mode="estimate"', "estimate.verify.min_score=0", "estimate.verify.min_support=0.6")
    K = np.asarray(p.meta["K"], float).reshape(3, 3)
    drill = next(m for m in p.meta["masks"] if m["name"] == "drill")
    full = np.asarray(p.arrays["mask"]) == drill["index"]
    T = np.asarray(next(o["T"] for o in p.meta["gt"]["objects"] if o["name"] == "drill"), float).reshape(4, 4)
    pts = src.catalogue.by_name("drill").points
    cols = np.nonzero(full.any(axis=0))[0]
    strip = full.copy()
    strip[:, cols[0] + len(cols) // 3:] = False                          # its first third, column-wise
    assert mask_support(T, full, K, pts) > 0.8 and mask_support(T, strip, K, pts) < 0.45
    p.meta["masks"] = [drill]
    p.arrays["mask"] = np.where(strip, drill["index"], 0).astype(np.uint8)
    p.meta["masks_by"] = "network"
    out = est.step(copy.deepcopy(p))[0]
    assert out.meta["estimates"] == [] and est.counts["poor_fit"] == 1
    assert "estimate.verify.min_support 0.6" in out.meta["skipped"][0]["reason"]
    p.meta["masks_by"] = "label"
    assert [e["name"] for e in est.step(p)[0].meta["estimates"]] == ["drill"]
    est.close()


def test_objects_the_network_masks_are_dropped_when_their_model_is_far_brighter_or_darker_than_the_image(scene):
    """estimate.verify.max_brightness: a pose that fits the depth but whose textured model is far
    brighter or darker than the image there is not reported for the network's masks; the
    estimates carry the ratio; the recording's label masks are never dropped."""
    import copy
    _, est, p = _stages(scene, "estimate.verify.min_score=0", "estimate.verify.max_brightness=0.8", 'track.mode="estimate"')
    p.meta["masks_by"] = "network"
    kept = est.step(copy.deepcopy(p))[0]
    ratios = [e["verify"]["brightness"] for e in kept.meta["estimates"]]
    assert len(ratios) >= 3 and all(r is not None and abs(r) < 0.8 for r in ratios)   # the objects themselves
    p.arrays["rgb"] = (np.asarray(p.arrays["rgb"]) // 8).astype(np.uint8)    # the same depth, almost black
    gone = est.step(copy.deepcopy(p))[0]
    assert gone.meta["estimates"] == []
    reasons = [s["reason"] for s in gone.meta["skipped"]]
    assert len(reasons) == len(ratios) and all("estimate.verify.max_brightness" in r for r in reasons)
    p.meta["masks_by"] = "label"
    assert len(est.step(p)[0].meta["estimates"]) == len(ratios)
    est.close()


def test_a_dropped_object_whose_mask_stays_put_is_not_searched_again_for_reject_memory_frames(scene):
    """estimate.verify.reject_memory: a poor fit of the network's masks in frame k is dropped
    without a search in frame k + 1 when its mask overlaps the dropped one (IoU >= reject_iou),
    for at most reject_memory frames in a row; a mask elsewhere is searched again."""
    import copy
    _, est, p = _stages(scene, "estimate.verify.min_score=0.999", "estimate.verify.reject_memory=2", 'track.mode="estimate"',
                        "estimate.verify.confirm_new=false")       # (the masks moved away would wait a frame)
    p.meta["masks_by"] = "network"
    n = len(p.meta["masks"])

    def frame(seq, shift=0):
        q = copy.deepcopy(p)
        q.seq = seq
        q.arrays["mask"] = np.roll(np.asarray(q.arrays["mask"]), shift, axis=1)
        return est.step(q)[0]
    first = frame(0)
    assert first.meta["estimates"] == [] and est.counts["poor_fit"] == n and est.counts["network"] == n
    for seq in (1, 2):                                   # held: no search (estimate replicas never hold: each sees every N-th frame)
        r = frame(seq)
        assert r.meta["estimates"] == [] and all("dropped in frame" in s["reason"] for s in r.meta["skipped"])
    assert est.counts["network"] == n and est.counts["poor_fit_held"] == 2 * n
    frame(3)                                             # reject_memory frames held: searched again
    assert est.counts["network"] == 2 * n
    frame(4, shift=40)                                   # the masks moved away: searched
    assert est.counts["network"] == 3 * n
    held = est.counts["poor_fit_held"]
    frame(6)                                             # back where they were dropped in frame 3, two frames
    assert est.counts["network"] == 3 * n                # between (GAP_FRAMES), within its hold (doubled: 4): held
    assert est.counts["poor_fit_held"] == held + n
    frame(10)                                            # 7 frames after their last search: searched
    assert est.counts["network"] == 4 * n
    est.close()


def test_a_dropped_region_is_not_searched_again_under_another_name(scene):
    """estimate.verify.reject_memory / reject_flat_m: a region of the network's dropped as a poor
    fit in frame k is held in frame k + 1 also when the network names it another object (a patch
    of the table here, as a keyboard on a real desk, and the drill's region). With
    reject_memory = 0 only the flat patch is held so (reject_flat_frames); with both off, both
    are searched again."""
    import copy
    for memory, flat, searched in ((3, 0.015, 0), (0, 0.015, 1), (0, 0.0, 2)):
        src, est, p = _stages(scene, "estimate.verify.min_score=0.999", f"estimate.verify.reject_flat_m={flat}",
                              f"estimate.verify.reject_memory={memory}", 'track.mode="estimate"')
        label, depth = np.asarray(p.arrays["mask"]), np.asarray(p.arrays["depth"])
        y, x = _table_patch(label, depth)
        patch = np.zeros_like(label)
        patch[y:y + 14, x:x + 36] = 1
        drill = next(m for m in p.meta["masks"] if m["name"] == "drill")
        obj = label == drill["index"]

        def frame(seq, patch_name, obj_name):
            q = copy.deepcopy(p)
            q.seq = seq
            idx = {n: src.catalogue.by_name(n).index for n in (patch_name, obj_name)}
            q.arrays["mask"] = np.where(patch > 0, idx[patch_name], np.where(obj, idx[obj_name], 0)).astype(np.uint8)
            q.meta["masks"] = [{"name": n, "index": i, "pixels": int((q.arrays["mask"] == i).sum())} for n, i in idx.items()]
            q.meta["masks_by"] = "network"
            return est.step(q)[0]
        frame(0, "can", "box")
        assert est.counts["network"] == 2 and est.counts["poor_fit"] == 2
        r = frame(1, "bowl", "can")                     # both renamed
        assert est.counts["network"] == 2 + searched
        held = sorted(s["reason"] for s in r.meta["skipped"] if "dropped in frame 0" in s["reason"])
        assert len(held) == 2 - searched
        if flat:                                        # the patch, dropped as the can
            assert any("a flat region" in h and "as can" in h for h in held)
        est.close()


def test_a_new_region_is_searched_once_seen_again(scene):
    """estimate.verify.confirm_new: after the first segmented frame, a region of the network's
    that overlaps none of the last frames' regions waits a frame (reported as skipped); seen
    again, it is searched. Label masks are never kept waiting."""
    import copy
    for confirm, searched in ((True, [1, 2, 3, 5]), (False, [1, 2, 4, 6])):      # objects searched, in all
        src, est, p = _stages(scene, 'track.mode="estimate"', f"estimate.verify.confirm_new={str(confirm).lower()}")
        label = np.asarray(p.arrays["mask"])
        keep = [m for m in p.meta["masks"] if m["name"] in ("drill", "box")]
        drill = next(m for m in keep if m["name"] == "drill")

        def frame(seq, with_drill, by="network"):
            q = copy.deepcopy(p)
            q.seq = seq
            q.meta["masks"] = [m for m in keep if with_drill or m is not drill]
            q.arrays["mask"] = np.where(np.isin(label, [m["index"] for m in q.meta["masks"]]), label, 0).astype(np.uint8)
            q.meta["masks_by"] = by
            return est.step(q)[0]
        counts = []
        for seq, with_drill in ((0, False), (1, False), (2, True), (3, True)):
            r = frame(seq, with_drill)
            counts.append(est.counts["network"])         # the box each frame, the drill from frame 2 or 3
            if seq == 2 and confirm:
                assert [s["name"] for s in r.meta["skipped"] if "confirm_new" in s["reason"]] == ["drill"]
        est.close()
        assert counts == searched, confirm
    src, est, p = _stages(scene, 'track.mode="estimate"')
    for seq in (0, 1):
        frame(seq, seq == 1, by="label")
    assert est.counts["network"] == 3 and est.counts["unconfirmed"] == 0
    est.close()


def test_a_region_dropped_again_after_its_hold_is_held_twice_as_long(scene):
    """estimate.verify.reject_memory_max: a region dropped, held for reject_memory frames,
    searched and dropped again is held for twice as long, up to reject_memory_max frames."""
    import copy
    from pipeline.stages.estimate import Dropped
    from pipeline.config import load_config
    c = load_config(None, ["estimate.verify.reject_memory=2", "estimate.verify.reject_memory_max=5"]).estimate.verify
    assert [Dropped(None, 0, 0, False, k).hold(c) for k in (1, 2, 3, 4)] == [2, 4, 5, 5]
    src, est, p = _stages(scene, "estimate.verify.min_score=0.999", "estimate.verify.reject_memory=2",
                          "estimate.verify.reject_memory_max=8", "estimate.verify.reject_flat_m=0", 'track.mode="estimate"')
    drill = next(m for m in p.meta["masks"] if m["name"] == "drill")
    searched = []
    for seq in range(12):
        q = copy.deepcopy(p)
        q.seq = seq
        q.arrays["mask"] = np.where(np.asarray(p.arrays["mask"]) == drill["index"], drill["index"], 0).astype(np.uint8)
        q.meta["masks"], q.meta["masks_by"] = [drill], "network"
        before = est.counts["network"]
        est.step(q)
        if est.counts["network"] > before:
            searched.append(seq)
    assert searched == [0, 3, 8]            # held 2 frames after frame 0, then 4 after frame 3
    est.close()


def test_a_dropped_region_is_held_where_it_reappears_after_a_gap_and_where_it_halved(scene):
    """A dropped region stays held for its hold, also after frames without it (more than
    GAP_FRAMES); a region half its size with 0.8 of it inside (IoU 0.38, under reject_iou) is
    the same region, one 0.8 inside but under half its size is not."""
    import copy
    from pipeline.stages import estimate as E
    src, est, p = _stages(scene, "estimate.verify.min_score=0.999", "estimate.verify.reject_memory=6",
                          "estimate.verify.reject_memory_max=0", "estimate.verify.reject_flat_m=0",
                          "estimate.verify.confirm_new=false", 'track.mode="estimate"')
    drill = next(m for m in p.meta["masks"] if m["name"] == "drill")
    whole = np.asarray(p.arrays["mask"]) == drill["index"]
    rows, cols = np.nonzero(whole)
    order = np.lexsort((cols, rows))                     # the region's pixels, top row first
    n = len(order)

    def part(share_inside, share_outside):
        """The first share_inside of the region's pixels and share_outside of its size below it."""
        m = np.zeros_like(whole)
        m[rows[order[:int(share_inside * n)]], cols[order[:int(share_inside * n)]]] = True
        below = np.zeros_like(whole)
        below[rows.max() + 1:, :] = True
        r, c = np.nonzero(below & ~whole)
        m[r[:int(share_outside * n)], c[:int(share_outside * n)]] = True
        return m
    half = part(0.42, 0.1)           # 0.52 of the size, 0.81 of it inside: IoU 0.38
    small = part(0.36, 0.09)         # 0.45 of the size: more than SIZE_RATIO smaller
    assert E._same_region(half, whole, 0.5) > 0 and E._same_region(small, whole, 0.5) == 0.0
    assert E._iou(half, whole) < 0.5

    def frame(seq, mask):
        q = copy.deepcopy(p)
        q.seq = seq
        q.arrays["mask"] = np.where(mask, drill["index"], 0).astype(np.uint8) if mask is not None \
            else np.zeros_like(whole, np.uint8)
        q.meta["masks"] = [{**drill, "pixels": int(mask.sum())}] if mask is not None else []
        q.meta["masks_by"] = "network"
        before = est.counts["network"]
        est.step(q)
        return est.counts["network"] > before
    searched = [seq for seq, m in [(0, whole), (1, None), (2, None), (3, None), (4, whole), (5, half), (6, whole),
                                   (7, whole)] if frame(seq, m)]
    assert searched == [0, 7]         # held in 4-6 (a gap of 3 frames before), searched after its 6 frames
    assert not frame(8, whole) and frame(9, small)
    est.close()


def test_a_held_region_is_matched_where_it_was_held_in_the_frames_before(scene):
    """A patch of clutter drifts across the image as the camera moves and shrinks for a frame: a
    held region is matched against where it was held in the last HELD_BEFORE frames too, not only
    the last one and where it was searched (the region of frame 3 here matches frame 1's only)."""
    import copy
    from pipeline.stages import estimate as E
    drifts = {}
    for before in (E.HELD_BEFORE, 0):
        src, est, p = _stages(scene, "estimate.verify.min_score=0.999", "estimate.verify.reject_memory=6",
                              "estimate.verify.reject_memory_max=0", "estimate.verify.reject_flat_m=0",
                              "estimate.verify.confirm_new=false", 'track.mode="estimate"')
        drill = next(m for m in p.meta["masks"] if m["name"] == "drill")
        m0 = np.asarray(p.arrays["mask"]) == drill["index"]
        step = next(k for k in range(1, m0.shape[1]) if E._iou(m0, np.roll(m0, 2 * k, axis=1)) < 0.4)
        m1, m3 = np.roll(m0, step, axis=1), np.roll(m0, 2 * step, axis=1)
        m2 = m1 & (np.arange(m0.shape[1]) < np.median(np.nonzero(m1)[1]) + 2)[None, :]     # m1's left half
        assert E._same_region(m1, m0, 0.5) and E._same_region(m2, m1, 0.5) and E._same_region(m3, m1, 0.5)
        assert not E._same_region(m3, m0, 0.5) and not E._same_region(m3, m2, 0.5)

        def frame(seq, mask):
            q = copy.deepcopy(p)
            q.seq = seq
            q.arrays["mask"] = np.where(mask, drill["index"], 0).astype(np.uint8)
            q.meta["masks"] = [{**drill, "pixels": int(mask.sum())}]
            q.meta["masks_by"] = "network"
            n = est.counts["network"]
            est.step(q)
            return est.counts["network"] > n
        E.HELD_BEFORE, kept = before, E.HELD_BEFORE
        try:
            drifts[before] = [seq for seq, m in enumerate((m0, m1, m2, m3)) if frame(seq, m)]
        finally:
            E.HELD_BEFORE = kept
        est.close()
    assert drifts == {E.HELD_BEFORE: [0], 0: [0, 3]}


def test_a_region_whose_object_fits_no_pose_is_reported_as_the_alternative_that_fits(scene):
    """The segmentation network's region named as an object whose shape fits no pose there is
    searched as its alternatives; the one that fits is reported in its place (instead_of)."""
    src, est, p = _stages(scene, 'track.mode="estimate"')
    by_name = {m["name"]: m for m in p.meta["masks"]}
    assert {"drill", "can"} <= set(by_name)
    drill, can = by_name["drill"], src.catalogue.by_name("can").index   # the drill's region, named the can
    p.meta["masks"] = [{**drill, "name": "can", "index": can, "alternatives": ["drill"]}]
    p.meta["masks_by"] = "network"
    p.arrays["mask"] = np.where(np.asarray(p.arrays["mask"]) == drill["index"], can, 0).astype(np.uint8)
    out = est.step(p)[0].meta["estimates"]
    assert [(e["name"], e.get("instead_of")) for e in out] == [("drill", "can")]
    assert est.counts["by_alternative"] == 1
    est.close()


def test_a_flat_region_whose_object_fits_no_pose_is_not_searched_as_its_alternatives(scene):
    """estimate.verify.flat_alternatives = false (the default): a region thinner than
    reject_flat_m (a patch of the table, named the can) whose object fits no pose is dropped
    without a search as the objects it may be instead; with true it is searched as those too
    (and the drill fits it well enough to be reported)."""
    calls = {}
    for flat_alts in (False, True):
        src, est, p = _stages(scene, 'track.mode="estimate"', f"estimate.verify.flat_alternatives={str(flat_alts).lower()}")
        label, depth = np.asarray(p.arrays["mask"]), np.asarray(p.arrays["depth"])
        y, x = _table_patch(label, depth)
        can = src.catalogue.by_name("can").index
        p.arrays["mask"] = np.zeros_like(label)
        p.arrays["mask"][y:y + 14, x:x + 36] = can
        p.meta["masks"] = [{"name": "can", "index": can, "pixels": 14 * 36, "alternatives": ["drill", "box"]}]
        p.meta["masks_by"] = "network"
        searched = []
        once = est._search_once
        est._search_once = lambda rgb, depth, K, sel, *a: searched.append(sorted(sel)) or once(rgb, depth, K, sel, *a)
        r = est.step(p)[0]
        names = {e["name"] for e in r.meta["estimates"]}
        if flat_alts:           # (the drill's model fits this patch of the table: a false object)
            assert names <= {"drill", "box"}
        else:
            assert names == set() and est._rejected[0].flat
        calls[flat_alts] = searched
        est.close()
    assert calls == {False: [["can"]], True: [["can"], ["box", "drill"]]}


def test_a_region_found_as_another_object_is_searched_as_that_object_first(scene):
    """A region the network names the can, found to be the drill (``instead_of``), is searched as
    the drill first in the next frames: one search, not the can's and then the drill's. Where the
    can's own region is so named, the drill fits no pose and the can is found, under its own name."""
    import copy
    src, est, p = _stages(scene, 'track.mode="estimate"', "estimate.verify.confirm_new=false")
    by_name = {m["name"]: m for m in p.meta["masks"]}
    drill, can = by_name["drill"], by_name["can"]
    can_index = src.catalogue.by_name("can").index
    label = np.asarray(p.arrays["mask"])

    def frame(seq, region):
        q = copy.deepcopy(p)
        q.seq = seq
        q.meta["masks"] = [{**region, "name": "can", "index": can_index, "alternatives": ["drill"]}]
        q.meta["masks_by"] = "network"
        q.arrays["mask"] = np.where(label == region["index"], can_index, 0).astype(np.uint8)
        return est.step(q)[0].meta["estimates"]
    assert [(e["name"], e.get("instead_of")) for e in frame(0, drill)] == [("drill", "can")]
    assert est.counts["poor_fit"] == 1 and est.counts["network"] == 1        # the can's search, then the drill's
    assert [(e["name"], e.get("instead_of")) for e in frame(1, drill)] == [("drill", "can")]
    assert est.counts["poor_fit"] == 1 and est.counts["by_alternative"] == 2   # the drill's search alone
    assert [(e["name"], e.get("instead_of")) for e in frame(2, can)] == [("can", None)]
    assert est.counts["poor_fit"] == 2                                       # the drill's search, then the can's
    est.close()


def test_a_tracked_object_takes_a_region_named_otherwise_at_once_where_it_lost_its_own(scene):
    """Refine mode: the drill is tracked and the network names its region the can, with the
    drill among the region's next objects. With no region named the drill, the region is refined
    as the tracked drill at once; where that fit is poor, the region is searched under its own
    name (and found to be the drill: ``instead_of``). Where the drill has a region of its own name
    too (a patch of the table here), the can's region is taken only after the can was dropped as a
    poor fit in the frame before (the patch is then not searched: ``displaced``). A region so
    renamed that fits nothing is remembered as dropped (by its mask) without the stage failing."""
    import copy
    src, est, p = _stages(scene, 'track.mode="refine"', "track.reinit_every=0")
    by_name = {m["name"]: m for m in p.meta["masks"]}
    drill, can = by_name["drill"], src.catalogue.by_name("can").index
    T_drill = next(o["T"] for o in p.meta["gt"]["objects"] if o["name"] == "drill")
    label, depth = np.asarray(p.arrays["mask"]), np.asarray(p.arrays["depth"])
    p.meta["masks"] = [{**drill, "name": "can", "index": can, "alternatives": ["drill"]}]
    p.meta["masks_by"] = "network"
    p.arrays["mask"] = np.where(label == drill["index"], can, 0).astype(np.uint8)

    def frame(seq, stage=est, q=p):
        q = copy.deepcopy(q)
        q.seq = seq
        stage.feedback({"seq": seq - 1, "poses": [{"name": "drill", "T": T_drill}]})
        return [(e["name"], e.get("instead_of"), "refined" in e) for e in stage.step(q)[0].meta["estimates"]]
    assert frame(1) == [("drill", None, True)] and est.counts["by_alternative"] == 1
    est.close()
    _, fails, _ = _stages(scene, 'track.mode="refine"', "track.reinit_every=0", "track.refine_min_score=0.999")
    assert frame(1, fails) == [("drill", "can", False)]         # the refinement failed: searched as the can
    assert fails.counts["refine_failed"] == 1 and fails.counts["by_alternative"] == 1
    fails.close()
    y, x = _table_patch(label, depth)
    both = copy.deepcopy(p)
    drill_index = src.catalogue.by_name("drill").index
    both.arrays["mask"][y:y + 14, x:x + 36] = drill_index
    both.meta["masks"].append({"name": "drill", "index": drill_index, "pixels": 14 * 36})
    _, own, _ = _stages(scene, 'track.mode="refine"', "track.reinit_every=0")
    frame(1, own, both)                       # the can's region searched as the can, the patch as the drill
    assert own.counts["displaced"] == 0 and {d.name for d in own._rejected} >= {"can"}
    assert frame(2, own, both) == [("drill", None, True)] and own.counts["displaced"] == 1
    own.close()
    from pipeline.stages.estimate import Dropped
    _, poor, _ = _stages(scene, 'track.mode="refine"', "track.reinit_every=0", "estimate.verify.min_score=0.999",
                         "track.refine_min_score=0.999")
    poor._rejected.append(Dropped(np.asarray(p.arrays["mask"]) == can, 1, 1, name="can"))
    assert frame(2, poor) == [] and {d.name for d in poor._rejected} == {"drill"}       # dropped, by the region's mask
    poor.close()


def test_a_tracked_object_whose_region_was_cut_in_two_refines_on_both_parts(scene):
    """Refine mode, the drill and the box tracked: the drill's region cut in two, its left half
    named the drill, the right half the box; the box's own region named the bowl (the bowl
    dropped in the frame before, the box among its alternatives), so the box refines there and
    gives up the right half. The drill, fitting poorly on its left half alone, refines on both
    halves (``joined``) instead of a search; with no part given up (JOIN_COVERAGE out of reach) it
    is searched."""
    import copy
    from pipeline.stages import estimate as E
    out = {}
    for join in (E.JOIN_COVERAGE, 1.1):
        src, est, p = _stages(scene, 'track.mode="refine"', "track.reinit_every=0")
        idx = {n: src.catalogue.by_name(n).index for n in ("drill", "box", "bowl")}
        label, depth = np.asarray(p.arrays["mask"]), np.asarray(p.arrays["depth"], np.float32)
        K = np.asarray(p.meta["K"], float).reshape(3, 3)
        T = {o["name"]: o["T"] for o in p.meta["gt"]["objects"]}
        drill, box = label == idx["drill"], label == idx["box"]
        left = drill & (np.arange(label.shape[1]) < np.median(np.nonzero(drill)[1]))[None, :]
        assert est._refined("drill", np.reshape(T["drill"], (4, 4)), depth, K, left) is None
        mask = np.zeros_like(label)
        mask[left], mask[drill & ~left], mask[box] = idx["drill"], idx["box"], idx["bowl"]
        q = copy.deepcopy(p)
        q.seq = 1
        q.arrays["mask"] = mask
        q.meta["masks"] = [{"name": "drill", "index": idx["drill"], "pixels": int(left.sum())},
                           {"name": "box", "index": idx["box"], "pixels": int((drill & ~left).sum())},
                           {"name": "bowl", "index": idx["bowl"], "pixels": int(box.sum()), "alternatives": ["box"]}]
        q.meta["masks_by"] = "network"
        est._rejected.append(E.Dropped(box, 0, 0, name="bowl"))
        est.feedback({"seq": 0, "poses": [{"name": n, "T": T[n]} for n in ("drill", "box")]})
        E.JOIN_COVERAGE, kept = join, E.JOIN_COVERAGE
        try:
            r = est.step(q)[0]
        finally:
            E.JOIN_COVERAGE = kept
        out[join] = ({e["name"]: "refined" in e for e in r.meta["estimates"]},
                     {k: est.counts[k] for k in ("displaced", "joined", "network")})
        est.close()
    assert out[E.JOIN_COVERAGE] == ({"box": True, "drill": True}, {"displaced": 1, "joined": 1, "network": 0})
    assert out[1.1][1]["joined"] == 0 and out[1.1][1]["network"] == 1


def test_a_tracked_object_takes_a_region_named_otherwise_where_its_pose_lies(scene):
    """Refine mode, the drill tracked, its region named the can: it refines there only with at
    least SWAP_COVERAGE of it at its predicted pose inside the region (a pose elsewhere: the region
    is searched, and found the drill again); a region found as another object stays "explained as
    another" for reject_memory frames, doubled each time in a row its re-search finds it so again,
    and the tracked object refines there also when the segmentation no longer gives it as an
    alternative. On a full frame (track.reinit_every) the tracked drill leads the region's
    alternatives, also where the segmentation gave it none."""
    import copy
    src, est, p = _stages(scene, 'track.mode="refine"', "track.reinit_every=8")
    by_name = {m["name"]: m for m in p.meta["masks"]}
    drill, can = by_name["drill"], src.catalogue.by_name("can").index
    T_drill = np.asarray(next(o["T"] for o in p.meta["gt"]["objects"] if o["name"] == "drill"), float).reshape(4, 4)
    away = T_drill.copy()
    away[0, 3] += 0.5
    p.meta["masks"] = [{**drill, "name": "can", "index": can, "alternatives": ["drill"]}]
    p.meta["masks_by"] = "network"
    p.arrays["mask"] = np.where(np.asarray(p.arrays["mask"]) == drill["index"], can, 0).astype(np.uint8)

    def frame(seq, T=T_drill, alternatives=("drill",)):
        q = copy.deepcopy(p)
        q.seq = seq
        q.meta["masks"][0]["alternatives"] = list(alternatives)
        est.feedback({"seq": seq - 1, "poses": [{"name": "drill", "T": T}]})
        return [(e["name"], e.get("instead_of"), "refined" in e) for e in est.step(q)[0].meta["estimates"]]
    assert [est._instead_window(k) for k in (1, 2, 3, 5)] == [3, 6, 12, 30]
    assert frame(1, away) == [("drill", "can", False)] and est._instead["can"] == (1, 1, "drill")
    assert frame(2, away) == [("drill", "can", False)] and est._instead["can"] == (2, 2, "drill")
    for seq in range(3, 8):
        assert frame(seq, alternatives=()) == [("drill", None, True)], seq
    assert frame(8, alternatives=()) == [("drill", "can", False)]     # a full frame: the tracked drill tried
    est.close()


def _table_patch(label: np.ndarray, depth: np.ndarray, h: int = 14, w: int = 36) -> tuple[int, int]:
    """Top-left (row, column) of an h x w patch of the table (no object, depth everywhere), the
    lowest one first."""
    bg = (label == 0) & (depth > 0)
    return next((y, x) for y in range(label.shape[0] - h - 2, 0, -4) for x in range(0, label.shape[1] - w - 4, 4)
                if bg[y:y + h, x:x + w].all())


def _stages(scene, *overrides):
    """Source, segment and estimate stages of ``scene`` under the default config with
    ``overrides`` (verification in the estimate process), and its first segmented packet."""
    from pipeline.config import load_config
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config(None, ["estimate.verify_workers=1", *overrides])
    src = SourceStage(cfg, scene)
    seg, est = SegmentStage(cfg, src.catalogue), EstimateStage(cfg, src.catalogue)
    return src, est, seg.step(next(iter(src.packets())))[0]


def test_frames_the_network_leaves_out_follow_the_objects_posed_before(scene):
    """segment.every: the segmentation network segments every N-th frame (and the full frames of
    track.reinit_every); on a frame between (masks_by = "tracks") the estimate stage refines
    the objects it posed in the frame before, at the depth near their models
    (track.follow_distance_m), without a search, and gives the packet their masks; an object
    not posed in the frame before is not followed."""
    import copy
    from pipeline.stages.segment import SegmentStage
    from pipeline.config import load_config
    cfg = load_config(None, ["segment.every=3", "track.reinit_every=4"])
    seg = SegmentStage(cfg, open_recording(scene).catalogue)
    assert [seq for seq in range(10) if not seg._skips(seq)] == [0, 3, 4, 6, 8, 9]
    src, est, p = _stages(scene, 'track.mode="refine"', "track.reinit_every=0")
    first = est.step(copy.deepcopy(p))[0].meta["estimates"]
    posed = {e["name"] for e in first}
    assert len(posed) >= 2
    searches = est.counts["network"]
    frames = list(src.packets())
    q = copy.deepcopy(frames[1])
    q.arrays.pop("gt_label", None)
    q.arrays["mask"] = np.zeros(np.shape(q.arrays["depth"]), np.uint8)
    q.meta["masks"], q.meta["masks_by"] = [], "tracks"
    out = est.step(q)[0]
    assert est.counts["network"] == searches                   # no search
    got = {e["name"]: np.asarray(e["T"]).reshape(4, 4) for e in out.meta["estimates"]}
    assert set(got) == posed and all("refined" in e for e in out.meta["estimates"])
    gt = {o["name"]: np.asarray(o["T"]).reshape(4, 4) for o in q.meta["gt"]["objects"]}
    for name, T in got.items():
        assert np.linalg.norm(T[:3, 3] - gt[name][:3, 3]) < 0.01, name
    assert {m["name"] for m in out.meta["masks"]} == posed
    est._kept = {}                                          # nothing posed in the frame before: nothing followed
    q = copy.deepcopy(frames[2])
    q.arrays["mask"] = np.zeros(np.shape(q.arrays["depth"]), np.uint8)
    q.meta["masks"], q.meta["masks_by"] = [], "tracks"
    assert est.step(q)[0].meta["estimates"] == []
    est.close()
