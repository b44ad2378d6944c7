"""Track start (issue: tracks never worse than the estimates): offline runs write the hits
that confirmed a track as part of it; live runs confirm on one confident detection."""
import numpy as np
import pytest

from pipeline.config import load_config
from pipeline.errors import ConfigError
from pipeline.evaluate import evaluate
from pipeline.inprocess import run_inprocess
from tests.helpers import write_synth_recording

ORACLE = ["estimate.estimator=oracle", "estimate.oracle.outlier_rate=0.0", "track.ego_motion=ground_truth"]


@pytest.fixture(scope="module")
def ten_frames(tmp_path_factory):
    return write_synth_recording(tmp_path_factory.mktemp("ts") / "in.mcap", 10, 5, 160, 120)


def _run(src, out, *sets):
    run_inprocess(src, str(out), load_config(overrides=ORACLE + list(sets)))
    return evaluate(src, str(out), smooth=False)


def test_backfill_loses_no_instance_at_track_start(ten_frames, tmp_path):
    r = _run(ten_frames, tmp_path / "bf.mcap")
    old = _run(ten_frames, tmp_path / "old.mcap", "track.backfill=false", "track.smooth_lag=0")
    names = [k for k in r if k != "all" and not k.startswith("_")]
    assert names
    for n in names + ["all"]:
        est, trk = r[n]["estimates"], r[n]["tracks"]
        assert trk["instances"] == est["instances"]
        assert trk["missed"] <= est["missed"] + (0 if n == "all" else 1), n
        assert trk["adds_auc"] >= est["adds_auc"] - 1e-9, n
    # without it every object loses its first n_init - 1 = 2 frames
    assert old["all"]["tracks"]["missed"] == r["all"]["tracks"]["missed"] + 2 * len(names)


def test_backfilled_frames_keep_order_and_ids(ten_frames, tmp_path):
    from recordings import topics
    from recordings.results import read_detections
    out = tmp_path / "o.mcap"
    run_inprocess(ten_frames, str(out), load_config(overrides=ORACLE))
    tracks = read_detections(str(out), topics.TRACKS)
    ests = read_detections(str(out), topics.ESTIMATES)
    assert [s for s, _ in tracks] == [s for s, _ in ests] and len(tracks) == 10
    first_ids = sorted(d.id for d in tracks[0][1])
    assert len(first_ids) == len(ests[0][1])                       # every object tracked from its first frame
    assert first_ids == sorted(d.id for d in tracks[-1][1])         # and by the same track throughout
    # without start smoothing the first frame of each track is its first detection (the filter starts there)
    raw = tmp_path / "raw.mcap"
    run_inprocess(ten_frames, str(raw), load_config(overrides=ORACLE + ["track.smooth_backfill=false", "track.smooth_lag=0"]))
    e0 = {d.name: d.T_cam_obj for d in ests[0][1]}
    for d in read_detections(str(raw), topics.TRACKS)[0][1]:
        np.testing.assert_allclose(d.T_cam_obj, e0[d.name], atol=1e-9)


def test_smoothed_track_start_is_closer_to_the_truth(ten_frames, tmp_path):
    """The held frames RTS-smoothed over the hits that confirmed the track: their poses move
    towards the ground truth (5 objects, the first n_init - 1 = 2 frames, oracle noise 5 mm)."""
    from pipeline.evaluate import _read_gt
    from recordings import topics
    from recordings.results import read_detections
    _, gt, _ = _read_gt(ten_frames)
    gt = {s: {g.name: g.T_cam_obj for g in gts} for s, gts in gt}
    errs = {}
    for smooth in ("true", "false"):
        out = tmp_path / f"{smooth}.mcap"
        run_inprocess(ten_frames, str(out), load_config(overrides=ORACLE + [f"track.smooth_backfill={smooth}", "track.smooth_lag=0"]))
        errs[smooth] = [np.linalg.norm(d.T_cam_obj[:3, 3] - gt[s][d.name][:3, 3])
                        for s, ds in read_detections(str(out), topics.TRACKS)[:2] for d in ds]
    assert len(errs["true"]) == len(errs["false"]) >= 4
    assert np.mean(errs["true"]) < 0.95 * np.mean(errs["false"]), errs      # 4.4 against 4.8 mm


