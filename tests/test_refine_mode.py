"""Tracking by refinement (track.mode = "refine"): confirmed tracks are refined from their
predicted pose instead of running the network, through the in-process loop and Zenoh."""
import json

import numpy as np
import pytest

from pipeline.config import ConfigError, load_config
from pipeline.inprocess import run_inprocess
from pipeline.orchestrator import run_pipeline
from tests.test_pipeline_e2e import same_results



@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """Objects sliding and turning on the table, static camera, 14 frames at 160x120."""
    from recordings.synth import SynthConfig, generate
    from recordings.writer import RecordingWriter
    path = tmp_path_factory.mktemp("refine") / "moving.mcap"
    cat, it = generate(SynthConfig(frames=14, seed=5, width=160, height=120, motion="moving", camera="static"))
    with RecordingWriter(path, cat) as w:
        for f in it:
            w.write_frame(f)
    return str(path)


def accuracy(gt, result, tmp_path, name):
    from pipeline.cli import main
    out = tmp_path / f"{name}.json"
    assert main(["eval", gt, str(result), "--no-smooth", "--json", str(out)]) == 0
    return json.loads(out.read_text())["all"]


@pytest.fixture(scope="module")
def runs(moving, tmp_path_factory):
    d = tmp_path_factory.mktemp("runs")
    out = {}
    for mode in ("estimate", "refine"):
        cfg = load_config(overrides=[f"track.mode={mode}", "track.reinit_every=0"])
        out[mode] = (d / f"{mode}.mcap", run_inprocess(moving, str(d / f"{mode}.mcap"), cfg))
    return out


def test_refine_mode_keeps_accuracy_with_fewer_network_estimates(moving, runs, tmp_path):
    est_path, est_summary = runs["estimate"]
    ref_path, ref_summary = runs["refine"]
    assert "estimates_by" not in est_summary
    by = ref_summary["estimates_by"]
    # the network runs for new objects (and where a refined fit is poor); the rest are refined
    assert by["refined"] > 2 * by["network"] and by["feedback_stale"] == 0
    a, b = accuracy(moving, est_path, tmp_path, "est"), accuracy(moving, ref_path, tmp_path, "ref")
    assert b["estimates"]["missed"] <= a["estimates"]["missed"] <= 1
    assert b["estimates"]["adds_auc"] >= a["estimates"]["adds_auc"] - 3.0
    assert b["tracks"]["adds_auc"] >= a["tracks"]["adds_auc"] - 3.0


def test_reinit_every_runs_the_network_on_those_frames(moving, tmp_path):
    cfg = load_config(overrides=["track.mode=refine", "track.reinit_every=2"])
    s = run_inprocess(moving, str(tmp_path / "r2.mcap"), cfg)
    by = s["estimates_by"]
    assert by["network"] >= by["refined"] - by["refine_failed"] - 6     # every other frame is a full one


def test_refine_mode_through_zenoh_is_deterministic(moving, runs, tmp_path):
    """Offline: the estimate stage waits for the track stage's poses of the previous frame,
    so the Zenoh pipeline gives exactly the in-process result."""
    cfg = load_config(overrides=["track.mode=refine", "track.reinit_every=0", "source.max_in_flight=7"])   # 6 held (track.smooth_lag 5) + 1
    res = run_pipeline(moving, str(tmp_path / "z.mcap"), cfg, progress=False)
    assert res.exit_code == 0, res.error
    assert res.summary["estimates_by"] == runs["refine"][1]["estimates_by"]
    same_results(str(tmp_path / "z.mcap"), str(runs["refine"][0]))


def test_feedback_for_a_passed_frame_is_dropped_and_counted(moving):
    from pipeline.stages.estimate import EstimateStage
    from recordings.reader import open_recording
    cfg = load_config(overrides=["track.mode=refine"])
    st = EstimateStage(cfg, open_recording(moving).catalogue)
    st.last_seq, st.frames = 5, 1                 # not a full (reinit) frame
    st.feedback({"seq": 5, "poses": []})
    st.feedback({"seq": 3, "poses": []})          # older than what it has: dropped
    assert st.counts["feedback_stale"] == 1 and st._feedback["seq"] == 5
    st.last_seq = 6                                # the next frame needs seq 6's poses: seq 5's are not used
    T = np.eye(4)
    T[2, 3] = 0.5
    st.feedback({"seq": 4, "poses": [{"name": "box", "T": T.ravel().tolist()}]})
    assert st.counts["feedback_stale"] == 2

    class P:
        seq = 7
    assert st._predicted(P()) == {} and st.counts["feedback_stale"] == 3


def test_refine_mode_config_errors():
    # with the oracle (or without tracking) refine mode has no effect: every frame is estimated
    assert not load_config(overrides=["track.mode=refine", "estimate.estimator=oracle"]).refine_tracking
    assert not load_config(overrides=["track.mode=refine", "track.enabled=false"]).refine_tracking
    assert load_config(overrides=["track.mode=refine"]).refine_tracking
    with pytest.raises(ConfigError, match="track.reinit_every"):
        load_config(overrides=["track.reinit_every=-1"])
    with pytest.raises(ConfigError, match="track.refine_min_score"):
        load_config(overrides=["track.refine_min_score=2"])


