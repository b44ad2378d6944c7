"""``csa6d eval``'s loading: pipeline results and ground truth read from MCAP into the evaluation's
samples (:mod:`evaluation.summary`), per-frame accuracy and temporal stability.

``evaluate(gt_path, result_path)`` matches ``/csa6d/estimates`` and ``/csa6d/tracks`` of a result
to ``/ground_truth/objects`` by stamp and class (several instances of a class: Hungarian on
translation distance; an instance with no estimate counts as a miss with infinite error) and
re-runs the tracker's offline RTS smoother over the estimates for a third, "smoothed" trajectory.

The metrics' definitions: :mod:`evaluation.summary`.
"""
from __future__ import annotations

import json
import logging
from typing import Optional

import numpy as np

from evaluation.association import false_detections, match_by_class
from evaluation.summary import EvalData, Series, report, symmetric_names
from recordings import topics as T
from recordings.catalogue import Catalogue
from recordings.errors import RecordingError
from recordings.mcap_io import Decoders, iter_raw, scan_file
from recordings.reader import message_stamp_ns
from recordings.results import read_detections, read_metadata
from recordings.ros2_msgs import pose_to_T

from .errors import PipelineError

__all__ = ["evaluate", "collect"]

log = logging.getLogger(__name__)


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
    syms = track_symmetries(catalogue, tol)          # made per object as its tracks need them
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
    try:
        symmetric = symmetric_names(cat, symmetry)
    except ValueError as e:
        raise PipelineError(str(e)) from None
    data = EvalData(cat, symmetric)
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
            matched = match_by_class(gts, dets)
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