def test_backfill_is_limited_by_the_frames_in_flight(caplog):
    from pipeline.stages.track import TrackStage
    no_lag = ["track.smooth_lag=0"]
    assert TrackStage(load_config(overrides=no_lag + ["source.max_in_flight=4"]), None).hold == 2
    assert TrackStage(load_config(overrides=no_lag + ["source.max_in_flight=2"]), None).hold == 1
    assert "source.max_in_flight = 2 limits it" in caplog.text
    assert TrackStage(load_config(overrides=no_lag + ["source.max_in_flight=1"]), None).hold == 0
    assert TrackStage(load_config(), None, realtime=True).hold == 0
    assert TrackStage(load_config(overrides=no_lag + ["track.backfill=false"]), None).hold == 0
    with pytest.raises(ConfigError, match="track.live_confirm_confidence"):
        load_config(overrides=["track.live_confirm_confidence=2"])


def test_confident_first_detection_confirms_at_once():
    from tracking.config import TrackerConfig
    from tracking.tracker import Detection, Tracker
    T = np.eye(4)
    T[2, 3] = 0.8
    sure = Tracker(TrackerConfig(confirm_confidence=0.5))
    assert [s.track_id for s in sure.step([Detection("a", T_world_obj=T, confidence=0.9, stamp_ns=0)], 0)] == [1]
    unsure = Tracker(TrackerConfig(confirm_confidence=0.5))
    assert unsure.step([Detection("a", T_world_obj=T, confidence=0.2, stamp_ns=0)], 0) == []
    with pytest.raises(Exception, match="confirm_confidence"):
        TrackerConfig(confirm_confidence=1.5)


def test_a_bad_pose_is_rejected_and_the_track_survives(caplog):
    """A NaN pose, a non-rotation or a covariance that is not positive definite from the
    estimator: counted, warned, the others tracked."""
    from pipeline.stages.track import TrackStage
    from pipeline.wire import Packet
    stage = TrackStage(load_config(overrides=["track.backfill=false", "track.smooth_lag=0", "track.ego_motion=none"]), None)
    good = np.eye(4)
    good[2, 3] = 0.8
    nan, skew = good.copy(), good.copy()
    nan[0, 3] = np.nan
    skew[:3, :3] *= 1.5
    out = []
    for k in range(5):
        ests = [{"name": "a", "T": list(good.ravel()), "confidence": 0.9}]
        if k == 3:
            ests += [{"name": "b", "T": list(nan.ravel())}, {"name": "a", "T": list(skew.ravel())}]
        if k == 4:      # a covariance that is not positive definite (ROS order), and a good one
            bad = np.diag([1e-4, 1e-4, -1e-4, 1e-3, 1e-3, 1e-3])
            ests = [{"name": "a", "T": list(good.ravel()), "confidence": 0.9, "cov": list(bad.ravel())},
                    {"name": "c", "T": list(good.ravel()), "cov": list(np.diag([1e-4] * 3 + [1e-3] * 3).ravel())}]
        out += stage.step(Packet("frame", k, stamp_ns=k * 33_333_333, meta={"estimates": ests}))
    assert stage.rejected == 3 and "rejected" in caplog.text and "positive definite" in out[4].meta["estimates"][0]["rejected"]
    assert "rejected" not in out[4].meta["estimates"][1]
    assert [t["status"] for t in out[-2].meta["tracks"]] == ["confirmed"]
    assert any(t["name"] == "a" and t["status"] in ("confirmed", "coasting") for t in out[-1].meta["tracks"])
    assert "rejected" in out[3].meta["estimates"][1]


def test_an_object_declared_symmetric_gets_its_flips_within_the_full_tolerance():
    """The foam brick of YCB-Video: declared symmetric (ADD-S), its best flip moves its points
    5 mm, more than 3 % of its 10 cm diameter: without its flips the track broke at a twin."""
    from pipeline.stages.track import TrackStage
    from recordings.catalogue import Catalogue, ObjectInfo, Symmetry
    from tracking.symmetry import near_symmetric_flips
    rng = np.random.default_rng(4)
    pts = rng.uniform(-0.5, 0.5, (1500, 3)) * [0.05, 0.075, 0.05]
    pts[:60] += [0.012, 0.0, 0.0]                        # a few points off: the flips are a few mm off
    d = float(np.linalg.norm(pts.max(0) - pts.min(0)))
    tol = 0.01
    n_capped, n_full = len(near_symmetric_flips(pts, 0.03 * d)), len(near_symmetric_flips(pts, tol))
    assert n_full > n_capped
    cat = Catalogue([ObjectInfo(1, "brick", d, Symmetry("discrete", ()), points=pts),
                     ObjectInfo(2, "block", d, Symmetry("none"), points=pts)])
    st = TrackStage(load_config(overrides=[f"track.near_symmetry_m={tol}"]), cat)
    assert len(st.tracker.symmetries["brick"].transforms) == n_full
    assert len(st.tracker.symmetries["block"].transforms) == n_capped