def test_live_new_objects_are_searched_behind_the_stream_while_the_tracked_are_refined(moving):
    """estimate.live_search = "background": live, with some objects tracked, a frame does not
    wait for the full search of a new one: the tracked objects come out refined at once, the
    search runs on that frame in a thread, and when it lands its pose is refined onto the frame
    then current (``searched_in``); a second new object while it runs is deferred; inline, the
    frame waits and has them all."""
    import copy
    import threading
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config(overrides=["track.mode=refine", "estimate.verify_workers=1"])
    src = SourceStage(cfg, moving)
    seg = SegmentStage(cfg, src.catalogue)
    frames = [seg.step(p)[0] for p in src.packets() if not p.is_eos][:4]
    names = [m["name"] for m in frames[0].meta["masks"]]
    assert len(names) >= 3
    gt = {o["name"]: o["T"] for o in frames[0].meta["gt"]["objects"]}

    def feedback(seq, known):
        return {"seq": seq, "poses": [{"name": n, "T": gt[n]} for n in known]}
    live = EstimateStage(cfg, src.catalogue, realtime=True)
    release = threading.Event()
    search = live._full_search

    def held_back(*a, **k):                              # the search behind waits until released
        if len(a) == 7 and a[-1] is False:             # (rgb, depth, K, sel, seq, by_network, hold=False)
            assert release.wait(60)
        return search(*a, **k)
    live._full_search = held_back
    live.feedback(feedback(0, names[:1]))                # one object tracked, the others new
    out = live.step(copy.deepcopy(frames[1]))[0]
    assert [e["name"] for e in out.meta["estimates"]] == names[:1] and "refined" in out.meta["estimates"][0]
    assert live.counts["searches_behind"] == 1
    live.feedback(feedback(1, names[:1]))
    out = live.step(copy.deepcopy(frames[2]))[0]         # the search runs: its objects wait, the frame does not
    assert [e["name"] for e in out.meta["estimates"]] == names[:1]
    assert live.counts["searches_deferred"] == len(names) - 1 and live.counts["searches_behind"] == 1
    release.set()
    live._background[-1].result(timeout=60)          # (seq, names, future)
    live.feedback(feedback(2, names[:1]))
    landed = live.step(copy.deepcopy(frames[3]))[0].meta["estimates"]
    behind = [e for e in landed if e.get("searched_in") == 1]
    assert {e["name"] for e in behind} == set(names[1:]) and all("refined" in e for e in behind)
    assert {e["name"] for e in landed} == set(names)
    live.close()
    inline_cfg = load_config(overrides=["track.mode=refine", "estimate.verify_workers=1", "estimate.live_search=inline"])
    inline = EstimateStage(inline_cfg, src.catalogue, realtime=True)
    inline.feedback(feedback(0, names[:1]))
    out = inline.step(copy.deepcopy(frames[1]))[0]
    assert {e["name"] for e in out.meta["estimates"]} == set(names) and inline.counts["searches_behind"] == 0
    inline.close()


def test_live_frames_before_the_first_prediction_refine_the_stages_own_poses(moving):
    """Live, the frames queued behind the first one (whose objects got quick poses) are refined
    from those poses while the track stage's first prediction is still on its way, instead of
    each taking the quick search again; the tracked objects' ICP takes the live budget
    (track.live_refine_max_observed / live_refine_iterations), offline keeps the full one; the
    search behind the stream runs in one worker process."""
    import copy
    from pipeline.stages.estimate import EstimateStage
    from pipeline.stages.segment import SegmentStage
    from pipeline.stages.source import SourceStage
    cfg = load_config(overrides=["track.mode=refine"])
    src = SourceStage(cfg, moving)
    seg = SegmentStage(cfg, src.catalogue)
    frames = [seg.step(p)[0] for p in src.packets() if not p.is_eos][:3]
    live = EstimateStage(cfg, src.catalogue, realtime=True)
    try:
        assert live.verify_pool.offload and live.verify_pool.n == 1
        assert (live.track_refine_cfg.max_observed, live.track_refine_cfg.max_num_iterations) == (250, 10)
        first = live.step(copy.deepcopy(frames[0]))[0].meta["estimates"]
        assert first and all(e.get("quick") for e in first) and live.counts["quick"] == len(first)
        later = live.step(copy.deepcopy(frames[2]))[0].meta["estimates"]        # no feedback yet
        assert live.counts["quick"] == len(first)                                # no second quick search
        refined = {e["name"] for e in later if "refined" in e and not e.get("quick")}
        assert refined == {e["name"] for e in first}
        live._background[-1].result(timeout=120)          # the search of frame 0, in the worker
    finally:
        live.close()
    offline = EstimateStage(cfg, src.catalogue)
    assert (offline.track_refine_cfg.max_observed, offline.track_refine_cfg.max_num_iterations) == (500, 30)
    assert not offline.verify_pool.offload
    offline.close()
