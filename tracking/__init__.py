"""Tracking: Kalman filtering of 6D poses across frames, camera ego-motion, ICP refinement,
stability metrics.

Standalone numpy / scipy / filterpy / kiss-icp (no torch, zenoh, or the ``recordings`` /
``csa6d`` / ``pipeline`` packages). kiss-icp is imported only when odometry or refinement is used.

* :mod:`tracking.lie` — SO(3)/SE(3) exp, log, Jacobians.
* :mod:`tracking.pose_filter` — error-state constant-velocity filter on SE(3), RTS smoother.
* :mod:`tracking.tracker` — multi-object tracker with an explicit track life cycle.
* :mod:`tracking.symmetry` — object symmetries as plain data.
* :mod:`tracking.odometry` — camera ego-motion (kiss-icp depth odometry or given poses).
* :mod:`tracking.refine` — ICP refinement against visible model points.
* :mod:`tracking.stability` — jitter, acceleration, high-frequency, lag, stationarity metrics.
* :mod:`tracking.config`, :mod:`tracking.errors` — frozen configs, exception root ``TrackingError``.
"""
from .config import (EgoMotionSource, FilterConfig, NoiseModel, OdometryConfig, RefineConfig, TrackerConfig,
                     TrackingConfig)
from .errors import TrackingError
from .pose_filter import FilterRecord, PoseFilter, SmoothedTrack, smooth_track
from .symmetry import ObjectSymmetry
from .tracker import Detection, MatchKind, Tracker, TrackState, TrackStatus

__all__ = ["EgoMotionSource", "FilterConfig", "NoiseModel", "OdometryConfig", "RefineConfig", "TrackerConfig",
           "TrackingConfig", "TrackingError", "FilterRecord", "PoseFilter", "SmoothedTrack", "smooth_track",
           "ObjectSymmetry", "Detection", "MatchKind", "Tracker", "TrackState", "TrackStatus"]