def test_a_superseding_estimate_reseeds_the_track_and_revises_the_held_frames():
    """A box estimated as its end-over-end twin in its first two frames, then (the verification
    having weighed it against the previous pose) the right way up: one track, and the frames
    still held back take the corrected pose too; without the mark, a second track."""
    from pipeline.stages.track import TrackStage
    from pipeline.wire import Packet
    right = np.eye(4)
    right[2, 3] = 0.8
    twin = right.copy()
    twin[:3, :3] = np.diag([1.0, -1.0, -1.0])

    def run(mark: bool):
        stage = TrackStage(load_config(overrides=["track.ego_motion=none"]), None)
        out = []
        for k in range(6):
            e = {"name": "box", "T": list((twin if k < 2 else right).ravel()), "confidence": 0.9}
            if k == 2:
                e["verify"] = {"supersedes": mark}
            out += stage.step(Packet("frame", k, stamp_ns=k * 33_333_333, meta={"estimates": [e]}))
        return out + stage.step(Packet("eos", 6))

    out = run(True)
    frames = [q for q in out if not q.is_eos]
    assert len(frames) == 6
    assert [len(q.meta["tracks"]) for q in frames] == [1] * 6
    assert len({t["track_id"] for q in frames for t in q.meta["tracks"]}) == 1
    for q in frames:                                       # the twin frames revised: the right pose everywhere
        np.testing.assert_allclose(np.reshape(q.meta["tracks"][0]["T"], (4, 4)), right, atol=1e-6)
    assert [q.meta["tracks"][0].get("revised", False) for q in frames[:2]] == [True, True]
    plain = [q for q in run(False) if not q.is_eos]
    assert [len(q.meta["tracks"]) for q in plain] == [0, 0, 1, 1, 1, 1]     # the twin's track never confirmed


def test_live_a_good_depth_fit_confirms_a_track_at_once():
    """Live: the network's confidences are a few hundredths, so only the verification's depth fit
    can pass track.live_confirm_confidence; offline the hits confirm as before."""
    from pipeline.stages.track import TrackStage
    from pipeline.wire import Packet
    T = np.eye(4)
    T[2, 3] = 0.8
    e = lambda score: {"name": "mug", "T": list(T.ravel()), "confidence": 0.04, "verify": {"score": score}}
    live = TrackStage(load_config(overrides=["track.ego_motion=none"]), None, realtime=True)
    out = live.step(Packet("frame", 0, stamp_ns=0, meta={"estimates": [e(0.8)]}))
    assert [t["status"] for t in out[0].meta["tracks"]] == ["confirmed"]
    poor = TrackStage(load_config(overrides=["track.ego_motion=none"]), None, realtime=True)
    assert poor.step(Packet("frame", 0, stamp_ns=0, meta={"estimates": [e(0.3)]}))[0].meta["tracks"] == []
    offline = TrackStage(load_config(overrides=["track.ego_motion=none", "track.backfill=false", "track.smooth_lag=0"]), None)
    assert offline.step(Packet("frame", 0, stamp_ns=0, meta={"estimates": [e(0.8)]}))[0].meta["tracks"] == []


