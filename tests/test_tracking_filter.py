"""Error-state SE(3) filter: noise reduction (synthetic and real YCB-Video ground truth), gating,
symmetric flips, confidence weighting, filterpy equivalence, variable dt, smoother."""
import math
from pathlib import Path

import numpy as np
import pytest

from tracking import FilterConfig, ObjectSymmetry, PoseFilter, smooth_track
from tracking.errors import DetectionError, StampError
from geometry.lie import se3_exp, se3_inv, se3_log, so3_exp
from tracking.motion import process_noise
from tracking.noise import measurement_noise
from evaluation.stability import add_errors, jitter

NS = 33_333_333
YCBV = Path(__file__).resolve().parents[2] / "shared" / "data" / "ycbv-sample"


def noisy(T, rng, st=0.005, sr=math.radians(3)):
    N = T.copy()
    N[:3, :3] = T[:3, :3] @ so3_exp(rng.normal(0, sr, 3))
    N[:3, 3] = T[:3, 3] + rng.normal(0, st, 3)
    return N


def outlier(T, rng, ot=0.05, orot=math.radians(30)):
    a, b = rng.normal(size=3), rng.normal(size=3)
    N = T.copy()
    N[:3, :3] = T[:3, :3] @ so3_exp(orot * a / np.linalg.norm(a))
    N[:3, 3] = T[:3, 3] + ot * b / np.linalg.norm(b)
    return N


def run(cfg, Zs, stamps, sym=None, conf=None):
    f = PoseFilter(cfg, Zs[0], int(stamps[0]), symmetry=sym, record=True)
    out = [f.T]
    acc = [True]
    for k in range(1, len(Zs)):
        ok, _ = f.step(int(stamps[k]), Zs[k], 1.0 if conf is None else conf[k])
        out.append(f.T)
        acc.append(ok)
    return f, np.stack(out), np.array(acc)


def static_gt(n, seed=0):
    T = se3_exp(np.random.default_rng(seed).normal(size=6) * 0.3)
    return np.repeat(T[None], n, axis=0)


def test_static_noise_is_reduced_and_covariance_shrinks():
    rng = np.random.default_rng(1)
    gt = static_gt(150)
    Z = np.stack([noisy(T, rng) for T in gt])
    f, est, acc = run(FilterConfig(), Z, np.arange(150) * NS)
    jr, jf = jitter(Z, gt), jitter(est, gt)
    assert jf.trans_mm.rms < jr.trans_mm.rms / 2 and jf.rot_deg.rms < jr.rot_deg.rms / 2
    pts = rng.uniform(-0.05, 0.05, (200, 3))
    assert np.nanmean(add_errors(est[30:], gt[30:], pts)) < np.nanmean(add_errors(Z[30:], gt[30:], pts))
    sd = np.sqrt(np.diag(f.pose_covariance))
    assert np.all(sd[3:] < 0.005) and np.all(sd[:3] < math.radians(3))
    assert acc.mean() > 0.97


@pytest.mark.parametrize("video", ["0000", "0001"])
def test_real_ycbv_ground_truth_with_injected_noise(video):
    import scipy.io as scipy_io
    folder = YCBV / "data" / video
    metas = sorted(folder.glob("*-meta.mat"))
    if not metas:
        pytest.skip("ycbv-sample data not available")
    m = [scipy_io.loadmat(p) for p in metas]
    T_cw = np.stack([np.vstack([x["rotation_translation_matrix"], [0, 0, 0, 1]]) for x in m])
    T_wc = np.stack([se3_inv(T) for T in T_cw])
    cls = m[0]["cls_indexes"].ravel()
    rng = np.random.default_rng(7)
    ratios_t, ratios_r = [], []
    for j in range(len(cls)):
        T_co = np.stack([np.vstack([x["poses"][:, :, j], [0, 0, 0, 1]]) for x in m])
        for _ in range(3):
            Z_co = np.stack([noisy(T, rng) for T in T_co])
            Z_wo = np.einsum("nij,njk->nik", T_wc, Z_co)
            _, est_wo, _ = run(FilterConfig(), Z_wo, np.arange(len(m)) * NS)
            est_co = np.einsum("nij,njk->nik", T_cw, est_wo)
            jr, jf = jitter(Z_co, T_co), jitter(est_co, T_co)
            ratios_t.append(jf.trans_mm.rms / jr.trans_mm.rms)
            ratios_r.append(jf.rot_deg.rms / jr.rot_deg.rms)
    assert np.mean(ratios_t) < 0.6 and np.mean(ratios_r) < 0.6


