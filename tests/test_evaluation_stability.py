"""Stability metrics on hand-worked cases."""
import math

import numpy as np
import pytest

from evaluation.errors import MetricError
from geometry.lie import se3_exp, so3_exp
from evaluation.stability import (acceleration_error, acceleration_magnitude, add_errors, compose,
                                high_frequency_error, jitter, lag_frames, relative_pose_errors,
                                stationarity_spread, summarize, tangent_errors, unwrap_symmetry)
from evaluation.stability import constant_offset, offset_free_errors

rng = np.random.default_rng(0)


def traj(n, v=(0.01, 0, 0), w=(0, 0, 0.02)):
    return np.stack([se3_exp(np.r_[np.array(w) * k, np.array(v) * k]) for k in range(n)])


def test_constant_offset_has_zero_jitter():
    gt = traj(20)
    off = se3_exp(np.array([0.1, -0.2, 0.05, 0.02, 0.01, -0.03]))
    # a constant offset of the reference frame (left) cancels for any motion
    j = jitter(np.einsum("ij,njk->nik", off, gt), gt)
    assert j.trans_mm.rms < 1e-9 and j.rot_deg.rms < 1e-6
    # a constant offset in the object frame (right) cancels when the object is static ...
    static = np.repeat(se3_exp(rng.normal(size=6))[None], 10, axis=0)
    j = jitter(static @ off, static)
    assert j.trans_mm.rms < 1e-9 and j.rot_deg.rms < 1e-6
    # ... but not for a moving one (RPE conjugates it, as evo does)
    assert jitter(gt @ off, gt).trans_mm.rms > 0.1
    # the offset-free jitter takes it out, and keeps the noise on top of it
    assert np.allclose(constant_offset(gt @ off, gt), off, atol=1e-9)
    r, t = offset_free_errors(gt @ off, gt)
    assert t.max() < 1e-9 and r.max() < 1e-6
    noisy = np.stack([T @ se3_exp(rng.normal(0, [0.01] * 3 + [0.002] * 3)) for T in gt])
    r0, t0 = offset_free_errors(noisy @ off, gt)
    r1, t1 = relative_pose_errors(noisy, gt)
    assert np.sqrt(np.mean(t0 ** 2)) == pytest.approx(np.sqrt(np.mean(t1 ** 2)), rel=0.15)
    assert np.sqrt(np.mean(r0 ** 2)) == pytest.approx(np.sqrt(np.mean(r1 ** 2)), rel=0.15)
    # a symmetric object: a half turn about its axis, then the offset, is still offset-free
    flip = np.eye(4)
    flip[:3, :3] = so3_exp([0, 0, math.pi])
    est = gt @ off
    est[::2] = est[::2] @ flip
    r, t = offset_free_errors(est, gt, flip[None])
    assert t.max() < 1e-6 and r.max() < 1e-4


def test_known_step_gives_known_value():
    n = 11
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    est = gt.copy()
    est[5:, :3, 3] += [0.003, 0.004, 0.0]          # a 5 mm step at frame 5
    est[8:, :3, :3] = so3_exp([0, 0, math.radians(2.0)])  # a 2 deg step at frame 8
    rot, tr = relative_pose_errors(est, gt)
    assert len(rot) == 10
    assert np.isclose(tr[4] * 1000, 5.0) and np.isclose(rot[7], 2.0)
    # the rotation about the object origin adds no relative translation
    assert np.count_nonzero(tr > 1e-12) == 1 and np.count_nonzero(rot > 1e-9) == 1
    j = jitter(est, gt)
    assert np.isclose(j.trans_mm.rms, math.sqrt(25 / 10)) and np.isclose(j.trans_mm.max, 5.0)
    assert np.isclose(j.rot_deg.rms, math.sqrt(4 / 10)) and j.rot_deg.median == 0.0 and j.trans_mm.n == 10


