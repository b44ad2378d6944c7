"""Tracker: life cycle, re-acquisition, association of several objects and instances, moving
objects (lag), frames, configuration."""
import math

import numpy as np
import pytest

from tracking import (Detection, FilterConfig, MatchKind, Tracker, TrackerConfig, TrackingConfig, TrackStatus)
from tracking.errors import ConfigError, DetectionError, StampError, TrackingError
from geometry.lie import se3_exp, se3_inv, so3_exp
from evaluation.stability import jitter, lag_frames

NS = 33_333_333


def noisy(T, rng, st=0.003, sr=math.radians(2)):
    N = T.copy()
    N[:3, :3] = T[:3, :3] @ so3_exp(rng.normal(0, sr, 3))
    N[:3, 3] = T[:3, 3] + rng.normal(0, st, 3)
    return N


def pose(x, y, z):
    T = np.eye(4)
    T[:3, 3] = [x, y, z]
    return T


def test_life_cycle_tentative_confirmed_coasting_deleted_and_new_id():
    cfg = TrackerConfig(n_init=3, max_misses=4)
    tr = Tracker(cfg)
    rng = np.random.default_rng(0)
    T = pose(0.1, 0.0, 0.6)
    statuses = []
    k = 0
    for _ in range(3):
        tr.step([Detection("mug", noisy(T, rng), 0.9, k * NS)], k * NS)
        statuses.append(tr.states(include_tentative=True)[0].status)
        k += 1
    assert statuses == [TrackStatus.TENTATIVE, TrackStatus.TENTATIVE, TrackStatus.CONFIRMED]
    assert tr.states(include_tentative=False)[0].status == TrackStatus.CONFIRMED
    tid = tr.track_ids[0]
    # misses: coasting on prediction, covariance grows
    cov0 = tr.states()[0].covariance.trace()
    for m in range(1, 4):
        s = tr.step([], k * NS)
        k += 1
        assert s[0].status == TrackStatus.COASTING and s[0].misses == m and s[0].track_id == tid
    assert s[0].covariance.trace() > cov0
    # re-acquired while coasting: same id, confirmed again
    s = tr.step([Detection("mug", noisy(T, rng), 0.9, k * NS)], k * NS)
    k += 1
    assert s[0].track_id == tid and s[0].status == TrackStatus.CONFIRMED and s[0].misses == 0
    assert tr.last_matches == [(tid, MatchKind.UPDATED)]
    for _ in range(4):
        s = tr.step([], k * NS)
        k += 1
    assert s == [] and tr.track_ids == []
    assert tr.last_deleted[0].track_id == tid and tr.last_deleted[0].status == TrackStatus.DELETED
    # after deletion: a new tentative track with a new id; the old history stays available
    tr.step([Detection("mug", noisy(T, rng), 0.9, k * NS)], k * NS)
    assert tr.track_ids[0] != tid and tr.states(include_tentative=True)[0].status == TrackStatus.TENTATIVE
    assert len(tr.history(tid)) > 5
    assert tr.smooth(tid).T_world_obj.shape[1:] == (4, 4)


def test_tentative_track_dies_on_miss():
    tr = Tracker(TrackerConfig(n_init=3, tentative_max_misses=1))
    tr.step([Detection("a", pose(0, 0, 1), 1.0, 0)], 0)
    tr.step([], NS)
    assert tr.track_ids == []


def test_state_has_covariance_velocity_and_shapes():
    tr = Tracker(TrackerConfig(n_init=1))
    s = tr.step([Detection("a", pose(0, 0, 1), 1.0, 0)], 0)[0]
    assert s.T.shape == (4, 4) and s.covariance.shape == (6, 6) and s.covariance_full.shape == (12, 12)
    assert s.velocity.shape == (6,) and s.stamp_ns == 0 and s.hits == 1 and s.misses == 0
    assert np.all(np.linalg.eigvalsh(s.covariance) > 0)


def test_two_instances_of_one_class_are_kept_apart():
    rng = np.random.default_rng(1)
    tr = Tracker(TrackerConfig(n_init=2))
    n = 60
    # two cans 6 cm apart, moving towards each other and passing at 3 cm lateral distance
    A = [pose(-0.1 + 0.0025 * k, 0.015, 0.7) for k in range(n)]
    B = [pose(0.1 - 0.0025 * k, -0.015, 0.7) for k in range(n)]
    ids_a, ids_b = set(), set()
    for k in range(n):
        dets = [Detection("can", noisy(B[k], rng, 0.002), 1.0, k * NS), Detection("can", noisy(A[k], rng, 0.002), 1.0, k * NS)]
        if k % 2:
            dets.reverse()
        tr.step(dets, k * NS)
        if k >= 2:
            m = dict(zip(("B", "A") if not k % 2 else ("A", "B"), [tid for tid, _ in tr.last_matches]))
            ids_a.add(m["A"])
            ids_b.add(m["B"])
    assert len(ids_a) == 1 and len(ids_b) == 1 and ids_a != ids_b
    assert len(tr.states()) == 2


