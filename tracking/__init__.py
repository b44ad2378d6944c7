"""Tracking: Kalman filtering of 6D poses across frames, camera ego-motion. (Their stability
metrics: :mod:`evaluation.stability`.)

numpy / scipy / filterpy / kiss-icp on :mod:`geometry` (no torch, zenoh, or the ``recordings`` /
``csa6d`` / ``pipeline`` / ``fitting`` packages). kiss-icp is imported only when odometry is used.
The depth-based pose fitting (ICP refinement, verification) is its own package, :mod:`fitting`.

* :mod:`tracking.pose_filter` — error-state constant-velocity filter on SE(3), RTS smoother; its
  motion models (:mod:`tracking.motion`), measurement noise (:mod:`tracking.noise`), rest-mode IMM
  (:mod:`tracking.imm`).
* :mod:`tracking.tracker` — multi-object tracker with an explicit track life cycle.
* :mod:`tracking.symmetry` — object symmetries as plain data.
* :mod:`tracking.odometry` — camera ego-motion (kiss-icp depth odometry or given poses).
* :mod:`tracking.config`, :mod:`tracking.errors` — frozen configs, exception root ``TrackingError``.
"""
import importlib

# Exported names, imported from their modules on first use (PEP 562): ``import tracking.config``
# (every configuration load) must not pay for filterpy and scipy.stats (~2 s at start-up).
_EXPORTS = {
    "config": ("EgoMotionSource", "FilterConfig", "NoiseModel", "OdometryConfig", "TrackerConfig",
               "TrackingConfig"),
    "errors": ("TrackingError",),
    "pose_filter": ("FilterRecord", "PoseFilter", "SmoothedTrack", "smooth_track"),
    "symmetry": ("ObjectSymmetry",),
    "tracker": ("Detection", "MatchKind", "Tracker", "TrackState", "TrackStatus"),
}
_MODULE_OF = {name: mod for mod, names in _EXPORTS.items() for name in names}

__all__ = list(_MODULE_OF)


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'tracking' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
