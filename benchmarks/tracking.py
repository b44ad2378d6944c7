"""Tracking benchmark: static objects seen from a handheld camera at 30 Hz, plus a moving object.

Scene (simulated, seeded): a smooth handheld camera path (1-3 mm/frame, slow rotations) looking at
several objects that stand still in the world. Detections ``T_cam_obj`` get noise (sigma_t per
axis in metres, sigma_R per axis in radians) and, with probability ``outlier_rate``, an outlier
offset of ``outlier_t`` metres and ``outlier_rot`` radians in random directions. The tracker
runs in the world frame with the known camera poses (ego-motion source "given").

Reported per trajectory kind (raw detections, raw with outlier frames masked, causal filter, RTS smoother): RMS / p95 frame-to-frame
jitter (RPE, delta 1, camera frame) in mm and degrees, mean ADD (mm) with the objects' YCB
evaluation points (a synthetic point set when the sample data is missing), world-frame
stationarity spread; plus the share of outliers rejected by the gate, of inliers accepted, and
the tracker step time per object. A second table follows one moving object (constant velocity,
then a turn) with the same default settings and reports the lag from cross-correlation.

``python -m benchmarks tracking`` (or ``python -m benchmarks.tracking``); ``main(argv)``.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from tracking import Detection, FilterConfig, MatchKind, Tracker, TrackerConfig, TrackStatus
from geometry.lie import se3_inv, so3_exp
from evaluation.stability import add_errors, jitter, lag_frames, stationarity_spread

__all__ = ["main", "run_static", "run_moving"]

_MODELS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ycbv-sample" / "models"
_OBJECTS = ("003_cracker_box", "006_mustard_bottle", "035_power_drill", "010_potted_meat_can")
_NS = 1_000_000_000 // 30


def _load_points(name: str, rng: np.random.Generator) -> np.ndarray:
    p = _MODELS / name / "points.xyz"
    if p.exists():
        return np.loadtxt(p, dtype=float).reshape(-1, 3)[:, :3]
    return rng.uniform(-0.05, 0.05, (500, 3))


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam with the camera z axis towards ``target`` (x right, y down)."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def camera_path(n: int, rng: np.random.Generator) -> np.ndarray:
    """Smooth handheld path T_world_cam (n, 4, 4): sums of slow sines, ~1-3 mm/frame."""
    t = np.arange(n) / 30.0
    eye = np.zeros((n, 3))
    for d in range(3):
        for f, a in ((0.11, 0.09), (0.23, 0.04), (0.47, 0.01)):
            eye[:, d] += a * np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi))
    eye += [0.0, -0.75, 0.45]
    target = np.array([0.0, 0.0, 0.05]) + 0.02 * np.sin(2 * np.pi * 0.3 * t)[:, None]
    return np.stack([_look_at(e, g) for e, g in zip(eye, target)])


def _noisy(T: np.ndarray, rng, sigma_t: float, sigma_r: float) -> np.ndarray:
    N = T.copy()
    N[:3, :3] = T[:3, :3] @ so3_exp(rng.normal(0, sigma_r, 3))
    N[:3, 3] = T[:3, 3] + rng.normal(0, sigma_t, 3)
    return N


def _outlier(T: np.ndarray, rng, out_t: float, out_r: float) -> np.ndarray:
    a = rng.normal(size=3)
    b = rng.normal(size=3)
    N = T.copy()
    N[:3, :3] = T[:3, :3] @ so3_exp(out_r * a / np.linalg.norm(a))
    N[:3, 3] = T[:3, 3] + out_t * b / np.linalg.norm(b)
    return N


def _collect(tracker: Tracker, name: str, per_frame: list, n: int):
    """Per-frame T_cam_obj of the main track of ``name`` and its id (most hits)."""
    counts: dict[int, int] = {}
    for states in per_frame:
        for s in states:
            if s.name == name:
                counts[s.track_id] = counts.get(s.track_id, 0) + 1
    if not counts:
        return np.full((n, 4, 4), np.nan), None
    tid = max(counts, key=counts.get)
    out = np.full((n, 4, 4), np.nan)
    for k, states in enumerate(per_frame):
        for s in states:
            if s.track_id == tid:
                out[k] = s.T_cam_obj
    return out, tid


def run_static(frames: int = 300, seed: int = 0, sigma_t: float = 0.005, sigma_r: float = math.radians(3.0),
               outlier_rate: float = 0.1, outlier_t: float = 0.05, outlier_rot: float = math.radians(30.0),
               filter_config: FilterConfig = FilterConfig(), tracker_config: TrackerConfig = TrackerConfig(),
               objects: Sequence[str] = _OBJECTS) -> dict:
    """Simulate and evaluate the static-objects scene; returns a dict of results."""
    rng = np.random.default_rng(seed)
    T_wc = camera_path(frames, rng)
    pts = {o: _load_points(o, rng) for o in objects}
    T_wo = {}
    for i, o in enumerate(objects):
        ang = 2 * np.pi * i / len(objects)
        T = np.eye(4)
        T[:3, :3] = so3_exp(rng.normal(0, 1.0, 3))
        T[:3, 3] = [0.18 * math.cos(ang), 0.18 * math.sin(ang), 0.08]
        T_wo[o] = T
    T_co_gt = {o: np.einsum("nij,jk->nik", np.stack([se3_inv(T) for T in T_wc]), T_wo[o]) for o in objects}
    raw = {o: np.empty((frames, 4, 4)) for o in objects}
    is_out = {o: rng.random(frames) < outlier_rate for o in objects}
    tracker = Tracker(tracker_config, filter_config)
    per_frame, matches, step_s = [], [], []
    for k in range(frames):
        dets = []
        for o in objects:
            T = T_co_gt[o][k]
            Z = _outlier(T, rng, outlier_t, outlier_rot) if is_out[o][k] else _noisy(T, rng, sigma_t, sigma_r)
            raw[o][k] = Z
            dets.append(Detection(o, Z, 1.0, k * _NS))
        t0 = time.perf_counter()
        states = tracker.step(dets, k * _NS, T_world_cam=T_wc[k])
        step_s.append(time.perf_counter() - t0)
        per_frame.append(states)
        matches.append(list(tracker.last_matches))
    rows = {"raw": [], "raw_inliers": [], "filter": [], "smoother": []}
    rejected = inliers_ok = n_out = n_in = 0
    for j, o in enumerate(objects):
        filt, tid = _collect(tracker, o, per_frame, frames)
        sm = np.full((frames, 4, 4), np.nan)
        if tid is not None:
            s = tracker.smooth(tid)
            idx = ((s.stamps_ns + _NS // 2) // _NS).astype(int)
            sm[idx] = np.einsum("nij,njk->nik", np.stack([se3_inv(T) for T in T_wc[idx]]), s.T_world_obj)
        valid = np.all(np.isfinite(filt.reshape(frames, -1)), axis=1)
        for kind, traj in (("raw", raw[o]), ("raw_inliers", raw[o]), ("filter", filt), ("smoother", sm)):
            v = valid & ~is_out[o] if kind == "raw_inliers" else valid
            jit = jitter(traj, T_co_gt[o], valid=v)
            add = np.nanmean(add_errors(traj, T_co_gt[o], pts[o], valid=v))
            spread = stationarity_spread(np.einsum("nij,njk->nik", T_wc, traj), valid=v)
            rows[kind].append((jit.trans_mm.rms, jit.rot_deg.rms, jit.trans_mm.p95, jit.rot_deg.p95, add * 1000,
                               spread.trans_rms_mm, spread.rot_rms_deg))
        for k in range(frames):
            tid_k, kind_k = matches[k][j]
            updated_main = kind_k == MatchKind.UPDATED and tid_k == tid
            if is_out[o][k]:
                n_out += 1
                rejected += not updated_main
            elif valid[k] and k > 0 and valid[k - 1]:
                n_in += 1
                inliers_ok += updated_main
    res = {kind: np.mean(np.array(v), axis=0) for kind, v in rows.items()}
    res["outliers_rejected"] = rejected / max(1, n_out)
    res["inliers_accepted"] = inliers_ok / max(1, n_in)
    res["step_ms_per_object"] = 1000.0 * float(np.median(step_s)) / len(objects)
    res["n_outliers"] = n_out
    res["objects"] = list(objects)
    res["frames"] = frames
    return res


def run_moving(frames: int = 150, seed: int = 1, sigma_t: float = 0.005, sigma_r: float = math.radians(3.0),
               speed: float = 0.3, turn_frames: int = 15, filter_config: FilterConfig = FilterConfig(),
               tracker_config: TrackerConfig = TrackerConfig(), spin: float = 0.5) -> dict:
    """One object moving at ``speed`` m/s in a straight line, then turning 90 degrees over
    ``turn_frames`` frames (while rotating about its axis at ``spin`` rad/s), seen by a static camera;
    lag, jitter, position error and the share of detections that did not update the track."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / 30.0
    T_gt = np.empty((frames, 4, 4))
    T = np.eye(4)
    T[:3, 3] = [-0.3, 0.0, 0.8]
    heading = 0.0
    turn_start, turn_len = frames // 2, turn_frames
    for k in range(frames):
        T_gt[k] = T
        if turn_start <= k < turn_start + turn_len:
            heading += (math.pi / 2) / turn_len
        v = speed * np.array([math.cos(heading), math.sin(heading), 0.0])
        T = T.copy()
        T[:3, 3] = T[:3, 3] + v * dt
        T[:3, :3] = T[:3, :3] @ so3_exp(np.array([0.0, 0.0, spin * dt]))
    tracker = Tracker(tracker_config, filter_config)
    raw = np.stack([_noisy(T, rng, sigma_t, sigma_r) for T in T_gt])
    est = np.full((frames, 4, 4), np.nan)
    ids = set()
    missed = 0
    for k in range(frames):
        states = tracker.step([Detection("obj", raw[k], 1.0, k * _NS)], k * _NS)
        missed += k > 0 and tracker.last_matches[0][1] != MatchKind.UPDATED
        for s in states:
            if s.status == TrackStatus.CONFIRMED:
                est[k] = s.T_world_obj
                ids.add(s.track_id)
    valid = np.all(np.isfinite(est.reshape(frames, -1)), axis=1)
    win = slice(turn_start - 20, turn_start + turn_len + 20)
    err_turn = np.linalg.norm(est[win, :3, 3] - T_gt[win, :3, 3], axis=1)
    return {"lag_raw": lag_frames(raw, T_gt, valid=valid), "lag_filter": lag_frames(est, T_gt, valid=valid),
            "jit_raw": jitter(raw, T_gt, valid=valid), "jit_filter": jitter(est, T_gt, valid=valid),
            "max_err_turn_mm": 1000 * float(np.nanmax(err_turn)), "track_ids": len(ids),
            "not_updated": missed / (frames - 1),
            "rms_err_mm": 1000 * float(np.sqrt(np.nanmean(np.sum((est[:, :3, 3] - T_gt[:, :3, 3]) ** 2, 1))))}