def test_gate_rejects_outliers_accepts_normal_measurements():
    rng = np.random.default_rng(3)
    n = 300
    gt = static_gt(n, 3)
    is_out = rng.random(n) < 0.1
    is_out[:5] = False
    Z = np.stack([outlier(T, rng) if o else noisy(T, rng) for T, o in zip(gt, is_out)])
    _, est, acc = run(FilterConfig(), Z, np.arange(n) * NS)
    assert (~acc[is_out]).mean() >= 0.95
    assert acc[~is_out].mean() >= 0.97
    assert jitter(est, gt).trans_mm.rms < jitter(Z, gt).trans_mm.rms / 3
    # gating off: outliers are accepted and hurt
    _, est2, acc2 = run(FilterConfig(gate=False), Z, np.arange(n) * NS)
    assert acc2.all() and jitter(est2, gt).trans_mm.rms > jitter(est, gt).trans_mm.rms


def test_gate_uses_innovation_covariance_before_update():
    f = PoseFilter(FilterConfig(rest_mode=False), np.eye(4), 0)
    f.predict(NS)
    Z = se3_exp(np.array([0, 0, 0, 0.003, 0, 0]))
    inn = f.innovation(Z)
    S = f.P[:6, :6] + measurement_noise(f.config, 1.0)
    assert np.allclose(inn.S, S)
    assert np.isclose(inn.d2, inn.y @ np.linalg.solve(S, inn.y))
    assert f.update(Z)[0]
    # rest mode: the smaller of the two models' distances (a measurement either of them explains passes)
    g = PoseFilter(FilterConfig(rest_mode=True), np.eye(4), 0)
    g.step(NS, se3_exp(np.array([0, 0, 0, 0.01, 0, 0])))
    g.predict(2 * NS)
    inn = g.innovation(Z)
    per_model = [(inn.y - d[:6]) @ np.linalg.solve(P[:6, :6] + inn.R, inn.y - d[:6]) for d, P in zip(*g.imm.modes)]
    assert np.isclose(inn.d2, min(per_model)) and inn.d2 <= inn.y @ inn.S_inv @ inn.y + 1e-12


def test_discrete_symmetry_flips_do_not_disturb_the_filter():
    rng = np.random.default_rng(5)
    n = 120
    gt = static_gt(n, 5)
    flip = np.eye(4)
    flip[:3, :3] = so3_exp([0, 0, math.pi])
    flips = rng.random(n) < 0.3
    Z = np.stack([noisy(T, rng) @ (flip if fl else np.eye(4)) for T, fl in zip(gt, flips)])
    sym = ObjectSymmetry.discrete(flip[None])
    _, est, acc = run(FilterConfig(), Z, np.arange(n) * NS, sym=sym)
    assert acc[1:].mean() > 0.95
    j = jitter(est, gt, symmetries=flip[None])
    assert j.rot_deg.rms < 3.0 and j.trans_mm.rms < 6.0
    # without the symmetry map the flipped measurements are gated out as outliers
    _, _, acc_nosym = run(FilterConfig(), Z, np.arange(n) * NS)
    assert (~acc_nosym[flips]).mean() > 0.95


def test_continuous_symmetry_aligns_measurement_about_axis():
    rng = np.random.default_rng(6)
    n = 80
    gt = static_gt(n, 6)
    offset = np.array([0.0, 0.0, 0.02])
    sym = ObjectSymmetry.continuous([0, 0, 1], offset)

    def spin(phi):
        S = np.eye(4)
        S[:3, :3] = so3_exp([0, 0, phi])
        S[:3, 3] = offset - S[:3, :3] @ offset
        return S
    Z = np.stack([noisy(T, rng) @ spin(rng.uniform(-math.pi, math.pi)) for T in gt])
    f, est, acc = run(FilterConfig(), Z, np.arange(n) * NS, sym=sym)
    assert acc[1:].mean() > 0.95
    # the symmetry axis (object z in the world) and the axis point are well estimated
    z_err = np.degrees(np.arccos(np.clip(est[-1][:3, 2] @ gt[-1][:3, 2], -1, 1)))
    c_err = np.linalg.norm((est[-1] @ np.r_[offset, 1] - gt[-1] @ np.r_[offset, 1])[:3])
    assert z_err < 2.0 and c_err < 0.004