def test_several_classes_do_not_mix():
    tr = Tracker(TrackerConfig(n_init=1))
    T = pose(0, 0, 0.5)
    tr.step([Detection("a", T, 1.0, 0), Detection("b", T, 1.0, 0)], 0)
    s = tr.step([Detection("b", T, 1.0, NS)], NS)
    by = {x.name: x for x in s}
    assert by["a"].status == TrackStatus.COASTING and by["b"].status == TrackStatus.CONFIRMED


def test_confirmed_track_wins_over_outlier_tentative_track():
    rng = np.random.default_rng(2)
    tr = Tracker(TrackerConfig(n_init=3))
    T = pose(0, 0, 0.6)
    for k in range(10):
        tr.step([Detection("x", noisy(T, rng), 1.0, k * NS)], k * NS)
    main = tr.states()[0].track_id
    out = T.copy()
    out[:3, 3] += [0.05, 0, 0]
    tr.step([Detection("x", out, 1.0, 10 * NS)], 10 * NS)
    assert tr.last_matches[0][1] == MatchKind.NEW
    tr.step([Detection("x", noisy(T, rng), 1.0, 11 * NS)], 11 * NS)
    assert tr.last_matches[0] == (main, MatchKind.UPDATED)


def _turn_trajectory(n=120, speed=0.3, turn_start=60, turn_len=10):
    T_gt, T, heading = [], pose(-0.3, 0, 0.8), 0.0
    for k in range(n):
        T_gt.append(T)
        if turn_start <= k < turn_start + turn_len:
            heading += (math.pi / 2) / turn_len
        T = T.copy()
        T[:3, 3] += speed / 30 * np.array([math.cos(heading), math.sin(heading), 0])
    return np.stack(T_gt)


def test_moving_object_followed_without_lag():
    rng = np.random.default_rng(3)
    gt = _turn_trajectory()
    raw = np.stack([noisy(T, rng, 0.005, math.radians(3)) for T in gt])
    tr = Tracker()
    est = np.full_like(gt, np.nan)
    ids = set()
    for k in range(len(gt)):
        for s in tr.step([Detection("obj", raw[k], 1.0, k * NS)], k * NS):
            est[k] = s.T_world_obj
            ids.add(s.track_id)
    assert len(ids) == 1
    valid = np.isfinite(est[:, 0, 0])
    lag = lag_frames(est, gt, valid=valid)
    assert abs(lag) <= 1.5, lag
    assert abs(lag_frames(raw, gt)) < 0.5
    err = np.linalg.norm(est[valid, :3, 3] - gt[valid, :3, 3], axis=1)
    assert err.max() < 0.02
    assert jitter(est, gt, valid=valid).trans_mm.rms < jitter(raw, gt, valid=valid).trans_mm.rms


def test_detections_in_camera_frame_use_the_camera_pose():
    tr = Tracker(TrackerConfig(n_init=1))
    T_wo = pose(0.2, 0.1, 1.0)
    for k in range(5):
        T_wc = se3_exp(np.array([0, 0.01 * k, 0, 0.002 * k, 0, 0]))
        s = tr.step([Detection("a", se3_inv(T_wc) @ T_wo, 1.0, k * NS)], k * NS, T_world_cam=T_wc)
    assert np.allclose(s[0].T_world_obj, T_wo, atol=1e-6)
    assert np.allclose(s[0].T_cam_obj, se3_inv(T_wc) @ T_wo, atol=1e-6)
    assert np.linalg.norm(s[0].velocity) < 1e-3


def test_detection_validation_and_stamps():
    with pytest.raises(DetectionError):
        Detection("a", np.eye(3))
    with pytest.raises(DetectionError):
        Detection("a", np.eye(4), T_world_obj=np.eye(4))
    with pytest.raises(DetectionError):
        Detection("a", np.eye(4), confidence=float("nan"))
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(TrackingError):
        Detection("a", bad)
    tr = Tracker()
    tr.step([Detection("a", np.eye(4), 1.0, 10 * NS)])
    with pytest.raises(StampError):
        tr.step([], 5 * NS)
    with pytest.raises(StampError):
        Tracker().step([])


