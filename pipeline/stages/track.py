"""Track stage: Kalman filters across frames (tracking.Tracker) in a world frame.

The world frame comes from the recorded camera pose (``ego_motion = ground_truth``), from
kiss-icp depth odometry on background pixels (``odometry``; world = first camera frame), or
is the camera frame itself (``none``); ``auto`` takes the recorded pose when the frame has
one, else odometry. Output: ``meta["tracks"]`` = [{track_id, name, status, T (T_cam_obj),
T_world (T_world_obj), cov (6x6, ROS order x y z rx ry rz), confidence}] and
``meta["T_world_cam"]``; each estimate gets the ``track_id`` it updated.
"""
from __future__ import annotations

import json
import logging
import time

import numpy as np

from recordings.catalogue import Catalogue

from ..config import PipelineConfig
from ..wire import Packet

__all__ = ["TrackStage", "ros_covariance", "pose_messages"]

log = logging.getLogger(__name__)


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
    from recordings.transforms import matrix_to_quat_wxyz
    out = []
    sec, nsec = divmod(int(p.stamp_ns), 1_000_000_000)
    for t in p.meta.get("tracks", []):
        T = np.asarray(t["T"], float).reshape(4, 4)
        w, x, y, z = matrix_to_quat_wxyz(T[:3, :3])
        msg = {"run": run_id, "object": t["name"], "track_id": t["track_id"], "status": t["status"],
               "confidence": t.get("confidence", 0.0), "seq": p.seq,
               "header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": p.frame_id},
               "pose": {"position": {"x": T[0, 3], "y": T[1, 3], "z": T[2, 3]},
                        "orientation": {"x": x, "y": y, "z": z, "w": w}},
               "covariance": t.get("cov"), "T_world_obj": t.get("T_world")}
        out.append((t["name"], json.loads(json.dumps(msg, default=float))))
    return out


class TrackStage:
    name = "track"

    def __init__(self, cfg: PipelineConfig, catalogue: Catalogue | None):
        from tracking.config import FilterConfig, OdometryConfig, TrackerConfig
        from tracking.tracker import Tracker
        self.cfg = cfg.track
        syms = {}
        if catalogue is not None:
            syms = {o.name: o.symmetry.to_json() for o in catalogue}
        self.tracker = Tracker(TrackerConfig.from_dict(self.cfg.tracker, "track.tracker"),
                               FilterConfig.from_dict(self.cfg.filter, "track.filter"), symmetries=syms)
        self._odo_cfg = OdometryConfig.from_dict(self.cfg.odometry, "track.odometry")
        self.odometry = None
        self._warned = False
        self.last_seq = -1
        self.copy_input = cfg.sink.copy_input

    def _camera_pose(self, p: Packet):
        mode = self.cfg.ego_motion
        gt_T = p.meta.get("gt", {}).get("T_world_cam")
        if mode in ("ground_truth", "auto") and gt_T is not None:
            return np.asarray(gt_T, float).reshape(4, 4)
        if mode == "ground_truth" and not self._warned:
            log.warning("track: ego_motion = ground_truth but frame %d has no recorded camera pose; "
                        "filtering in the camera frame", p.seq)
            self._warned = True
        if mode in ("odometry", "auto"):
            if self.odometry is None:
                from tracking.odometry import CameraOdometry
                self.odometry = CameraOdometry(self._odo_cfg)
            K = np.asarray(p.meta["K"], float).reshape(3, 3)
            exclude = np.asarray(p.arrays["mask"]) > 0 if "mask" in p.arrays else None
            return self.odometry.update(np.asarray(p.arrays["depth"], np.float32), K, exclude)
        return None

    def step(self, p: Packet) -> list[Packet]:
        if p.seq <= self.last_seq and not p.is_eos:
            return []          # a frame sent again after a stage restart: already filtered
        if p.is_eos:
            return [p]
        self.last_seq = p.seq
        t0 = time.perf_counter()
        from tracking.tracker import Detection
        ests = p.meta.get("estimates", [])
        if not self.cfg.enabled:
            p.meta["tracks"] = []
            return [p]
        T_world_cam = self._camera_pose(p)
        dets = [Detection(e["name"], T_cam_obj=np.asarray(e["T"], float).reshape(4, 4),
                          confidence=max(float(e.get("confidence", 1.0)), 1e-6), stamp_ns=p.stamp_ns) for e in ests]
        states = self.tracker.step(dets, p.stamp_ns, T_world_cam)
        for e, m in zip(ests, self.tracker.last_matches):
            if m is not None:
                e["track_id"] = int(m[0])
                e["match"] = str(getattr(m[1], "value", m[1]))
        tracks = []
        for s in states:
            T_cam = s.T_cam_obj if s.T_cam_obj is not None else s.T_world_obj
            tracks.append({"track_id": int(s.track_id), "name": s.name, "status": str(s.status.value),
                           "T": [float(v) for v in np.asarray(T_cam).ravel()],
                           "T_world": [float(v) for v in s.T_world_obj.ravel()],
                           "cov": ros_covariance(s.covariance),
                           "confidence": float(s.confidence) if np.isfinite(s.confidence) else 0.0,
                           "updated": bool(s.updated)})
        p.meta["tracks"] = tracks
        p.arrays.pop("mask", None)
        if not self.copy_input:
            p.arrays.pop("depth", None)
        p.meta["T_world_cam"] = None if T_world_cam is None else [float(v) for v in T_world_cam.ravel()]
        p.meta.setdefault("stage_ms", {})["track"] = (time.perf_counter() - t0) * 1e3
        return [p]

    def close(self) -> None:
        pass
