"""Evaluation of pipeline results against ground truth: per-frame accuracy and temporal stability.

``evaluate(gt_path, result_path)`` matches ``/csa6d/estimates`` and ``/csa6d/tracks`` of a result
to ``/ground_truth/objects`` by stamp and class (several instances of a class: Hungarian on
translation distance; an instance with no estimate counts as a miss with infinite error) and
re-runs the tracker's offline RTS smoother over the estimates for a third, "smoothed" trajectory.

Definitions (../shared/docs/field-notes.md): ADD, ADD-S, ADD(S) with the chosen symmetric
convention, the YCB-Video toolbox AUC (VOCap, 0.1 m; the "all" row pools every instance into
one curve), share of ADD-S below 2 cm; jitter = relative pose error with delta 1 against
ground truth (symmetry-minimal), acceleration error of posed model points, lag by
cross-correlation, world-frame stationarity spread of T_world_cam T_cam_obj.
"""
from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.optimize import linear_sum_assignment

from recordings import topics as T
from recordings.catalogue import Catalogue, ObjectInfo, symmetry_transforms
from recordings.errors import RecordingError
from recordings.mcap_io import Decoders, iter_raw, scan_file
from recordings.reader import message_stamp_ns
from recordings.results import read_detections, read_metadata
from recordings.ros2_msgs import pose_to_T
from recordings.ycbv import CLASS_NAMES, SYMMETRY_CONVENTIONS

from .errors import PipelineError

__all__ = ["SOURCES", "EvalData", "evaluate", "collect", "report", "format_report", "JSON_KEYS"]

log = logging.getLogger(__name__)

SOURCES = ("estimates", "tracks", "smoothed")
JSON_KEYS = ("adds_auc", "add_or_adds_auc", "add_auc", "below_2cm", "jitter_t_rms_mm", "jitter_r_rms_deg",
             "jitter_t_offset_free_rms_mm", "jitter_r_offset_free_rms_deg", "lag_frames", "missed", "false",
             "reported", "recall", "precision")


def symmetric_names(catalogue: Catalogue, convention: str) -> set[str]:
    """Objects that count as symmetric for ADD(S): YCB-Video names follow the PoseCNN or BOP
    list; other objects follow their catalogue symmetry."""
    if convention not in ("posecnn", "bop"):
        raise PipelineError(f"--symmetry {convention!r}: expected posecnn or bop")
    ycb = SYMMETRY_CONVENTIONS[convention]
    return {o.name for o in catalogue if (o.name in ycb if o.name in CLASS_NAMES else o.symmetry.symmetric)}


@dataclass
class Series:
    """One object instance seen by one source: per-frame ground truth and result (NaN = missing)."""
    name: str
    stamps: np.ndarray
    T_gt: np.ndarray
    T_est: np.ndarray
    T_world_cam: Optional[np.ndarray]
    info: Optional[ObjectInfo] = None      # the object as its own recording's catalogue has it (pooled sets)


@dataclass
class EvalData:
    """Raw samples (poolable over videos): distances in metres and per-instance series."""
    catalogue: Catalogue
    symmetric: set
    series: dict = field(default_factory=lambda: {s: [] for s in SOURCES})
    # per source and object name: results reported in the evaluated frames, and those matched to
    # no ground-truth instance (a class not in the frame, or more of it than the frame holds)
    reported: dict = field(default_factory=lambda: {s: {} for s in SOURCES})
    false: dict = field(default_factory=lambda: {s: {} for s in SOURCES})

    def merge(self, other: "EvalData") -> "EvalData":
        """Pool another recording's samples (its series keep their own objects)."""
        for s in SOURCES:
            self.series[s] += other.series[s]
            for mine, theirs in ((self.reported[s], other.reported[s]), (self.false[s], other.false[s])):
                for k, v in theirs.items():
                    mine[k] = mine.get(k, 0) + v
        self.symmetric |= other.symmetric
        return self

    def object(self, s: Series) -> ObjectInfo:
        return s.info if s.info is not None else self.catalogue.by_name(s.name)