@pytest.mark.parametrize("model", ["inverse", "adaptive"])
def test_low_confidence_measurements_weigh_less(model):
    # the confidence weighting alone (rest mode and the warm-up would gate the 4 mm step after 29
    # exact measurements as an outlier; a low process noise, so that the prediction has weight)
    cfg = FilterConfig(noise_model=model, rest_mode=False, adapt_warmup=False, sigma_acc_trans=0.2)
    assert np.allclose(measurement_noise(cfg, 0.5), measurement_noise(cfg, 1.0) * 4)
    assert np.allclose(measurement_noise(cfg, 1e-6), measurement_noise(cfg, 1.0) * cfg.noise_scale_max ** 2)
    assert np.allclose(measurement_noise(cfg, 100.0), measurement_noise(cfg, 1.0) * cfg.noise_scale_min ** 2)
    moves = []
    for c in (1.0, 0.25):
        f = PoseFilter(cfg, np.eye(4), 0)
        for k in range(1, 30):
            f.step(k * NS, np.eye(4))
        f.step(30 * NS, se3_exp(np.array([0, 0, 0, 0.004, 0, 0])), c)
        moves.append(f.T[0, 3])
    # adaptive: 29 exact measurements taught it a noise 20x below the base (adapt_min), so both move
    # most of the way; the less confident one still less
    assert moves[1] < moves[0] / (3 if model == "inverse" else 1.5)


def test_filterpy_path_matches_fast_path():
    rng = np.random.default_rng(8)
    gt = static_gt(40, 8)
    Z = np.stack([noisy(T, rng) for T in gt])
    stamps = np.cumsum(rng.integers(20, 50, 40)) * 1_000_000
    f1, e1, _ = run(FilterConfig(), Z, stamps)
    f2, e2, _ = run(FilterConfig(use_filterpy_update=True), Z, stamps)
    assert np.allclose(e1, e2, atol=1e-10) and np.allclose(f1.P, f2.P, atol=1e-12)


def test_process_noise_structure_and_variable_dt():
    cfg = FilterConfig(sigma_acc_rot=2.0, sigma_acc_trans=0.5)
    Q = process_noise(cfg, 0.1)
    assert np.isclose(Q[0, 0], 4 * 0.1 ** 3 / 3) and np.isclose(Q[0, 6], 4 * 0.1 ** 2 / 2) and np.isclose(Q[6, 6], 0.4)
    assert np.isclose(Q[3, 3], 0.25 * 0.1 ** 3 / 3) and Q[0, 3] == 0 and np.allclose(Q, Q.T)
    f = PoseFilter(cfg, np.eye(4), 0)
    p0 = f.P[3, 3]
    f.predict(10_000_000)
    p1 = f.P[3, 3]
    f.predict(110_000_000)
    assert p0 < p1 < f.P[3, 3]
    with pytest.raises(StampError):
        f.predict(5)
    with pytest.raises(StampError):
        f.predict(1.5)


def test_constant_velocity_is_followed_without_bias():
    v = np.array([0.2, -0.1, 0.05])
    w = np.array([0.0, 0.0, 0.3])
    n = 90
    gt = np.stack([se3_exp(np.r_[w * k / 30, 0, 0, 0]) for k in range(n)])
    gt[:, :3, 3] = np.arange(n)[:, None] / 30 * v
    f, est, _ = run(FilterConfig(), gt, np.arange(n) * NS)
    assert np.linalg.norm(est[-1][:3, 3] - gt[-1][:3, 3]) < 1e-3
    v_world = est[-1][:3, :3] @ f.velocity[3:]
    assert np.allclose(v_world, v, atol=0.01) and np.allclose(f.velocity[:3], w, atol=0.01)


