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
