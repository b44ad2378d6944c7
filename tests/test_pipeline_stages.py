"""The stage objects without transport: the in-process run and what the sink writes."""
import json

import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.inprocess import run_inprocess
from pipeline.oracle import OracleEstimator
from pipeline.config import OracleConfig
from recordings.info import inspect
from recordings.reader import open_recording
from recordings.results import read_detections, read_metadata
from tests.helpers import write_synth_recording


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return write_synth_recording(tmp_path_factory.mktemp("rec") / "s.mcap", 10, 9, 128, 96)


def test_copy_input_makes_the_output_a_full_recording(recording, tmp_path):
    out = tmp_path / "o.mcap"
    cfg = load_config(overrides=["estimate.estimator=oracle", "sink.copy_input=true"])
    s = run_inprocess(recording, str(out), cfg)
    assert s["frames"] == 10 and s["complete"]
    a, b = list(open_recording(recording).frames()), list(open_recording(out).frames())
    assert len(a) == len(b) == 10
    for x, y in zip(a, b):
        assert x.stamp_ns == y.stamp_ns
        np.testing.assert_array_equal(x.rgb, y.rgb)
        np.testing.assert_array_equal(x.depth, y.depth)
    info = inspect(out)
    assert info.catalogue.names == open_recording(recording).catalogue.names
    topics = {c.topic for c in info.scan.channels}
    assert {"/csa6d/estimates", "/csa6d/tracks", "/tf"} <= topics
    summary = json.loads(read_metadata(out, "csa6d.run")["summary_json"])
    assert summary["frames"] == 10 and summary["stream_fps"] > 0      # frames/s between first and last write
    assert json.loads(read_metadata(out, "csa6d.config")["toml_json"])["estimate"]["estimator"] == "oracle"


def test_estimates_and_tracks_carry_names_scores_ids_covariance(recording, tmp_path):
    out = tmp_path / "o.mcap"
    run_inprocess(recording, str(out), load_config(overrides=["estimate.estimator=oracle"]))
    gt = list(open_recording(recording).frames())
    est = read_detections(out, "/csa6d/estimates")
    tr = read_detections(out, "/csa6d/tracks")
    assert [s for s, _ in est] == [f.stamp_ns for f in gt]
    names = {o.name for o in gt[0].gt.objects}
    assert {d.name for d in est[0][1]} <= names and est[0][1]
    assert all(d.score == 1.0 and d.id for d in est[-1][1])
    last = tr[-1][1]
    assert last and all(d.id for d in last)
    for d in last:
        cov = d.covariance
        assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
        assert np.isclose(np.linalg.det(d.T_cam_obj[:3, :3]), 1.0)


def test_oracle_noise_statistics_and_determinism():
    T = np.eye(4)
    gt = [{"name": "a", "T": T.ravel().tolist()}]
    o = OracleEstimator(OracleConfig(translation_sigma_m=0.01, rotation_sigma_deg=2.0, outlier_rate=0.2, seed=3))
    runs = [o.estimate(k, gt, {"a": 100}) for k in range(2000)]
    assert runs[5] == o.estimate(5, gt, {"a": 100})          # per-(seed, frame) noise
    assert o.estimate(0, gt, {}) == []                        # not visible: no estimate
    outl = np.array([r[0]["outlier"] for r in runs])
    assert abs(outl.mean() - 0.2) < 0.03
    t = np.array([np.asarray(r[0]["T"]).reshape(4, 4)[:3, 3] for r in runs])
    assert np.std(t[~outl], axis=0) == pytest.approx([0.01] * 3, rel=0.1)
    assert np.linalg.norm(t[outl], axis=1) == pytest.approx(0.05)


