"""Track stage: Kalman filters across frames (tracking.Tracker) in a world frame.

The world frame comes from the recorded camera pose (``ego_motion = ground_truth``), from
kiss-icp depth odometry on background pixels (``odometry``; world = first camera frame), or
is the camera frame itself (``none``); ``auto`` takes the recorded pose when the frame has
one, else odometry. Output: ``meta["tracks"]`` = [{track_id, name, status, T (T_cam_obj),
T_world (T_world_obj), cov (6x6, ROS order x y z rx ry rz), confidence}] and
``meta["T_world_cam"]``; each estimate gets the ``track_id`` it updated.

Track start (``track.backfill``, offline runs): a track is confirmed after ``n_init`` hits;
the stage holds the last ``n_init - 1`` frames back (at most ``source.max_in_flight - 1``), and when a tentative track confirms, its
tentative states in those frames become part of it (``"backfilled": true``), so a track's
first frames are not lost; frames leave in order, tracks that never confirm leave nothing.
``track.smooth_backfill`` (default): those frames get the RTS-smoothed poses over the hits that
confirmed the track (the filter's records of its current segment; ``"smoothed": true``) instead
of the causal tentative ones, which at a track's first frame are its first measurement alone. A
track re-seeded by a superseding estimate (``tracking.Tracker``) takes its new pose in the held
frames as well (``"revised": true``): the twin it turned away from was wrong there too.
Live runs cannot wait: there a first detection with confidence, or depth fit (the verification's
score), of at least ``track.live_confirm_confidence`` confirms its track at once.

Fixed-lag smoothing (``track.smooth_lag``, offline runs, default 5 frames): the stage holds that
many frames back (with the backfill, the larger of the two, at most ``source.max_in_flight - 1``)
and a frame that leaves gets each track's RTS-smoothed pose and covariance over the filter's
records from that frame to the newest (``"smoothed": true``): the pose a smoother gives with
the measurements of the next frames, which takes the causal filter's lag out of moving objects'
tracks. The feedback of refine mode stays the causal prediction, sent as each frame is filtered.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from collections import deque

import numpy as np

from recordings.catalogue import Catalogue

from ..config import PipelineConfig
from ..wire import Packet

__all__ = ["TrackStage", "camera_source", "held_frames", "ros_covariance", "pose_messages", "track_symmetries"]

log = logging.getLogger(__name__)


def camera_source(ego_motion: str, has_recorded_pose: bool):
    """Where the track stage takes a frame's camera pose from: "recorded" (the recording's
    camera pose), "odometry" (estimated from the frame's depth and masks) or None (the camera
    frame is the world frame), for ``track.ego_motion`` and whether the frame has a recorded pose."""
    if ego_motion in ("ground_truth", "auto") and has_recorded_pose:
        return "recorded"
    return "odometry" if ego_motion in ("odometry", "auto") else None


def ros_covariance(cov_rot_trans: np.ndarray) -> list[float]:
    """6x6 covariance ordered [rot, trans] -> ROS order [trans, rot], flattened row-major."""
    P = np.asarray(cov_rot_trans, float)
    idx = [3, 4, 5, 0, 1, 2]
    return [float(v) for v in P[np.ix_(idx, idx)].ravel()]


def pose_messages(p: Packet, run_id: str) -> list[tuple[str, dict]]:
    """Live pose messages of a tracked packet: (object name, JSON-able dict) per track.

    The dict mirrors geometry_msgs/PoseWithCovarianceStamped (quaternion x, y, z, w; metres;
    camera frame = header.frame_id) plus track_id, status, confidence and the world pose.
    """
    from geometry.transforms import matrix_to_quat_wxyz
    out = []
    sec, nsec = divmod(int(p.stamp_ns), 1_000_000_000)
    for t in p.meta.get("tracks", []):
        T = t["T"]                       # 16 floats, row-major
        w, x, y, z = (float(v) for v in matrix_to_quat_wxyz(np.asarray(T, float).reshape(4, 4)[:3, :3]))
        cov, T_world = t.get("cov"), t.get("T_world")
        msg = {"run": run_id, "object": t["name"], "track_id": int(t["track_id"]), "status": str(t["status"]),
               "confidence": float(t.get("confidence", 0.0)), "seq": int(p.seq),
               "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": p.frame_id},
               "pose": {"position": {"x": float(T[3]), "y": float(T[7]), "z": float(T[11])},
                        "orientation": {"x": x, "y": y, "z": z, "w": w}},
               "covariance": None if cov is None else [float(v) for v in cov],
               "T_world_obj": None if T_world is None else [float(v) for v in T_world]}
        out.append((t["name"], msg))
    return out


def track_symmetries(catalogue: Catalogue, near_symmetry_m: float):
    """Per object name, the symmetries its track's association uses: the declared ones plus the
    principal-axis turns moving the model points less than ``near_symmetry_m`` (metres) --
    an object declared symmetric (ADD-S) gets those within the whole tolerance, others within
    3 % of their diameter too (the foam brick's best flip moves its points 5 mm: 3 % is 3 mm).
    A :class:`tracking.symmetry.SymmetryTable`: each object's are found when first asked for."""
    from tracking.symmetry import SymmetryTable, with_near_symmetries
    tol = near_symmetry_m
    objects = {o.name: o for o in catalogue}

    def make(name: str):
        o = objects[name]
        if tol > 0 and o.points is not None and len(o.points) >= 10:
            return with_near_symmetries(o.symmetry.to_json(), o.points,
                                        tol if o.symmetry.symmetric else min(tol, 0.03 * o.diameter))
        return o.symmetry.to_json()
    return SymmetryTable(objects, make)


def _entry(s) -> dict:
    """The wire form of one tracking.TrackState."""
    T_cam = s.T_cam_obj if s.T_cam_obj is not None else s.T_world_obj
    return {"track_id": int(s.track_id), "name": s.name, "status": str(s.status.value),
            "T": [float(v) for v in np.asarray(T_cam).ravel()],
            "T_world": [float(v) for v in s.T_world_obj.ravel()],
            "cov": ros_covariance(s.covariance),
            "confidence": float(s.confidence) if np.isfinite(s.confidence) else 0.0,
            "updated": bool(s.updated)}


def held_frames(n_init: int, backfill: bool, smooth_lag: int, max_in_flight: int, offline: bool) -> tuple[int, int, int]:
    """(frames the track stage holds back, the fixed lag it smooths with, the frames it would
    hold if ``max_in_flight`` allowed): offline the larger of the backfill's ``n_init - 1`` and
    ``smooth_lag``, leaving the sink one credit; live nothing."""
    want = max(n_init - 1 if backfill else 0, smooth_lag) if offline else 0
    hold = min(want, max_in_flight - 1)
    return hold, min(smooth_lag, hold) if offline else 0, want


def _segment_index(history: list, stamp_ns: int):
    """Index of the record at ``stamp_ns`` in the filter's current segment (none of the records
    after it starts a new one), searched from the newest; None when there is none."""
    for i in range(len(history) - 1, -1, -1):
        if history[i].stamp_ns == stamp_ns:
            return i
        if history[i].F is None:                 # the segment starts after that stamp
            return None
    return None


def _move_to(entry: dict, T_world: list, T_world_cam, why: str = "revised") -> None:
    """Give a track entry the world pose ``T_world`` (16 floats), seen from its frame's camera
    (``T_world_cam``, 16 floats, None: world = camera); ``entry[why] = True``."""
    Tw = np.asarray(T_world, float).reshape(4, 4)
    Tc = Tw if T_world_cam is None else np.linalg.solve(np.asarray(T_world_cam, float).reshape(4, 4), Tw)
    entry["T_world"] = [float(v) for v in Tw.ravel()]
    entry["T"] = [float(v) for v in Tc.ravel()]
    entry[why] = True


class TrackStage:
    name = "track"

    def __init__(self, cfg: PipelineConfig, catalogue: Catalogue | None, realtime: bool = False,
                 restarted: bool = False):
        from tracking.tracker import Tracker
        self.cfg = cfg.track
        syms = track_symmetries(catalogue, self.cfg.near_symmetry_m) if catalogue is not None else {}
        tcfg = self.cfg.tracker
        offline = not realtime and self.cfg.enabled
        hold, self.lag, want = held_frames(tcfg.n_init, self.cfg.backfill, self.cfg.smooth_lag,
                                           cfg.source.max_in_flight, offline)   # held frames take credits
        self._backfill = bool(hold) and offline and self.cfg.backfill    # tentative states held for backfilling
        smooth = bool(hold) and ((self.cfg.smooth_backfill and self.cfg.backfill) or self.lag > 0)
        own_history = tcfg.keep_history is None
        if own_history:        # records: only what the start smoothing needs (flat memory on long runs)
            tcfg = dataclasses.replace(tcfg, keep_history=smooth, max_history=max(2, hold + 1))
        self.smooth_start = smooth and tcfg.keep_history and not self.lag   # with the lag, frames are smoothed as they leave
        self._forget = own_history and smooth
        if realtime and self.cfg.live_confirm_confidence > 0 and not tcfg.confirm_confidence:
            tcfg = dataclasses.replace(tcfg, confirm_confidence=self.cfg.live_confirm_confidence)
        self.tracker = Tracker(tcfg, self.cfg.filter, symmetries=syms,
                               diameters={o.name: float(o.diameter) for o in catalogue} if catalogue is not None else None)
        self.realtime = realtime
        # offline track start: frames held back, each with the tentative track entries of that frame
        self.hold = hold
        if hold < want:
            log.warning("track: the stage holds %d frame(s), not %d (track.backfill: n_init - 1, track.smooth_lag): "
                        "source.max_in_flight = %d limits it", hold, want, cfg.source.max_in_flight)
        self._pending: deque = deque()
        self.backfilled = 0
        self.lag_smoothed = 0       # track entries given their fixed-lag smoothed pose (track.smooth_lag)
        self.rejected = 0           # estimates the filters refused (NaN, not rigid, bad confidence)
        self._announce_reset = restarted   # a restarted stage starts new tracks: the first frame out says so
        self._odo_cfg = self.cfg.odometry
        self.odometry = None
        self._warned = False
        self.last_seq = -1
        self.copy_input = cfg.sink.copy_input
        self.refine_mode = cfg.refine_tracking
        self.feedback = None        # refine mode: the predicted poses for the next frame, see feedback_message
        self._last_stamp = None

    def _camera_pose(self, p: Packet):
        mode = self.cfg.ego_motion
        gt_T = p.meta.get("gt", {}).get("T_world_cam")
        source = camera_source(mode, gt_T is not None)
        if source == "recorded":
            return np.asarray(gt_T, float).reshape(4, 4)
        if mode == "ground_truth" and not self._warned:
            log.warning("track: ego_motion = ground_truth but frame %d has no recorded camera pose; "
                        "filtering in the camera frame", p.seq)
            self._warned = True
        if source == "odometry":
            if self.odometry is None:
                from tracking.odometry import CameraOdometry
                self.odometry = CameraOdometry(self._odo_cfg)
            K = np.asarray(p.meta["K"], float).reshape(3, 3)
            exclude = np.asarray(p.arrays["mask"]) > 0 if "mask" in p.arrays else None
            return self.odometry.update(np.asarray(p.arrays["depth"], np.float32), K, exclude)
        return None

    def step(self, p: Packet) -> list[Packet]:
        out = self._step(p)
        if self._announce_reset:
            for q in out:
                if not q.is_eos:
                    q.meta["track_reset"] = True
                    self._announce_reset = False
                    break
        return out

    def _step(self, p: Packet) -> list[Packet]:
        if p.seq <= self.last_seq and not p.is_eos:
            return []          # a frame sent again after a stage restart: already filtered
        if p.is_eos:
            out = [self._smoothed_late(q) for q, _ in self._pending]
            self._pending.clear()
            return out + [p]
        self.last_seq = p.seq
        t0 = time.perf_counter()
        from tracking.errors import DetectionError
        from tracking.tracker import Detection, MatchKind
        ests = p.meta.get("estimates", [])
        if not self.cfg.enabled:
            p.meta["tracks"] = []
            return [p]
        T_world_cam = self._camera_pose(p)
        dets, used = [], []
        for e in ests:
            try:
                cov = None
                if e.get("cov") is not None:          # ROS order [x y z rx ry rz] -> the filter's [rot, trans]
                    idx = [3, 4, 5, 0, 1, 2]
                    cov = np.asarray(e["cov"], float).reshape(6, 6)[np.ix_(idx, idx)]
                dets.append(Detection(e["name"], T_cam_obj=np.asarray(e["T"], float).reshape(4, 4),
                                      confidence=max(float(e.get("confidence", 1.0)), 1e-6), stamp_ns=p.stamp_ns,
                                      covariance=cov, supersedes=bool(e.get("verify", {}).get("supersedes")),
                                      confirms=self._vouched(e)))
                used.append(e)
            except (DetectionError, ValueError, TypeError) as err:     # NaN, not a rotation, bad confidence
                self.rejected += 1
                e["rejected"] = str(err)
                if self.rejected <= 5:
                    log.warning("track: frame %d: estimate of %s rejected (%s); the tracks go on%s", p.seq,
                                e.get("name"), err, " (further ones are counted)" if self.rejected == 5 else "")
        self.tracker.step(dets, p.stamp_ns, T_world_cam)
        if self._forget:
            self.tracker.forget_finished()
        if self.refine_mode:
            self.feedback = self._feedback(p, T_world_cam)
        for e, m in zip(used, self.tracker.last_matches):
            if m is not None:
                e["track_id"] = int(m[0])
                e["match"] = str(getattr(m[1], "value", m[1]))
        tracks, tentative = [], {}
        for s in self.tracker.states(T_world_cam, include_tentative=self._backfill or None):
            entry = _entry(s)
            if s.status.value == "tentative" and self._backfill and not self.tracker.config.report_tentative:
                tentative[int(s.track_id)] = entry
            else:
                tracks.append(entry)
        p.meta["tracks"] = tracks
        p.arrays.pop("mask", None)
        if not self.copy_input:
            p.arrays.pop("depth", None)
        p.meta["T_world_cam"] = None if T_world_cam is None else [float(v) for v in T_world_cam.ravel()]
        p.meta.setdefault("stage_ms", {})["track"] = (time.perf_counter() - t0) * 1e3
        if not self.hold:
            return [p]
        reseeded = {int(m[0]) for m in self.tracker.last_matches if m is not None and m[1] == MatchKind.RESEEDED}
        return self._release(p, tentative, {t["track_id"] for t in tracks}, reseeded)

    def _vouched(self, e: dict) -> bool:
        """Live: an estimate whose depth fit (the verification's or refinement's score, 0-1)
        is at least ``track.live_confirm_confidence`` confirms its new track at once (the
        network's own confidences are of another scale: a few hundredths for the demo and YCB
        models, so they alone would never confirm one)."""
        if not self.realtime or self.cfg.live_confirm_confidence <= 0:
            return False
        fit = (e.get("verify") or e.get("refined") or {}).get("score")
        return fit is not None and float(fit) >= self.cfg.live_confirm_confidence

    def _feedback(self, p: Packet, T_world_cam) -> dict:
        """Refine mode: each confirmed track's pose predicted one frame interval ahead (the last
        interval; 1/30 s at the start), camera frame of this frame. JSON-able: {"seq": this
        frame's seq, "poses": [{"track_id", "name", "T": 16 floats T_cam_obj}]}, and with estimate
        replicas sharing the objects "poor_fit": the objects they dropped as poor fits in it."""
        dt = (p.stamp_ns - self._last_stamp) * 1e-9 if self._last_stamp is not None else 1.0 / 30.0
        self._last_stamp = p.stamp_ns
        fb = {"seq": int(p.seq), "poses": [{"track_id": int(i), "name": n, "T": [float(v) for v in T.ravel()]}
                                           for i, n, T in self.tracker.predictions(dt, T_world_cam)]}
        if "poor_fit" in p.meta:
            fb["poor_fit"] = list(p.meta["poor_fit"])
        return fb

    def _release(self, p: Packet, tentative: dict, live_ids: set, reseeded: set = frozenset()) -> list[Packet]:
        """Backfill held frames with the tentative states of tracks confirmed now; a track
        re-seeded now takes its new world pose in the held frames too (the pose it turned away
        from was wrong there as well); let out the frames older than ``hold``."""
        if reseeded:
            now = {e["track_id"]: e for e in list(p.meta["tracks"]) + list(tentative.values()) if e["track_id"] in reseeded}
            for q, tent in self._pending:
                for e in list(q.meta["tracks"]) + list(tent.values()):
                    if e["track_id"] in now:
                        _move_to(e, now[e["track_id"]]["T_world"], q.meta.get("T_world_cam"))
        from tracking.pose_filter import smooth_track
        smoothed: dict[int, dict] = {}
        limit = self.tracker.config.max_per_class
        for q, tent in self._pending:
            for tid in [t for t in tent if t in live_ids]:
                e = tent.pop(tid)
                if limit and sum(t["name"] == e["name"] for t in q.meta["tracks"]) >= limit:
                    continue        # that frame has its class's tracks already (one deleted now for this one)
                e["status"], e["backfilled"] = "confirmed", True
                if self.smooth_start:
                    if tid not in smoothed:      # over the filter's current segment (not before a re-seed)
                        hist = self.tracker.history(tid)
                        start = max(i for i, r in enumerate(hist) if r.F is None or i == 0)
                        sm = smooth_track(hist[start:])
                        smoothed[tid] = dict(zip(sm.stamps_ns.tolist(), sm.T_world_obj))
                    Tw = smoothed[tid].get(int(q.stamp_ns))
                    if Tw is not None:
                        _move_to(e, Tw.ravel().tolist(), q.meta.get("T_world_cam"), "smoothed")
                q.meta["tracks"].append(e)
                q.meta["tracks"].sort(key=lambda t: t["track_id"])
                self.backfilled += 1
        self._pending.append((p, tentative))
        out = []
        while len(self._pending) > self.hold:
            out.append(self._smoothed_late(self._pending.popleft()[0]))
        return out

    def _smoothed_late(self, q: Packet) -> Packet:
        """Fixed-lag smoothing (``track.smooth_lag``): give each track entry of a frame that
        leaves the stage the RTS-smoothed pose and covariance over its filter's records from
        that frame to now (exact: the backward pass needs nothing before the frame), when that
        frame lies in the filter's current segment; an entry from before a re-seed keeps its
        revised pose, one whose track's records are gone keeps the causal one."""
        if not self.lag:
            return q
        from tracking.pose_filter import smooth_track
        for e in q.meta.get("tracks", []):
            try:
                hist = self.tracker.history(int(e["track_id"]))
            except KeyError:
                continue
            i = _segment_index(hist, int(q.stamp_ns))
            if i is None or i == len(hist) - 1:             # not in the current segment, or nothing after it
                continue
            sm = smooth_track(hist[i:])
            _move_to(e, sm.T_world_obj[0].ravel().tolist(), q.meta.get("T_world_cam"), "smoothed")
            e["cov"] = ros_covariance(sm.covariance[0])
            self.lag_smoothed += 1
        return q

    def close(self) -> None:
        pass