def test_smoother_beats_filter_and_has_smaller_covariance():
    rng = np.random.default_rng(9)
    n = 150
    gt = static_gt(n, 9)
    Z = np.stack([noisy(T, rng) for T in gt])
    f, est, _ = run(FilterConfig(), Z, np.arange(n) * NS)
    s = smooth_track(f.history)
    assert s.T_world_obj.shape == (n, 4, 4) and s.covariance.shape == (n, 6, 6)
    jf, js = jitter(est, gt), jitter(s.T_world_obj, gt)
    assert js.trans_mm.rms < jf.trans_mm.rms and js.rot_deg.rms < jf.rot_deg.rms
    assert np.allclose(s.T_world_obj[-1], est[-1])
    assert np.all(np.diag(s.covariance[n // 2]) < np.diag(f.history[n // 2].post_P)[:6])
    pts = rng.uniform(-0.05, 0.05, (100, 3))
    assert np.nanmean(add_errors(s.T_world_obj, gt, pts)) < np.nanmean(add_errors(est, gt, pts))


def test_smoother_on_moving_object_with_missing_measurements():
    rng = np.random.default_rng(10)
    n = 100
    gt = np.stack([se3_exp(np.r_[0, 0.2 * k / 30, 0, 0.1 * k / 30, 0, 0]) for k in range(n)])
    f = PoseFilter(FilterConfig(), noisy(gt[0], rng), 0, record=True)
    for k in range(1, n):
        f.step(k * NS, None if 40 <= k < 50 else noisy(gt[k], rng))
    s = smooth_track(f.history)
    assert not s.updated[45] and s.updated[55]
    err = np.linalg.norm(s.T_world_obj[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert err[40:50].max() < 0.006 and np.sqrt(np.mean(err ** 2)) < 0.004


def test_bad_initial_pose_rejected():
    with pytest.raises(DetectionError):
        PoseFilter(FilterConfig(), np.ones((4, 4)), 0)
    with pytest.raises(DetectionError):
        PoseFilter(FilterConfig(), np.eye(3), 0)


def test_transition_matches_finite_difference_of_the_motion_model():
    f = PoseFilter(FilterConfig(), se3_exp(np.array([0.3, 0.1, -0.2, 0.1, 0.2, 0.5])), 0)
    f._xi = np.array([0.4, -0.3, 0.2, 0.1, -0.2, 0.05])
    dt = 1 / 30
    F = f.transition(dt)
    T, xi = f.T, f.velocity
    T1 = T @ se3_exp(xi * dt)
    eps = 1e-6
    for i in range(12):
        d = np.zeros(12)
        d[i] = eps
        Tp = T @ se3_exp(d[:6])
        T1p = Tp @ se3_exp((xi + d[6:]) * dt)
        num = np.r_[se3_log(se3_inv(T1) @ T1p), d[6:]] / eps
        assert np.allclose(num, F[:, i], atol=1e-5)


def test_symmetry_helpers():
    from tracking.symmetry import as_symmetry, symmetry_transforms
    flip = np.eye(4)
    flip[:3, :3] = so3_exp([math.pi, 0, 0])
    s = as_symmetry({"kind": "discrete", "transforms": [flip.tolist()]})
    assert s.symmetric and s.transforms.shape == (1, 4, 4)
    assert symmetry_transforms(s).shape == (2, 4, 4)
    c = as_symmetry({"kind": "continuous", "axis": [0, 0, 2], "offset": [0, 0, 0.01]})
    assert np.allclose(c.axis, [0, 0, 1]) and symmetry_transforms(c, 12).shape == (12, 4, 4)
    T = se3_exp(np.array([0.1, 0.2, 0.3, 0, 0, 0.5]))
    Zr = T @ symmetry_transforms(c, 12)[5]
    assert np.allclose(c.closest(T, Zr), T, atol=1e-9)
    assert not as_symmetry(None).symmetric


def test_decoupled_transition_matches_finite_difference():
    cfg = FilterConfig(motion_model="decoupled", rest_mode=False)      # the moving model's own transition
    f = PoseFilter(cfg, se3_exp(np.array([0.3, 0.1, -0.2, 0.1, 0.2, 0.5])), 0)
    f._xi = np.array([0.4, -0.3, 2.0, 0.1, -0.2, 0.05])
    dt = 1 / 30
    F = f.transition(dt)

    def move(T, xi):
        out = np.eye(4)
        out[:3, :3] = T[:3, :3] @ so3_exp(xi[:3] * dt)
        out[:3, 3] = T[:3, 3] + xi[3:] * dt
        return out
    T, xi = f.T, f.velocity
    T1 = move(T, xi)
    eps = 1e-6
    for i in range(12):
        d = np.zeros(12)
        d[i] = eps
        T1p = move(T @ se3_exp(d[:6]), xi + d[6:])
        num = np.r_[se3_log(se3_inv(T1) @ T1p), d[6:]] / eps
        assert np.allclose(num, F[:, i], atol=1e-5), i
    f.predict(int(dt * 1e9))
    np.testing.assert_allclose(f.T, T1, atol=1e-12)


def test_decoupled_model_keeps_a_fast_spinning_turning_object():
    """Spin (6 rad/s) and a 90 degree turn at low process noise: the body-twist model couples
    spin and travel into a screw and breaks the track into pieces; the decoupled one does not."""
    from benchmarks.tracking import run_moving
    low = dict(sigma_acc_trans=0.06, sigma_acc_rot=0.3, rest_mode=False)     # the motion models alone
    body = run_moving(filter_config=FilterConfig(motion_model="body_twist", **low), spin=6.0)
    dec = run_moving(filter_config=FilterConfig(motion_model="decoupled", **low), spin=6.0)
    assert body["track_ids"] >= 4 and body["rms_err_mm"] > 5 * dec["rms_err_mm"]    # 4 pieces, 98 against 11 mm
    assert dec["track_ids"] <= 2 and dec["not_updated"] < 0.05
    assert abs(dec["lag_filter"]) <= 1.0 and dec["rms_err_mm"] < body["rms_err_mm"]
    with pytest.raises(Exception, match="motion_model"):
        FilterConfig.from_dict({"motion_model": "screw"}, "track.filter")


def test_adaptive_noise_learns_what_the_estimates_show_not_what_their_confidence_claims():
    # an object swinging 10 cm at 0.5 Hz, measured within 1 mm / 0.5 deg but with confidence 0.1
    # (``inverse`` reads that as 10x the base noise: 5 cm): the adaptive filter follows it
    rng = np.random.default_rng(3)
    n = 150
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    gt[:, 0, 3] = 0.1 * np.sin(2 * np.pi * 0.5 * np.arange(n) / 30)
    Z = np.stack([noisy(T, rng, 0.001, math.radians(0.5)) for T in gt])
    conf = np.full(n, 0.1)
    errs, sig = {}, {}
    for model in ("inverse", "adaptive"):
        f, est, acc = run(FilterConfig(noise_model=model), Z, np.arange(n) * NS, conf=conf)
        errs[model] = np.linalg.norm(est[30:, :3, 3] - gt[30:, :3, 3], axis=1).mean()
        sig[model] = f.noise_scale
        assert acc.all()
    assert errs["adaptive"] < errs["inverse"] / 3, errs
    assert errs["adaptive"] < 0.002                           # within 2 mm while it swings
    assert sig["inverse"][1] == 1.0
    assert 0.05 <= sig["adaptive"][1] < 0.1                  # sigma 5 mm x 10 x k: within 2x of the true 1 mm
    # honest noise (5 mm, 3 deg at confidence 1): it learns about that and still smooths
    gt = static_gt(150, 4)
    Z = np.stack([noisy(T, rng) for T in gt])
    f, est, _ = run(FilterConfig(noise_model="adaptive"), Z, np.arange(150) * NS)
    k = f.noise_scale      # x the base noise (5 mm, 0.05 rad = 2.9 deg)
    assert 0.7 < k[1] < 1.5 and 0.7 < k[0] * 0.05 / math.radians(3) < 1.5
    jr, jf = jitter(Z, gt), jitter(est, gt)
    assert jf.trans_mm.rms < jr.trans_mm.rms / 2 and jf.rot_deg.rms < jr.rot_deg.rms / 2


def test_rest_mode_smooths_a_static_object_and_lets_a_moving_one_go():
    # static: the "at rest" model wins (pose held, velocity 0) and jitter falls well below the
    # constant-velocity filter's; moving at 0.3 m/s: the moving model wins and nothing lags
    rng = np.random.default_rng(21)
    n = 120
    st, sr = 0.002, math.radians(1)
    rest = FilterConfig(rest_mode=True, noise_model="constant", meas_sigma_t=st, meas_sigma_rot=sr)
    cv = FilterConfig(rest_mode=False, noise_model="constant", meas_sigma_t=st, meas_sigma_rot=sr)
    gt = static_gt(n, 21)
    Z = np.stack([noisy(T, rng, st, sr) for T in gt])
    (fr, er, acc), (_, ec, _) = run(rest, Z, np.arange(n) * NS), run(cv, Z, np.arange(n) * NS)
    jr, jc = jitter(er[30:], gt[30:]), jitter(ec[30:], gt[30:])
    assert jr.trans_mm.rms < jc.trans_mm.rms / 2 and jr.rot_deg.rms < jc.rot_deg.rms / 2, (jr, jc)
    assert fr.rest_probability > 0.8 and acc.all()
    assert math.isnan(PoseFilter(cv, gt[0], 0).rest_probability)
    s = smooth_track(fr.history)
    assert jitter(s.T_world_obj[30:], gt[30:]).trans_mm.rms < jr.trans_mm.rms
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    gt[:, 0, 3] = 0.3 * np.arange(n) / 30
    Z = np.stack([noisy(T, rng, st, sr) for T in gt])
    (fr, er, acc), (_, ec, _) = run(rest, Z, np.arange(n) * NS), run(cv, Z, np.arange(n) * NS)
    bias = lambda e: np.linalg.norm((e[30:, :3, 3] - gt[30:, :3, 3]).mean(axis=0))
    assert fr.rest_probability < 0.05 and acc.all()
    assert bias(er) < 0.001 and bias(er) < bias(ec) + 0.0005, (bias(er), bias(ec))
    v_world = er[-1][:3, :3] @ fr.velocity[3:]
    assert np.allclose(v_world, [0.3, 0, 0], atol=0.04)


def test_rest_mode_stops_and_starts_with_the_object():
    # moving 0.2 m/s for 2 s, at rest for 2 s, moving again: the rest probability follows, the
    # track stays within a few mm throughout and is steadier than the plain filter while at rest
    rng = np.random.default_rng(22)
    x = np.concatenate([0.2 * np.arange(60) / 30, np.full(60, 0.4), 0.4 + 0.2 * np.arange(60) / 30])
    gt = np.repeat(np.eye(4)[None], len(x), axis=0)
    gt[:, 0, 3] = x
    Z = np.stack([noisy(T, rng, 0.002, math.radians(1)) for T in gt])
    kw = dict(noise_model="constant", meas_sigma_t=0.002, meas_sigma_rot=math.radians(1))
    f = PoseFilter(FilterConfig(rest_mode=True, **kw), Z[0], 0)
    p, est = [], [f.T]
    for k in range(1, len(x)):
        f.step(k * NS, Z[k])
        p.append(f.rest_probability)
        est.append(f.T)
    est = np.stack(est)
    p = np.array([np.nan] + p)
    assert np.nanmean(p[20:55]) < 0.2 and p[80:115].mean() > 0.8 and p[150:].mean() < 0.2
    err = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert err[10:].max() < 0.008 and err[80:115].mean() < 0.0015
    _, ec, _ = run(FilterConfig(rest_mode=False, **kw), Z, np.arange(len(x)) * NS)
    assert jitter(est[80:115], gt[80:115]).trans_mm.rms < jitter(ec[80:115], gt[80:115]).trans_mm.rms / 1.5


def test_adapt_warmup_learns_the_noise_level_from_the_first_measurements():
    # true noise 1 mm, confidence 0.1 (R(c) reads 50 mm): the running mean over the first
    # measurements gets the level within a few frames; the exponential average alone lags
    rng = np.random.default_rng(23)
    gt = static_gt(8, 23)
    Z = np.stack([noisy(T, rng, 0.001, math.radians(0.5)) for T in gt])
    scale = {}
    for warm in (False, True):
        f, _, acc = run(FilterConfig(adapt_warmup=warm), Z, np.arange(8) * NS, conf=np.full(8, 0.1))
        scale[warm] = f.noise_scale[1]
        assert acc.all()
    assert scale[True] < 0.15 < 0.3 < scale[False], scale
    with pytest.raises(Exception, match="rest_switch_prob"):
        FilterConfig.from_dict({"rest_switch_prob": 1.0})


def test_warmup_refilters_the_track_with_the_learned_noise(monkeypatch):
    # true noise 1 mm, confidence 0.1 (R(c) reads 50 mm): the track is run again from its first
    # measurement with the learned noise, so the next frames average instead of following each
    # new measurement
    rng = np.random.default_rng(29)
    gt = static_gt(8, 29)
    Z = np.stack([noisy(T, rng, 0.001, math.radians(0.5)) for T in gt])
    err, sigma = {}, {}
    for rescale in (True, False):
        if not rescale:
            monkeypatch.setattr(PoseFilter, "_refilter", lambda self, inn, confidence: inn)
        f, out, acc = run(FilterConfig(), Z, np.arange(8) * NS, conf=np.full(8, 0.1))
        assert acc.all()
        err[rescale] = np.mean([np.linalg.norm(out[k][:3, 3] - gt[k][:3, 3]) for k in range(2, 8)])
        sigma[rescale] = np.sqrt(np.diag(f.P)[3:6]).mean()
    assert err[True] < 0.6 * err[False] and err[True] < 0.0006, err       # 0.36 against 1.14 mm
    assert sigma[True] < 0.7 * sigma[False], sigma                         # 0.55 against 1.06 mm


def test_warmup_refilter_keeps_the_velocity_prior_of_a_moving_object(monkeypatch):
    # a box sliding at 66 mm/s, estimates within 0.5 mm at confidence 0.1 (R(c) reads 50 mm):
    # re-filtered with the learned noise, the pose covariance shrinks with it while the
    # velocity's stays what the prior and the measurements support, so the track picks up the
    # motion at once; scaling the whole covariance by the learned factor (the velocity's too)
    # left the velocity at 15 mm/s of uncertainty and the track lagging
    rng = np.random.default_rng(31)
    v = np.array([0.066, 0.0, 0.0])
    gt = [se3_exp(np.r_[0.0, 0.0, 0.0, v * k / 30.0]) @ static_gt(1, 31)[0] for k in range(10)]
    Z = np.stack([noisy(T, rng, 0.0005, math.radians(0.3)) for T in gt])
    cfg = FilterConfig(rest_mode=False)
    f, out, acc = run(cfg, Z, np.arange(10) * NS, conf=np.full(10, 0.1))
    assert acc.all()
    err = np.array([np.linalg.norm(out[k][:3, 3] - gt[k][:3, 3]) for k in range(10)])
    assert err[2:].mean() < 0.0008, err
    assert abs(f.velocity[3:] @ (f.T[:3, :3].T @ v) / (v @ v) - 1.0) < 0.15, f.velocity


def _picked_up(vmax: float, sigma_t: float, rng, n: int = 70, start: int = 20, ramp_s: float = 0.3,
               sigma_r: float = math.radians(1)):
    """An object at rest for ``start`` frames, then accelerating evenly to ``vmax`` m/s over
    ``ramp_s`` and going on at that speed (30 Hz); ground truth and noisy measurements."""
    t = np.maximum(0.0, (np.arange(n) - start) / 30)
    x = np.where(t < ramp_s, 0.5 * vmax / ramp_s * t ** 2, 0.5 * vmax * ramp_s + vmax * (t - ramp_s))
    gt = np.repeat(np.eye(4)[None], n, axis=0)
    gt[:, :3, 3] = np.c_[x, np.zeros(n), np.full(n, 0.8)]
    return gt, np.stack([noisy(T, rng, sigma_t, sigma_r) for T in gt])


@pytest.mark.parametrize("sigma_t, conf, sigma_r", [(0.005, 1.0, math.radians(1)), (0.002, 0.9, math.radians(1)),
                                                     (0.001, 0.14, math.radians(1)), (0.002, 0.9, 0.0)])
def test_an_object_picked_up_is_followed_at_every_speed(sigma_t, conf, sigma_r):
    """Default filter: an object at rest that is picked up (0.066-1 m/s within 0.3 s) is never
    lost (every measurement accepted) and its track stays closer to the truth than the
    measurements after the onset; at rest it stays steadier than them. The two-model IMM of the
    stop before (moving model 0.2 m/s^2/sqrt(Hz)) lost it at 1 m/s, and with a rotation measured
    without noise (its learned noise at the floor) held it back from 66 mm/s on (16 mm behind
    at 2 mm noise): the rest model's pose-only prediction beat the moving model's, uncertain in
    all six velocities, on every frame."""
    for vmax in (0.066, 0.3, 0.6, 1.0):
        errs, meas, rest = [], [], []
        for seed in range(3):
            gt, Z = _picked_up(vmax, sigma_t, np.random.default_rng(seed), sigma_r=sigma_r)
            _, est, acc = run(FilterConfig(), Z, np.arange(len(Z)) * NS, conf=np.full(len(Z), conf))
            assert acc.all(), (vmax, seed)
            e = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
            errs.append(e[20:].mean())
            meas.append(np.linalg.norm(Z[20:, :3, 3] - gt[20:, :3, 3], axis=1).mean())
            rest.append(e[8:19].mean())
        assert np.mean(errs) < np.mean(meas), (vmax, np.mean(errs), np.mean(meas))
        assert np.mean(rest) < 0.5 * np.mean(meas), (vmax, np.mean(rest), np.mean(meas))