def _read_gt(path: str):
    scan = scan_file(path, with_attachments=True)
    chans = scan.by_topic()
    if T.GT_OBJECTS not in chans:
        raise RecordingError(f"{path}: no ground truth ({T.GT_OBJECTS}); found: {scan.describe_channels()}")
    from recordings.catalogue import METADATA_NAME
    if METADATA_NAME not in scan.metadata:
        raise RecordingError(f"{path}: no object catalogue (metadata {METADATA_NAME}) for the model points")
    cat = Catalogue.from_metadata(scan.metadata[METADATA_NAME], scan.attachments)
    missing = [o.name for o in cat if o.points is None]
    if missing:
        raise RecordingError(f"{path}: no evaluation points for {', '.join(missing)} (attachments points/<name>.ply)")
    objs = read_detections(path, T.GT_OBJECTS)
    cams: dict[int, np.ndarray] = {}
    if T.GT_CAMERA_POSE in chans:
        dec = Decoders()
        for schema, channel, message in iter_raw(path, [T.GT_CAMERA_POSE], scan.indexed):
            m = dec.decode(schema, channel, message)
            cams[message_stamp_ns(m, message.log_time)] = pose_to_T(m.pose)
    return cat, objs, cams


def false_detections(gts, dets) -> dict[str, int]:
    """Per object name, the results of a frame that no ground-truth instance takes: of a class
    the frame does not hold, or beyond the number of its instances."""
    out: dict[str, int] = {}
    for name in {d.name for d in dets}:
        extra = sum(d.name == name for d in dets) - sum(g.name == name for g in gts)
        if extra > 0:
            out[name] = extra
    return out


def _match(gts, dets) -> list[Optional[np.ndarray]]:
    """Per GT detection, the same-class result pose (Hungarian on translation), else None."""
    out: list[Optional[np.ndarray]] = [None] * len(gts)
    for name in {g.name for g in gts}:
        gi = [i for i, g in enumerate(gts) if g.name == name]
        di = [j for j, d in enumerate(dets) if d.name == name]
        if not di:
            continue
        cost = np.array([[np.linalg.norm(gts[i].T_cam_obj[:3, 3] - dets[j].T_cam_obj[:3, 3]) for j in di] for i in gi])
        r, c = linear_sum_assignment(cost)
        for a, b in zip(r, c):
            out[gi[a]] = dets[di[b]].T_cam_obj
    return out


def _smooth_revised(history: list, hold: int):
    """RTS-smoothed track (segments apart at re-seeds) whose ``hold`` steps before each re-seed
    take the re-seeded pose, as the track stage revises the frames it holds back."""
    from tracking.pose_filter import smooth_track
    sm = smooth_track(history)
    for r in [k for k, h in enumerate(history) if k > 0 and h.F is None]:
        sm.T_world_obj[max(0, r - hold):r] = sm.T_world_obj[r]
    return sm


def _smoothed(result_path: str, est, tracks, cams, catalogue: Catalogue) -> list:
    """RTS-smoothed trajectories of the result's tracks: each track's filter re-run (config
    from the result's metadata) over the estimates the track stage gave it (their ids), a
    superseding estimate its filter's gate rejects re-seeding it (a new smoothing segment; the
    frames the track stage held back before it revised likewise), then smoothed; poses at the
    stamps where the track was written."""
    from recordings.results import Detection
    from tracking.config import FilterConfig, TrackerConfig
    from tracking.pose_filter import PoseFilter
    from tracking.symmetry import as_symmetry
    from .config import TrackConfig
    from .stages.track import held_frames, track_symmetries
    md = read_metadata(result_path, "csa6d.config")
    cfg = json.loads(md["toml_json"]) if md else {}
    track_cfg = cfg.get("track", {})
    fcfg = FilterConfig.from_dict(track_cfg.get("filter", {}), "track.filter")
    src = cfg.get("source", {})
    hold = held_frames(int(track_cfg.get("tracker", {}).get("n_init", TrackerConfig().n_init)),   # as the track stage held them
                       bool(track_cfg.get("backfill", False)), int(track_cfg.get("smooth_lag", 0)),
                       int(src.get("max_in_flight", 16)), not src.get("realtime", False))[0]
    tol = float(track_cfg.get("near_symmetry_m", TrackConfig().near_symmetry_m))
    syms = {k: as_symmetry(v) for k, v in track_symmetries(catalogue, tol).items()}
    written: dict[str, set] = {}                   # track id -> stamps it was written at
    for stamp, dets in tracks:
        for d in dets:
            written.setdefault(d.id, set()).add(stamp)
    last = {tid: max(st) for tid, st in written.items()}
    filters: dict[str, PoseFilter] = {}
    smoothed: dict[str, object] = {}
    names: dict[str, str] = {}
    for stamp, dets in est:
        Twc = cams.get(stamp)
        for f in filters.values():
            f.predict(stamp)
        for d in dets:
            if d.id not in written:
                continue
            Z = d.T_cam_obj if Twc is None else Twc @ d.T_cam_obj
            conf = max(d.score, 1e-6)
            f = filters.get(d.id)
            if f is None:
                filters[d.id], names[d.id] = PoseFilter(fcfg, Z, stamp, conf, syms.get(d.name), record=True), d.name
            elif not f.update(Z, conf)[0]:
                f.restart(Z, stamp, conf)
        for tid in [t for t in filters if last[t] <= stamp]:       # the track's last written frame
            smoothed[tid] = _smooth_revised(filters.pop(tid).history, hold)
    out: dict[int, list] = {s: [] for s, _ in est}
    for tid, sm in smoothed.items():
        for k, stamp in enumerate(sm.stamps_ns):
            stamp = int(stamp)
            if stamp not in written[tid] or stamp not in out:
                continue
            Twc = cams.get(stamp)
            Tc = np.linalg.inv(Twc) @ sm.T_world_obj[k] if Twc is not None else sm.T_world_obj[k]
            out[stamp].append(Detection(names[tid], Tc, 1.0, tid, np.zeros((6, 6))))
    return sorted(out.items())