def test_network_estimates_are_icp_refined_by_default_and_the_demo_model_is_chosen(recording):
    """config.toml: checkpoint = "auto" picks models/demo for the procedural objects, the
    verification search (estimate.verify) settles every network estimate against depth with ICP
    on its best candidates; without it estimate.icp_refine runs on the network's estimates
    (only kept when the fit improves)."""
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config()
    assert cfg.estimate.icp_refine.enabled is True and cfg.estimate.verify.enabled is True
    src = SourceStage(cfg, recording)
    seg = SegmentStage(cfg, src.catalogue)
    packets = [seg.step(p)[0] for p in list(src.packets())[:3]]
    est = EstimateStage(cfg, src.catalogue)
    assert est.label == "csa6d:models/demo/csa6d-small.pt"
    import copy
    n = 0
    for p in packets:
        for q in est.step(copy.deepcopy(p)):      # the stage drops the colour image it no longer needs
            for e in q.meta.get("estimates", []):
                n += 1
                assert 0.0 <= e["verify"]["score"] <= 1.0 and isinstance(e["verify"]["icp"], bool)
                assert "icp" not in e
    assert n >= 3
    est = EstimateStage(load_config(overrides=["estimate.verify.enabled=false"]), src.catalogue)
    n_icp = 0
    for p in packets:
        for q in est.step(copy.deepcopy(p)):
            for e in q.meta.get("estimates", []):
                n_icp += 1
                icp = e["icp"]
                assert isinstance(icp["accepted"], bool) and "verify" not in e
                if icp["accepted"]:
                    assert icp["median_after_mm"] < icp["median_before_mm"]
    assert n_icp >= 3
    oracle = EstimateStage(load_config(overrides=["estimate.estimator=oracle"]), src.catalogue)
    q = oracle.step(seg.step(next(iter(SourceStage(cfg, recording).packets())))[0])[0]
    assert q.meta["estimates"] and all("icp" not in e for e in q.meta["estimates"])
    # what goes on to the track stage: depth and masks only where it runs odometry on them
    # (ego_motion odometry, or auto without a recorded camera pose) or the sink copies the input
    assert packets[0].meta["gt"]["T_world_cam"] is not None
    for overrides, kept in (([], False), (["track.ego_motion=odometry"], True), (["sink.copy_input=true"], True),
                            (["track.ego_motion=none"], False)):
        st = EstimateStage(load_config(overrides=["estimate.estimator=oracle", *overrides]), src.catalogue)
        q = st.step(copy.deepcopy(packets[0]))[0]
        assert ("depth" in q.arrays, "mask" in q.arrays) == (kept, kept), overrides
    no_pose = copy.deepcopy(packets[0])
    no_pose.meta["gt"]["T_world_cam"] = None
    assert "depth" in oracle.step(no_pose)[0].arrays


def test_network_segmenter_gives_depth_regions_and_only_the_known_objects(recording):
    """segment.segmenter = network: the masks are depth regions classified by the network
    (segment.regions, on by default); segment.objects keeps only the named objects; a name that
    neither the catalogue nor the network knows is refused with the key named."""
    from pipeline.errors import PipelineError
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    src = SourceStage(load_config(), recording)
    packets = list(src.packets())[:3]
    cat = src.catalogue
    truth = [np.asarray(p.arrays["gt_label"]) for p in packets]

    def run(*overrides):
        st = SegmentStage(load_config(overrides=["segment.segmenter=network", *overrides]), cat)
        import copy
        return [st.step(copy.deepcopy(p))[0] for p in packets]
    for q, gt in zip(run(), truth):
        mask = q.arrays["mask"]
        assert q.meta["masks"] and np.mean((mask > 0) == (gt > 0)) > 0.9       # objects where objects are
    keep = cat.names[0]
    for q in run(f'segment.objects=["{keep}"]') + run(f'segment.objects=["{keep}"]', "segment.regions.enabled=false"):
        assert {m["name"] for m in q.meta["masks"]} <= {keep}
    with pytest.raises(PipelineError, match="segment.objects: nonesuch"):
        run('segment.objects=["nonesuch"]')


def test_live_inbox_keeps_the_newest_frame_and_gives_the_end_marker_after_it():
    """Live, a stage takes only the newest frame (older ones counted as dropped); the end
    marker arriving beside a waiting frame does not displace it (the last frame of a live run
    was lost that way)."""
    from pipeline.links import Inbox
    from pipeline.wire import Packet, encode_packet
    box = Inbox(latest_only=True)
    f = [encode_packet(Packet("frame", k)) for k in range(3)]
    eos = encode_packet(Packet("eos", 3))
    for d in f:
        box.put(d)
    box.put(eos)
    assert box.get(0.01) == f[2] and box.dropped == 2
    assert box.get(0.01) == eos and box.get(0.01) is None
    fifo = Inbox(latest_only=False)
    for d in f + [eos]:
        fifo.put(d)
    assert [fifo.get(0.01) for _ in range(4)] == f + [eos] and fifo.dropped == 0