def test_config_from_dict_names_key_path():
    with pytest.raises(ConfigError, match=r"track\.filter\.sigma_acc: unknown key"):
        TrackingConfig.from_dict({"filter": {"sigma_acc": 1.0}})
    with pytest.raises(ConfigError, match=r"track\.tracker\.n_init"):
        TrackingConfig.from_dict({"tracker": {"n_init": 0}})
    with pytest.raises(ConfigError, match=r"track\.odometry\.source: unknown key"):    # ego-motion: track.ego_motion
        TrackingConfig.from_dict({"odometry": {"source": "odometry"}})
    with pytest.raises(ConfigError, match=r"track\.filter\.gate_chi2"):
        TrackingConfig.from_dict({"filter": {"gate_chi2": "high"}})
    with pytest.raises(ConfigError, match=r"track\.filter\.noise_scale_max"):
        TrackingConfig.from_dict({"filter": {"noise_scale_min": 2.0, "noise_scale_max": 1.0}})
    with pytest.raises(ConfigError, match=r"track\.bogus"):
        TrackingConfig.from_dict({"bogus": {}})
    c = TrackingConfig.from_dict({"filter": {"gate_chi2": 12.59, "noise_model": "constant"},
                                  "tracker": {"n_init": 2}, "odometry": {"fixed_threshold": 0.02}})
    assert c.filter.gate_chi2 == 12.59 and c.tracker.n_init == 2 and c.odometry.fixed_threshold == 0.02
    assert TrackingConfig.from_dict(c.to_dict()) == c
    with pytest.raises(ConfigError):
        FilterConfig(meas_sigma_t=-1.0)
    with pytest.raises(Exception):
        c.filter.gate_chi2 = 3.0  # frozen


def test_five_objects_keep_their_tracks_over_sixty_frames():
    """(The time per object and step is measured by ``python -m benchmarks tracking``, not here.)"""
    rng = np.random.default_rng(4)
    objs = [pose(0.1 * i, 0, 0.7) for i in range(5)]
    tr = Tracker()
    for k in range(60):
        dets = [Detection(f"o{i}", noisy(T, rng), 1.0, k * NS) for i, T in enumerate(objs)]
        states = tr.step(dets, k * NS)
    assert sorted(s.name for s in states) == [f"o{i}" for i in range(5)]
    assert len(tr.track_ids) == 5 and all(s.status.value == "confirmed" for s in states)


def _turned(T, deg, axis=(0, 0, 1)):
    R = T.copy()
    R[:3, :3] = T[:3, :3] @ so3_exp(math.radians(deg) * np.asarray(axis, float))
    return R


def _tracked_box(seed: int, frames: int, reseed_distance_m: float = 0.03):
    """A tracker that followed a still box at 0.6 m for ``frames`` frames: (tracker, T, rng)."""
    rng = np.random.default_rng(seed)
    tr = Tracker(TrackerConfig(n_init=3, reseed_distance_m=reseed_distance_m))
    T = pose(0, 0, 0.6)
    for k in range(frames):
        tr.step([Detection("box", noisy(T, rng), 1.0, k * NS)], k * NS)
    return tr, T, rng


def test_a_superseding_detection_reseeds_its_track_and_an_ordinary_one_does_not():
    tr, T, rng = _tracked_box(5, 8)
    main = tr.states()[0].track_id
    twin = _turned(T, 180)
    # an ordinary estimate turned end over end is an outlier: a tentative track, the track coasts
    tr.step([Detection("box", twin, 1.0, 8 * NS)], 8 * NS)
    assert tr.last_matches[0][1] == MatchKind.NEW
    live = tr.states()
    assert [s.track_id for s in live] == [main] and live[0].status == TrackStatus.COASTING
    # the estimator weighed it against the track's pose: the track takes it (same id), no second track
    s = tr.step([Detection("box", twin, 1.0, 9 * NS, supersedes=True)], 9 * NS)
    assert tr.last_matches[0] == (main, MatchKind.RESEEDED)
    assert [x.track_id for x in s] == [main] and s[0].status == TrackStatus.CONFIRMED
    assert np.allclose(s[0].T_world_obj, twin) and np.allclose(s[0].velocity, 0)
    # then it follows the new pose
    for k in range(10, 14):
        s = tr.step([Detection("box", noisy(twin, rng), 1.0, k * NS)], k * NS)
        assert tr.last_matches[0] == (main, MatchKind.UPDATED)
    # the history goes on through the re-seed; the smoother treats it as a new segment
    sm = tr.smooth(main)
    assert len(sm.stamps_ns) == 14
    R_err = [math.degrees(np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1)))
             for A, B in zip(sm.T_world_obj, [T] * 9 + [twin] * 5)]
    assert max(R_err[:8]) < 5 and max(R_err[9:]) < 5