def collect(gt_path: str, result_path: str, symmetry: str = "posecnn", keyframes: Optional[set[int]] = None,
            smooth: bool = True) -> EvalData:
    """Match results to ground truth; ``keyframes``: stamps to keep (all when None)."""
    cat, gt, cams = _read_gt(gt_path)
    data = EvalData(cat, symmetric_names(cat, symmetry))
    results = {"estimates": read_detections(result_path, T.ESTIMATES), "tracks": read_detections(result_path, T.TRACKS)}
    if smooth:
        results["smoothed"] = _smoothed(result_path, results["estimates"], results["tracks"], cams, cat)
    gt_stamps = [s for s, _ in gt]
    for src, res in results.items():
        by_stamp = dict(res)
        extra = set(by_stamp) - set(gt_stamps)
        if extra and src != "smoothed":
            log.warning("%s: %d %s messages have stamps that are not in the ground truth", result_path, len(extra), src)
        inst: dict[str, dict] = {}
        for stamp, gts in gt:
            if keyframes is not None and stamp not in keyframes:
                continue
            dets = by_stamp.get(stamp, [])
            matched = _match(gts, dets)
            for d in dets:
                data.reported[src][d.name] = data.reported[src].get(d.name, 0) + 1
            for name, n in false_detections(gts, dets).items():
                data.false[src][name] = data.false[src].get(name, 0) + n
            for g, Tm in zip(gts, matched):
                key = g.id or g.name
                d = inst.setdefault(key, {"name": g.name, "stamps": [], "gt": [], "est": [], "cam": []})
                d["stamps"].append(stamp)
                d["gt"].append(g.T_cam_obj)
                d["est"].append(Tm if Tm is not None else np.full((4, 4), np.nan))
                d["cam"].append(cams.get(stamp, np.full((4, 4), np.nan)))
        for key, d in inst.items():
            cam = np.asarray(d["cam"])
            data.series[src].append(Series(d["name"], np.asarray(d["stamps"]), np.asarray(d["gt"]), np.asarray(d["est"]),
                                           None if np.isnan(cam).all() else cam, cat.by_name(d["name"])))
    return data


def evaluate(gt_path: str, result_path: str, symmetry: str = "posecnn", keyframes=None, smooth: bool = True) -> dict:
    return report(collect(gt_path, result_path, symmetry, keyframes, smooth))


# --- numbers ---------------------------------------------------------------------------------

def _distances(data: EvalData, s: Series):
    from csa6d.metrics import add, adds
    pts = data.object(s).points
    sym = s.name in data.symmetric
    d_add, d_adds = [], []
    for Te, Tg in zip(s.T_est, s.T_gt):
        est = None if np.isnan(Te).any() else Te
        d_add.append(add(est, Tg, pts))
        d_adds.append(adds(est, Tg, pts))
    d_add, d_adds = np.asarray(d_add), np.asarray(d_adds)
    return d_add, d_adds, (d_adds if sym else d_add)