def _moving_stage_run(lag: int, frames: int = 30, seed: int = 2, speed: float = 0.066, sigma: float = 0.001,
                      confidence: float = 0.14):
    """Noisy detections (``sigma`` m per axis, at ``confidence``: as the demo network's of the
    synthetic box) of one object sliding at ``speed`` m/s through the track stage (camera =
    world); returns (true positions, [(seq, tracks entry)] in the order they left, the stage,
    the packets out)."""
    from pipeline.stages.track import TrackStage
    from pipeline.wire import Packet
    stage = TrackStage(load_config(overrides=["track.ego_motion=none", f"track.smooth_lag={lag}"]), None)
    rng = np.random.default_rng(seed)
    dt = 1 / 30
    truth, out = [], []
    for k in range(frames):
        T = np.eye(4)
        T[:3, 3] = [speed * k * dt, 0.0, 0.8]
        Z = T.copy()
        Z[:3, 3] += rng.normal(0, sigma, 3)
        truth.append(T[:3, 3])
        out += stage.step(Packet("frame", k, stamp_ns=round(k * dt * 1e9), meta={"estimates": [
            {"name": "a", "T": list(Z.ravel()), "confidence": confidence}]}))
    out += stage.step(Packet("eos", frames, stamp_ns=0, meta={}))
    return np.array(truth), [(q.seq, t) for q in out if not q.is_eos for t in q.meta["tracks"]], stage, out


def _det(out, k):
    return np.asarray(out[k].meta["estimates"][0]["T"], float).reshape(4, 4)


def test_fixed_lag_smoothing_is_the_rts_smoother_over_the_frames_up_to_the_lag():
    """track.smooth_lag = L: each frame leaves L frames late (in order, none lost) with the pose
    the RTS smoother gives over the filter's records from that frame to L frames later, as they
    stood then (the last L frames: up to the end), computed here independently with tracking's
    own filter stepped alongside."""
    from tracking.config import TrackerConfig
    from tracking.pose_filter import smooth_track
    from tracking.tracker import Detection, Tracker
    L = 4
    truth, got, stage, out = _moving_stage_run(L)
    assert [q.seq for q in out] == list(range(31)) and stage.hold == L and stage.lag == L
    cfg = load_config()
    ref = Tracker(TrackerConfig.from_dict({**cfg.track.tracker.to_dict(), "keep_history": True}, "track.tracker"),
                  cfg.track.filter)
    want = {}
    for k in range(30):
        stamp = round(k / 30 * 1e9)
        ref.step([Detection("a", T_world_obj=_det(out, k), confidence=0.14, stamp_ns=stamp)], stamp)
        if k >= L:
            want[k - L] = smooth_track(ref.history(1)[k - L:k + 1]).T_world_obj[0]
    for j in range(30 - L, 30):
        want[j] = smooth_track(ref.history(1)[j:]).T_world_obj[0]
    assert [s for s, _ in got] == list(range(30)) and all(e.get("smoothed") for _, e in got[:-1])
    for seq, e in got:
        np.testing.assert_allclose(np.asarray(e["T"]).reshape(4, 4), want[seq], atol=1e-9, err_msg=str(seq))
    assert stage.lag_smoothed == 29              # every frame but the last, which has nothing after it


def test_fixed_lag_smoothing_takes_the_lag_out_of_a_moving_track():
    """A box sliding at 66 mm/s (as in the synthetic moving sequence): the causal track trails
    its detections; smoothed over 5 frames ahead its mean position error is lower than both the
    causal track's and the detections' (frames 5-39, four seeds)."""
    errs = {0: [], 5: [], "det": []}
    for seed in range(4):
        for L in (0, 5):
            truth, got, _, out = _moving_stage_run(L, 40, seed=seed)
            p = np.array([np.asarray(e["T"]).reshape(4, 4)[:3, 3] for _, e in got])
            assert [s for s, _ in got] == list(range(40))
            errs[L].append(np.linalg.norm(p[5:] - truth[5:], axis=1).mean())
        errs["det"].append(np.mean([np.linalg.norm(_det(out, k)[:3, 3] - truth[k]) for k in range(5, 40)]))
    m = {k: float(np.mean(v)) for k, v in errs.items()}
    assert m[5] < 0.8 * m[0] and m[5] < 0.8 * m["det"], m


def test_fixed_lag_smoothing_is_offline_only_and_bounded_by_the_frames_in_flight(caplog):
    from pipeline.stages.track import TrackStage
    assert TrackStage(load_config(overrides=["track.smooth_lag=5"]), None, realtime=True).lag == 0
    st = TrackStage(load_config(overrides=["track.smooth_lag=8", "source.max_in_flight=6"]), None)
    assert (st.hold, st.lag) == (5, 5) and "track.smooth_lag" in caplog.text
    with pytest.raises(ConfigError, match="track.smooth_lag"):
        load_config(overrides=["track.smooth_lag=-1"])