def test_rpe_matches_definition_by_hand():
    gt = traj(6)
    est = np.stack([T @ se3_exp(rng.normal(size=6) * 0.01) for T in gt])
    rot, tr = relative_pose_errors(est, gt)
    for k in range(1, 6):
        E = np.linalg.inv(np.linalg.inv(gt[k - 1]) @ gt[k]) @ (np.linalg.inv(est[k - 1]) @ est[k])
        ang = math.degrees(math.acos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
        assert np.isclose(rot[k - 1], ang, atol=1e-6) and np.isclose(tr[k - 1], np.linalg.norm(E[:3, 3]))


def test_missing_frames_are_skipped():
    gt = traj(10)
    est = gt.copy()
    est[4] = np.nan
    rot, tr = relative_pose_errors(est, gt)
    assert len(rot) == 7 and np.allclose(tr, 0, atol=1e-12)
    valid = np.ones(10, bool)
    valid[0] = False
    assert len(relative_pose_errors(gt, gt, valid=valid)[0]) == 8
    assert np.isnan(add_errors(est, gt, np.zeros((1, 3))))[4]
    with pytest.raises(MetricError):
        jitter(gt[:5], gt)
    assert summarize(np.array([np.nan])).n == 0


def test_symmetry_minimal_relative_pose():
    gt = np.repeat(np.eye(4)[None], 6, axis=0)
    flip = np.eye(4)
    flip[:3, :3] = so3_exp([0, 0, math.pi])
    est = gt.copy()
    est[[1, 3]] = flip
    assert jitter(est, gt).rot_deg.max > 179
    j = jitter(est, gt, symmetries=flip[None])
    assert j.rot_deg.max < 1e-6
    un = unwrap_symmetry(est, flip[None])
    assert np.allclose(un, gt, atol=1e-12)
    assert np.allclose(unwrap_symmetry(est, flip[None], T_ref=gt), gt, atol=1e-12)


def test_acceleration_zero_for_constant_velocity_and_known_for_parabola():
    pts = rng.normal(size=(50, 3)) * 0.05
    gt = traj(12)
    assert np.allclose(acceleration_error(gt, gt, pts), 0)
    lin = traj(12, w=(0, 0, 0))
    assert np.allclose(acceleration_magnitude(lin, pts), 0, atol=1e-15)
    par = np.repeat(np.eye(4)[None], 12, axis=0)
    a = 2.0  # m/s^2
    t = np.arange(12) / 30
    par[:, 0, 3] = 0.5 * a * t ** 2
    stamps = (t * 1e9).astype(np.int64)
    assert np.allclose(acceleration_magnitude(par, pts, stamps), a, rtol=1e-6)
    assert np.allclose(acceleration_magnitude(par, pts), a / 900, rtol=1e-6)
    assert np.allclose(acceleration_error(par, np.repeat(np.eye(4)[None], 12, 0), pts, stamps), a, rtol=1e-6)


def test_high_frequency_energy_separates_frequencies():
    n, fps = 300, 30.0
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    t = np.arange(n) / fps
    slow, fast = gt.copy(), gt.copy()
    slow[:, 0, 3] = 0.002 * np.sin(2 * np.pi * 1.0 * t)
    fast[:, 0, 3] = 0.002 * np.sin(2 * np.pi * 10.0 * t)
    hs, hf = high_frequency_error(slow, gt, 5.0, fps=fps), high_frequency_error(fast, gt, 5.0, fps=fps)
    assert hs.trans_share < 0.01 and hf.trans_share > 0.99
    assert np.isclose(hf.trans_rms_mm, 2.0 / math.sqrt(2), rtol=0.02)
    stamps = (t * 1e9).astype(np.int64)
    assert np.isclose(high_frequency_error(fast, gt, 5.0, stamps_ns=stamps).trans_rms_mm, hf.trans_rms_mm)
    fast[7] = np.nan   # a gap is interpolated
    assert high_frequency_error(fast, gt, 5.0, fps=fps).trans_share > 0.95
    assert np.allclose(tangent_errors(slow, gt)[:, 3], slow[:, 0, 3], atol=1e-12)


def test_lag_of_shifted_trajectory():
    n = 120
    t = np.arange(n + 10) / 30
    pos = np.stack([0.1 * np.sin(2 * np.pi * 0.4 * t), 0.05 * np.cos(2 * np.pi * 0.25 * t), 0 * t], 1)
    gt = np.repeat(np.eye(4)[None], n, 0)
    est = gt.copy()
    gt[:, :3, 3] = pos[5:5 + n]
    est[:, :3, 3] = pos[2:2 + n]      # est[k] = gt[k - 3]: 3 frames behind
    assert abs(lag_frames(est, gt) - 3.0) < 0.1
    assert abs(lag_frames(gt, est) + 3.0) < 0.1
    assert abs(lag_frames(gt, gt)) < 1e-6
    assert math.isnan(lag_frames(np.repeat(np.eye(4)[None], 20, 0), np.repeat(np.eye(4)[None], 20, 0)))
    # a stretch of gross errors (a twin 20 cm off for a third of the frames) is no delay: the
    # correlation of the whole trajectories reads 3 frames behind as 5
    bad = est.copy()
    bad[:40, 0, 3] += 0.2
    assert abs(lag_frames(bad, gt) - 3.0) < 0.2


def test_stationarity_spread():
    n = 40
    T_wo = se3_exp(np.array([0.3, 0.2, -0.1, 0.1, 0.2, 0.8]))
    T_wc = np.stack([se3_exp(rng.normal(size=6) * 0.1) for _ in range(n)])
    T_co = np.einsum("nij,jk->nik", np.linalg.inv(T_wc), T_wo)
    s = stationarity_spread(compose(T_wc, T_co))
    assert s.trans_rms_mm < 1e-9 and s.rot_rms_deg < 1e-6 and np.allclose(s.T_mean, T_wo)
    # +-2 mm alternating along x: spread exactly 2 mm; +-1 deg about z: 1 deg
    W = np.repeat(T_wo[None], n, 0)
    W[:, 0, 3] += 0.002 * (-1) ** np.arange(n)
    W[:, :3, :3] = np.einsum("ij,njk->nik", T_wo[:3, :3], np.stack([so3_exp([0, 0, math.radians(1) * (-1) ** k]) for k in range(n)]))
    s = stationarity_spread(W)
    assert np.isclose(s.trans_rms_mm, 2.0) and np.isclose(s.rot_rms_deg, 1.0, atol=1e-6) and s.n == n
    W[3] = np.nan
    assert stationarity_spread(W).n == n - 1