def _sym_transforms(data: EvalData, s: Series) -> Optional[np.ndarray]:
    sym = data.object(s).symmetry
    if not sym.symmetric:
        return None
    Ts = symmetry_transforms(sym, n_continuous=360)
    return Ts[1:] if len(Ts) > 1 else None


def _stability(data: EvalData, group: list[Series]) -> dict:
    from tracking.stability import (acceleration_error, compose, lag_frames, offset_free_errors,
                                    relative_pose_errors, stationarity_spread, summarize)
    rot, tr, rot0, tr0, acc, lags, spread_t, spread_r = [], [], [], [], [], [], [], []
    for s in group:
        syms = _sym_transforms(data, s)
        r, t = relative_pose_errors(s.T_est, s.T_gt, syms)
        rot.append(r)
        tr.append(t * 1000.0)
        r, t = offset_free_errors(s.T_est, s.T_gt, syms)
        rot0.append(r)
        tr0.append(t * 1000.0)
        pts = data.object(s).points
        try:
            a = acceleration_error(s.T_est, s.T_gt, pts[::10])  # m/frame^2
            acc.append(np.atleast_1d(np.asarray(getattr(a, "values", a), float)))
        except Exception:
            pass
        lag = lag_frames(s.T_est, s.T_gt)
        if math.isfinite(lag):
            lags.append(lag)
        if s.T_world_cam is not None:
            sp = stationarity_spread(compose(s.T_world_cam, s.T_est), syms)
            if sp.n:
                spread_t.append(sp.trans_rms_mm)
                spread_r.append(sp.rot_rms_deg)
    R = summarize(np.concatenate(rot) if rot else np.zeros(0))
    Tt = summarize(np.concatenate(tr) if tr else np.zeros(0))
    A = summarize(np.concatenate(acc) * 1000.0 if acc else np.zeros(0))
    R0 = summarize(np.concatenate(rot0) if rot0 else np.zeros(0))
    T0 = summarize(np.concatenate(tr0) if tr0 else np.zeros(0))
    return {"jitter_t_rms_mm": Tt.rms, "jitter_t_median_mm": Tt.median, "jitter_t_p95_mm": Tt.p95,
            "jitter_t_offset_free_rms_mm": T0.rms, "jitter_r_offset_free_rms_deg": R0.rms,
            "jitter_r_rms_deg": R.rms, "jitter_r_median_deg": R.median, "jitter_r_p95_deg": R.p95,
            "accel_err_rms_mm": A.rms, "lag_frames": float(np.mean(lags)) if lags else float("nan"),
            "world_spread_mm": float(np.mean(spread_t)) if spread_t else float("nan"),
            "world_spread_deg": float(np.mean(spread_r)) if spread_r else float("nan")}


def _accuracy(data: EvalData, group: list[Series]) -> dict:
    from csa6d.metrics import share_below, vocap_auc
    add_, adds_, adds_or = [], [], []
    for s in group:
        a, b, c = _distances(data, s)
        add_.append(a)
        adds_.append(b)
        adds_or.append(c)
    a, b, c = (np.concatenate(x) if x else np.zeros(0) for x in (add_, adds_, adds_or))
    return {"adds_auc": vocap_auc(b), "add_or_adds_auc": vocap_auc(c), "add_auc": vocap_auc(a),
            "below_2cm": share_below(b, 0.02), "missed": int(np.isinf(b).sum()), "instances": int(b.size),
            "_adds": b, "_add_or_adds": c}