def run_picked_up(speed: float, sigma_t: float = 0.005, confidence: float = 1.0, seed: int = 0, frames: int = 70,
                  rest_frames: int = 20, ramp_s: float = 0.3, filter_config: FilterConfig = FilterConfig()) -> dict:
    """One object at rest for ``rest_frames`` frames, then picked up: it accelerates evenly to
    ``speed`` m/s over ``ramp_s`` seconds and goes on in a straight line (static camera, 30 Hz,
    detections with ``sigma_t`` m per axis and 1 deg noise at ``confidence``). Mean position
    error of the confirmed track and of the detections after the onset (mm), while at rest
    (frames 8 to the onset), the share of detections that did not update a track, track ids."""
    rng = np.random.default_rng(seed)
    t = np.maximum(0.0, (np.arange(frames) - rest_frames) / 30.0)
    x = np.where(t < ramp_s, 0.5 * speed / ramp_s * t ** 2, 0.5 * speed * ramp_s + speed * (t - ramp_s))
    tracker = Tracker(TrackerConfig(), filter_config)
    err, raw_err, ids, missed = np.full(frames, np.nan), np.empty(frames), set(), 0
    for k in range(frames):
        T = np.eye(4)
        T[:3, 3] = [x[k], 0.0, 0.8]
        Z = _noisy(T, rng, sigma_t, math.radians(1.0))
        raw_err[k] = np.linalg.norm(Z[:3, 3] - T[:3, 3])
        states = tracker.step([Detection("obj", Z, confidence, k * _NS)], k * _NS)
        missed += k > 0 and tracker.last_matches[0][1] != MatchKind.UPDATED
        for s in states:
            if s.status == TrackStatus.CONFIRMED:
                err[k] = np.linalg.norm(s.T_world_obj[:3, 3] - T[:3, 3])
                ids.add(s.track_id)
    moving = slice(rest_frames, frames)
    return {"err_mm": 1000 * float(np.nanmean(err[moving])), "raw_mm": 1000 * float(raw_err[moving].mean()),
            "rest_mm": 1000 * float(np.nanmean(err[8:rest_frames])), "not_updated": missed / (frames - 1),
            "track_ids": len(ids)}


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks tracking", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=3, help="number of random scenes averaged")
    args = ap.parse_args(argv)
    results = [run_static(args.frames, seed=s) for s in range(args.seeds)]
    agg = {k: np.mean([r[k] for r in results], axis=0) for k in ("raw", "raw_inliers", "filter", "smoother", "outliers_rejected",
                                                                   "inliers_accepted", "step_ms_per_object")}
    n_out = sum(r["n_outliers"] for r in results)
    print(f"Tracking benchmark: {len(results[0]['objects'])} static objects ({', '.join(results[0]['objects'])}), "
          f"handheld camera, 30 Hz, {args.frames} frames x {args.seeds} seeds")
    print("noise sigma_t 5 mm, sigma_R 3 deg per axis; 10 % outliers of 5 cm + 30 deg; known camera poses; "
          "default FilterConfig/TrackerConfig")
    hdr = (f"{'trajectory':<11} {'jit_t RMS mm':>12} {'jit_R RMS deg':>13} {'jit_t p95':>9} {'jit_R p95':>9} "
           f"{'ADD mm':>7} {'world spread mm':>15} {'world spread deg':>16}")
    print(hdr)
    print("-" * len(hdr))
    for kind in ("raw", "raw_inliers", "filter", "smoother"):
        v = agg[kind]
        print(f"{kind:<11} {v[0]:>12.2f} {v[1]:>13.2f} {v[2]:>9.2f} {v[3]:>9.2f} {v[4]:>7.2f} {v[5]:>15.2f} {v[6]:>16.2f}")
    raw, fil, smo = agg["raw"], agg["filter"], agg["smoother"]
    rin = agg["raw_inliers"]
    print(f"jitter reduction filter vs raw: translation {raw[0] / fil[0]:.1f}x, rotation {raw[1] / fil[1]:.1f}x "
          f"(vs inlier-only raw: {rin[0] / fil[0]:.1f}x, {rin[1] / fil[1]:.1f}x); "
          f"smoother vs raw: {raw[0] / smo[0]:.1f}x, {raw[1] / smo[1]:.1f}x")
    print(f"outliers rejected by the gate: {100 * agg['outliers_rejected']:.1f} % of {n_out}; "
          f"inliers accepted: {100 * agg['inliers_accepted']:.1f} %")
    print(f"tracker step time per object (median): {agg['step_ms_per_object']:.3f} ms")
    checks = {
        "filter jitter >= 3x lower (t and R)": raw[0] >= 3 * fil[0] and raw[1] >= 3 * fil[1],
        "filter ADD not above raw": fil[4] <= raw[4],
        "outliers rejected >= 95 %": agg["outliers_rejected"] >= 0.95,
        "smoother better than filter": smo[0] < fil[0] and smo[1] < fil[1] and smo[4] <= fil[4],
        "step <= 0.3 ms per object": agg["step_ms_per_object"] <= 0.3,
    }
    mv = run_moving()
    print()
    print("Moving object (static camera, 0.3 m/s straight, then a 90 deg turn in 0.5 s, 0.5 rad/s spin), same defaults:")
    hdr2 = f"{'trajectory':<10} {'lag frames':>10} {'jit_t RMS mm':>12} {'jit_R RMS deg':>13}"
    print(hdr2)
    print("-" * len(hdr2))
    print(f"{'raw':<10} {mv['lag_raw']:>10.2f} {mv['jit_raw'].trans_mm.rms:>12.2f} {mv['jit_raw'].rot_deg.rms:>13.2f}")
    print(f"{'filter':<10} {mv['lag_filter']:>10.2f} {mv['jit_filter'].trans_mm.rms:>12.2f} "
          f"{mv['jit_filter'].rot_deg.rms:>13.2f}")
    print(f"filter position error: RMS {mv['rms_err_mm']:.1f} mm, max around the turn {mv['max_err_turn_mm']:.1f} mm")
    checks["moving: lag <= 2 frames"] = abs(mv["lag_filter"]) <= 2.0
    print()
    print("Motion models (track.filter.motion_model), default and low process noise (sigma_acc x 0.3):")
    hdr3 = (f"{'model':<11} {'noise':<8} {'static jit_t/R':>15} {'static ADD mm':>13} {'spin 0.5: ids lag rms mm':>25} "
            f"{'spin 6: ids lag rms mm':>23}")
    print(hdr3)
    print("-" * len(hdr3))
    rest = {"rest_mode": not FilterConfig().rest_mode}      # a last row: the default with rest mode switched
    rows = [(m, lab, f, {}) for m in ("body_twist", "decoupled") for lab, f in (("default", 1.0), ("low", 0.3))]
    for mm, label, f, extra in rows + [("body_twist", f"rest {'on' if rest['rest_mode'] else 'off'}", 1.0, rest)]:
        fc = FilterConfig(motion_model=mm, sigma_acc_trans=FilterConfig().sigma_acc_trans * f,
                          sigma_acc_rot=FilterConfig().sigma_acc_rot * f, **extra)
        st = run_static(args.frames, seed=0, filter_config=fc)["filter"]
        m1, m6 = run_moving(filter_config=fc), run_moving(filter_config=fc, spin=6.0)
        cell = lambda m: f"{m['track_ids']:>3d} {m['lag_filter']:>5.2f} {m['rms_err_mm']:>6.1f}"
        print(f"{mm:<11} {label:<8} {st[0]:>7.2f}/{st[1]:<7.2f} {st[4]:>13.2f} {cell(m1):>25} {cell(m6):>23}")
        if mm == "decoupled":
            checks[f"decoupled ({label} noise): one track through spin 6 rad/s + turn, lag <= 1"] = \
                m6["track_ids"] <= (1 if label == "default" else 2) and abs(m6["lag_filter"]) <= 1.0
    print()
    before = FilterConfig(sigma_acc_trans=0.2, steady_sigma_scale=0.0)
    print("Picked up (at rest 20 frames, then to the speed within 0.3 s, straight on; static camera): mean error of the "
          "track after the onset / of the detections (mm), at rest (mm), detections not updating a track, track ids; "
          "3 seeds. 'two models': the rest-mode IMM of the stop before (moving model 0.2 m/s^2/sqrt(Hz))")
    hdr4 = f"{'noise, confidence':<18} {'filter':<11} " + " ".join(f"{f'{v:g} m/s':>24}" for v in (0.066, 0.3, 0.6, 1.0))
    print(hdr4)
    print("-" * len(hdr4))
    for sigma_t, conf in ((0.005, 1.0), (0.002, 0.9), (0.001, 0.14)):
        for label, fc in (("default", FilterConfig()), ("two models", before)):
            cells = []
            for v in (0.066, 0.3, 0.6, 1.0):
                r = [run_picked_up(v, sigma_t, conf, seed=s, filter_config=fc) for s in range(3)]
                m = {k: float(np.mean([x[k] for x in r])) for k in r[0]}
                cells.append(f"{m['err_mm']:.1f}/{m['raw_mm']:.1f} {m['rest_mm']:.2f} {100 * m['not_updated']:.0f}% {max(x['track_ids'] for x in r)}")
                if label == "default":
                    checks[f"picked up at {v:g} m/s, {1000 * sigma_t:g} mm: track closer than the detections, all updated"] = \
                        m["err_mm"] < m["raw_mm"] and m["not_updated"] == 0
            print(f"{f'{1000 * sigma_t:g} mm, {conf:g}':<18} {label:<11} " + " ".join(f"{c:>24}" for c in cells))
    print()
    for k, ok in checks.items():
        print(f"[{'PASS' if ok else 'FAIL'}] {k}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