def test_a_superseding_detection_far_from_every_track_starts_a_new_one():
    tr, T, _ = _tracked_box(6, 5)
    far = _turned(T, 180)
    far[:3, 3] += [0.05, 0, 0]
    tr.step([Detection("box", far, 1.0, 5 * NS, supersedes=True)], 5 * NS)
    assert tr.last_matches[0][1] == MatchKind.NEW
    off, _, _ = _tracked_box(6, 5, reseed_distance_m=0.0)
    off.step([Detection("box", _turned(T, 180), 1.0, 5 * NS, supersedes=True)], 5 * NS)
    assert off.last_matches[0][1] == MatchKind.NEW
    with pytest.raises(ConfigError, match="reseed_distance_m"):
        TrackerConfig.from_dict({"reseed_distance_m": -1}, "track.tracker")


def test_a_symmetry_table_makes_each_objects_symmetries_once_and_only_when_asked():
    import pytest
    from tracking.symmetry import SymmetryTable
    calls = []
    table = SymmetryTable(["can", "box"], lambda n: calls.append(n) or None)
    assert list(table) == ["can", "box"] and len(table) == 2 and calls == []
    assert len(table["box"].transforms) == 0 and table["box"] is table["box"] and calls == ["box"]
    assert table.get("drill") is None and calls == ["box"]
    with pytest.raises(KeyError):
        table["drill"]


def test_a_class_keeps_at_most_max_per_class_tracks_the_latest_measured():
    """An estimate its track's gate keeps out starts a second track of the class while the first
    coasts; with max_per_class = 1 (the track stage's default) the one not measured now is deleted
    once the second is confirmed, with 0 both live on."""
    runs = {}
    for limit in (0, 1):
        tr = Tracker(TrackerConfig(n_init=2, max_per_class=limit))
        for k in range(5):
            tr.step([Detection("drill", pose(0.0, 0.0, 0.7), 1.0, k * NS)], k * NS)
        first = tr.states()[0].track_id
        for k in range(5, 8):       # 5 cm away: out of the gate, a new track
            tr.step([Detection("drill", pose(0.05, 0.0, 0.7), 1.0, k * NS), Detection("can", pose(0.2, 0, 0.7), 1.0, k * NS)],
                    k * NS)
        runs[limit] = tr
        names = [s.name for s in tr.states()]
        if limit:
            drills = [s for s in tr.states() if s.name == "drill"]
            assert names.count("drill") == 1 and drills[0].track_id != first and drills[0].updated
            assert first not in tr.track_ids
            assert names.count("can") == 1           # other classes untouched
        else:
            assert names.count("drill") == 2
    with pytest.raises(ConfigError, match="max_per_class"):
        TrackerConfig.from_dict({"max_per_class": -1})


def test_a_track_whose_place_a_confirmed_track_of_another_class_takes_is_deleted():
    """occupied_fraction: a foam brick tracked first on a mug's place coasts once the mug is
    found there; when the mug's track is confirmed the brick's is deleted (two objects do not share
    one place). A track beside it (farther than the fraction of the smaller diameter), a tentative
    mug, a class without a diameter, or the rule off (0, TrackerConfig's default) leave it alone."""
    sizes = {"brick": 0.10, "mug": 0.13, "can": 0.17}

    def run(fraction, mug_at=(0.0, 0.0, 0.7), diameters=sizes, mug_frames=3):
        tr = Tracker(TrackerConfig(n_init=2, occupied_fraction=fraction), diameters=diameters)
        for k in range(4):
            tr.step([Detection("brick", pose(0.0, 0.0, 0.7), 1.0, k * NS)], k * NS)
        for k in range(4, 4 + mug_frames):
            tr.step([Detection("mug", pose(*mug_at), 1.0, k * NS)], k * NS)
        return [s.name for s in tr.states()], tr

    names, tr = run(0.4)
    assert names == ["mug"]
    assert all(s.name != "brick" for s in tr.states(include_tentative=True))      # deleted, not only unreported
    assert run(0.4, mug_frames=1)[0] == ["brick"]               # the mug's track not yet confirmed
    assert sorted(run(0.4, mug_at=(0.06, 0.0, 0.7))[0]) == ["brick", "mug"]    # beside it: 6 cm > 0.4 x 10 cm
    assert sorted(run(0.4, diameters={"mug": 0.13})[0]) == ["brick", "mug"]    # no diameter of the brick
    assert sorted(run(0.0)[0]) == ["brick", "mug"]
    with pytest.raises(ConfigError, match="occupied_fraction"):
        TrackerConfig.from_dict({"occupied_fraction": 1.5})
