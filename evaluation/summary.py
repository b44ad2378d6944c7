"""The evaluation's typed samples (:class:`EvalData`: per object instance and source, ground truth
and result per frame) and their numbers (:func:`report`): ADD-S / ADD(S) AUC, <2 cm, missed and
false objects, recall and precision, jitter, lag, acceleration error, world-frame spread.

Definitions (../shared/docs/field-notes.md): ADD, ADD-S, ADD(S) with the chosen symmetric
convention, the YCB-Video toolbox AUC (VOCap, 0.1 m; the "all" row pools every instance into
one curve), share of ADD-S below 2 cm; jitter = relative pose error with delta 1 against
ground truth (symmetry-minimal), acceleration error of posed model points, lag by
cross-correlation, world-frame stationarity spread of T_world_cam T_cam_obj.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from recordings.catalogue import Catalogue, ObjectInfo, symmetry_transforms
from recordings.ycbv import CLASS_NAMES, SYMMETRY_CONVENTIONS

from .metrics import add, adds, share_below, vocap_auc
from .stability import (acceleration_error, compose, lag_frames, offset_free_errors, relative_pose_errors,
                        stationarity_spread, summarize)

__all__ = ["SOURCES", "JSON_KEYS", "Series", "EvalData", "symmetric_names", "sym_transforms", "report"]

SOURCES = ("estimates", "tracks", "smoothed")
JSON_KEYS = ("adds_auc", "add_or_adds_auc", "add_auc", "below_2cm", "jitter_t_rms_mm", "jitter_r_rms_deg",
             "jitter_t_offset_free_rms_mm", "jitter_r_offset_free_rms_deg", "lag_frames", "missed", "false",
             "reported", "recall", "precision")


def symmetric_names(catalogue: Catalogue, convention: str) -> set[str]:
    """Objects that count as symmetric for ADD(S): YCB-Video names follow the PoseCNN or BOP
    list; other objects follow their catalogue symmetry."""
    if convention not in ("posecnn", "bop"):
        raise ValueError(f"--symmetry {convention!r}: expected posecnn or bop")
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


def _distances(data: EvalData, s: Series):
    pts = data.object(s).points
    sym = s.name in data.symmetric
    d_add, d_adds = [], []
    for Te, Tg in zip(s.T_est, s.T_gt):
        est = None if np.isnan(Te).any() else Te
        d_add.append(add(est, Tg, pts))
        d_adds.append(adds(est, Tg, pts))
    d_add, d_adds = np.asarray(d_add), np.asarray(d_adds)
    return d_add, d_adds, (d_adds if sym else d_add)


def sym_transforms(data: EvalData, s: Series) -> Optional[np.ndarray]:
    sym = data.object(s).symmetry
    if not sym.symmetric:
        return None
    Ts = symmetry_transforms(sym, n_continuous=360)
    return Ts[1:] if len(Ts) > 1 else None


def _stability(data: EvalData, group: list[Series]) -> dict:
    rot, tr, rot0, tr0, acc, lags, spread_t, spread_r = [], [], [], [], [], [], [], []
    for s in group:
        syms = sym_transforms(data, s)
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