def report(data: EvalData) -> dict:
    """Numbers for "all" and each object name, under each source (JSON_KEYS and more)."""
    out: dict = {}
    names = sorted({s.name for s in data.series["estimates"]} | set(data.false["estimates"]))
    for key in ["all"] + names:
        out[key] = {}
        for src in SOURCES:
            group = [s for s in data.series[src] if key == "all" or s.name == key]
            rep = sum(v for k, v in data.reported[src].items() if key in ("all", k))
            false = sum(v for k, v in data.false[src].items() if key in ("all", k))
            det = {"reported": rep, "false": false, "precision": 100.0 * (rep - false) / rep if rep else float("nan")}
            if not group:
                if rep:
                    out[key][src] = {**det, "missed": 0, "instances": 0, "recall": float("nan")}
                continue
            acc = _accuracy(data, group)
            curves = {k: acc.pop(k) for k in ("_adds", "_add_or_adds")}
            acc["recall"] = 100.0 * (acc["instances"] - acc["missed"]) / acc["instances"] if acc["instances"] else \
                float("nan")
            out[key][src] = {**acc, **det, **_stability(data, group)}
            if key == "all":
                out.setdefault("_curves", {})[src] = curves
    out["_symmetric"] = sorted(data.symmetric)
    return out


def _f(v, nd=1) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def format_report(r: dict) -> str:
    """Markdown tables: accuracy in the layout of the paper's Table 1, then temporal stability."""
    srcs = [s for s in SOURCES if s in r.get("all", {})]
    lines = ["### Per-frame accuracy (YCB-Video AUC, 0.1 m)", ""]
    head = "| object | " + " | ".join(f"{s} ADD-S | {s} ADD(S) | {s} <2cm" for s in srcs[:2]) + \
        " | missed (" + " / ".join(srcs[:2]) + ") | false (" + " / ".join(srcs[:2]) + ") |"
    lines += [head, "|" + "---|" * (3 + 3 * len(srcs[:2]))]
    names = [k for k in r if not k.startswith("_") and k != "all"] + ["all"]
    for n in names:
        cells = []
        for s in srcs[:2]:
            m = r[n].get(s, {})
            cells += [_f(m.get("adds_auc")), _f(m.get("add_or_adds_auc")), _f(m.get("below_2cm"))]
        miss = " / ".join(str(r[n].get(s, {}).get("missed", 0)) + " of " + str(r[n].get(s, {}).get("instances", 0))
                          for s in srcs[:2])
        false = " / ".join(str(r[n].get(s, {}).get("false", 0)) + " of " + str(r[n].get(s, {}).get("reported", 0))
                           for s in srcs[:2])
        lines.append(f"| {'**All**' if n == 'all' else n} | " + " | ".join(cells) + f" | {miss} | {false} |")
    lines += ["", "### Temporal stability (all instances)", "",
              "| trajectory | jitter t RMS / median / p95 (mm) | jitter R RMS / median / p95 (deg) | accel err RMS (mm/frame²) | lag (frames) | world spread (mm / deg) |",
              "|---|---|---|---|---|---|"]
    for s in srcs:
        m = r["all"][s]
        lines.append(f"| {s} | {_f(m['jitter_t_rms_mm'], 2)} / {_f(m['jitter_t_median_mm'], 2)} / {_f(m['jitter_t_p95_mm'], 2)} "
                     f"| {_f(m['jitter_r_rms_deg'], 2)} / {_f(m['jitter_r_median_deg'], 2)} / {_f(m['jitter_r_p95_deg'], 2)} "
                     f"| {_f(m['accel_err_rms_mm'], 2)} | {_f(m['lag_frames'], 2)} "
                     f"| {_f(m['world_spread_mm'], 2)} / {_f(m['world_spread_deg'], 2)} |")
    lines += ["", "Jitter with each object's constant offset taken out (RMS, mm / deg; a steady pose turned by a "
              "constant angle has an RPE of about that angle x the camera's motion): " + ", ".join(
                  f"{s} {_f(r['all'][s].get('jitter_t_offset_free_rms_mm'), 2)} / "
                  f"{_f(r['all'][s].get('jitter_r_offset_free_rms_deg'), 2)}" for s in srcs)]
    lines += ["", "missed: ground-truth instances without a result of their class; false: results no ground-truth "
              "instance takes (a class not in the frame, or more of it than the frame holds), of all reported",
              "", f"ADD(S) symmetric objects: {', '.join(r.get('_symmetric', [])) or 'none'}"]
    return "\n".join(lines)


def json_report(r: dict) -> dict:
    """The --json form: only finite numbers (NaN becomes null), no raw curves."""
    def clean(v):
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if not k.startswith("_")}
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, (np.floating, np.integer)):
            return clean(v.item())
        return v
    out = clean(r)
    out["symmetric"] = r.get("_symmetric", [])
    return out