def test_live_inbox_of_the_track_stage_keeps_one_frame_per_estimate_replica():
    """With ``keep = N`` (the track stage behind N estimate replicas) the N newest frames wait,
    oldest given out first; an older one beyond them is dropped and counted; every end marker
    is kept."""
    from pipeline.links import Inbox
    from pipeline.wire import Packet, encode_packet
    box = Inbox(latest_only=True, keep=2)
    f = [encode_packet(Packet("frame", k)) for k in range(4)]
    eos = [encode_packet(Packet("eos", 4, meta={"replica": k})) for k in (1, 2)]
    for d in f[:2]:
        box.put(d)
    assert box.get(0.01) == f[0] and box.dropped == 0
    for d in f[2:] + eos:
        box.put(d)
    # both replicas' end markers come through, after the frames (one was lost while the
    # stage was busy, and the run never ended)
    assert [box.get(0.01) for _ in range(5)] == [f[2], f[3], eos[0], eos[1], None] and box.dropped == 1


def test_an_object_that_fits_no_pose_is_estimated_again_on_another_draw_of_its_points(recording):
    """Label masks: the network's hypotheses hinge on the sampled points; an object whose best
    pose explains its depth poorly (score < estimate.csa6d.redraw_below) is estimated again on
    other draws (``draw`` > 0: other points, the same frame), the best fit kept. Here the first
    draw's poses are thrown 0.5 m off, so only a redraw can fit."""
    import copy
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config(overrides=["estimate.verify_workers=1"])
    src = SourceStage(cfg, recording)
    p = SegmentStage(cfg, src.catalogue).step(next(iter(src.packets())))[0]
    out = {}
    for redraws in (0, 2):
        est = EstimateStage(load_config(overrides=["estimate.verify_workers=1", f"estimate.csa6d.redraws={redraws}"]),
                            src.catalogue)
        real, draws = est.estimator.estimate, []

        def first_draw_off(*a, draw=0, **k):
            draws.append(draw)
            res = real(*a, draw=draw, **k)
            for r in res if draw == 0 else []:
                if r.ok:
                    far = np.eye(4)
                    far[2, 3] = 0.5
                    r.T_cam_obj = far @ r.T_cam_obj
                    r.alternatives = [(far @ T, c) for T, c in (r.alternatives or [])]
            return res
        est.estimator.estimate = first_draw_off
        q = est.step(copy.deepcopy(p))[0]
        out[redraws] = {e["name"]: e["verify"]["score"] for e in q.meta["estimates"]}
        poor = [n for n, v in out[0].items() if v < 0.3]
        assert (max(draws) == 0) == (redraws == 0) and est.counts["redrawn"] == (len(poor) if redraws else 0)
        est.close()
    assert set(out[0]) == set(out[2]) and len(poor) >= 2          # the search itself recovers some
    assert all(out[2][n] > 0.5 for n in poor)
    # draw 0 is the frame's own sampling; another draw samples other points
    e = EstimateStage(cfg, src.catalogue).estimator
    rgb, depth = np.asarray(p.arrays["rgb"]), np.asarray(p.arrays["depth"], np.float32)
    K = np.asarray(p.meta["K"], float).reshape(3, 3)
    mask = {m["name"]: np.asarray(p.arrays["mask"]) == m["index"] for m in p.meta["masks"][:1]}
    a, b, c = (e.estimate(rgb, depth, K, mask, frame=p.seq, draw=d)[0] for d in (0, 0, 1))
    assert np.array_equal(a.T_cam_obj, b.T_cam_obj) and not np.array_equal(a.T_cam_obj, c.T_cam_obj)


def test_the_estimate_stage_freezes_the_network_unless_told_not_to_and_scores_with_numpy_on_a_cpu(recording):
    """estimate.csa6d.freeze = false (a shorter start) gives the poses of the frozen network;
    estimate.verify.scoring_device = "auto" is numpy with the network on the CPU."""
    import copy
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config()
    src = SourceStage(cfg, recording)
    seg = SegmentStage(cfg, src.catalogue)
    packets = [seg.step(p)[0] for p in list(src.packets())[:2]]
    poses = {}
    for freeze in (True, False):
        est = EstimateStage(load_config(overrides=[f"estimate.csa6d.freeze={str(freeze).lower()}"]), src.catalogue)
        assert ("_frozen_half" in est.estimator.model.pose.appearance.__dict__) is freeze
        assert est.verify_cfg.scoring_device == "numpy"
        poses[freeze] = [np.asarray(e["T"]) for p in packets for q in est.step(copy.deepcopy(p))
                         for e in q.meta.get("estimates", [])]
    assert len(poses[True]) == len(poses[False]) >= 3
    for a, b in zip(poses[True], poses[False]):
        np.testing.assert_allclose(a, b, atol=1e-6)
    est = EstimateStage(load_config(overrides=['estimate.verify.scoring_device="cpu"']), src.catalogue)
    assert est.verify_cfg.scoring_device == "cpu"
