"""Camera ego-motion: kiss-icp depth odometry on background points, or given camera poses.

:class:`CameraOdometry` back-projects each depth frame (metres) with the intrinsics ``K``,
removes masked pixels (the objects being tracked, so the camera is registered against the static
background only), keeps ``min_range <= z <= max_range`` and a random subsample of ``max_points``,
and registers it with kiss-icp (``kiss_icp.kiss_icp.KissICP``, configured for RGB-D range:
voxel 0.02 m, deskew off, adaptive threshold starting at 5 cm). World = the first camera frame.

:class:`EgoMotion` is the one interface the pipeline uses: ``none`` (static camera: identity),
``odometry`` (:class:`CameraOdometry`) or ``given`` (the caller passes ``T_world_cam`` per frame,
e.g. YCB-Video's ``rotation_translation_matrix`` inverted).

kiss-icp is imported when an odometry object is built, not on import of this module.
"""
from __future__ import annotations

import logging
from typing import Optional

import numpy as np

from geometry.camera import backproject

from .config import EgoMotionSource, OdometryConfig
from .errors import OdometryError
from .pose_filter import check_pose

__all__ = ["CameraOdometry", "EgoMotion", "make_kiss_config"]

log = logging.getLogger(__name__)


def make_kiss_config(config: OdometryConfig):
    """A kiss-icp ``KISSConfig`` from our :class:`OdometryConfig` (RGB-D ranges)."""
    from kiss_icp.config import KISSConfig
    from kiss_icp.config.config import AdaptiveThresholdConfig, DataConfig, MappingConfig, RegistrationConfig
    return KISSConfig(
        data=DataConfig(max_range=config.max_range, min_range=config.min_range, deskew=config.deskew),
        mapping=MappingConfig(voxel_size=config.voxel_size, max_points_per_voxel=config.max_points_per_voxel),
        registration=RegistrationConfig(max_num_iterations=config.max_num_iterations,
                                        convergence_criterion=config.convergence_criterion,
                                        max_num_threads=config.max_num_threads),
        adaptive_threshold=AdaptiveThresholdConfig(fixed_threshold=config.fixed_threshold,
                                                   initial_threshold=config.initial_threshold,
                                                   min_motion_th=config.min_motion_th))


class CameraOdometry:
    """Depth odometry: ``update(depth_m, K, mask_exclude) -> T_world_cam`` (4, 4), world = first frame."""

    def __init__(self, config: OdometryConfig = OdometryConfig()):
        from kiss_icp.kiss_icp import KissICP
        self.config = config
        self._icp = KissICP(make_kiss_config(config))
        self._rng = np.random.default_rng(config.seed)
        self.n_frames = 0
        self.last_num_points = 0

    @property
    def T_world_cam(self) -> np.ndarray:
        """Latest camera pose (4, 4), metres."""
        return np.array(self._icp.last_pose, dtype=float)

    def update_points(self, points_cam: np.ndarray) -> np.ndarray:
        """Register camera-frame background points (M, 3), metres; returns T_world_cam (4, 4)."""
        pts = np.asarray(points_cam, np.float64).reshape(-1, 3)
        if len(pts) < self.config.min_points:
            raise OdometryError(f"frame {self.n_frames}: {len(pts)} valid background points, "
                                f"need at least {self.config.min_points}")
        if len(pts) > self.config.max_points:
            pts = pts[self._rng.choice(len(pts), self.config.max_points, replace=False)]
        self.last_num_points = len(pts)
        self._icp.register_frame(np.ascontiguousarray(pts), np.zeros(len(pts)))
        self.n_frames += 1
        return self.T_world_cam

    def update(self, depth_m: np.ndarray, K: np.ndarray, mask_exclude: Optional[np.ndarray] = None) -> np.ndarray:
        """Depth (H, W) float metres, K (3, 3), optional mask (H, W) bool of pixels to drop
        (tracked objects) -> T_world_cam (4, 4)."""
        try:
            pts = backproject(depth_m, K, mask_exclude, self.config.min_range, self.config.max_range)
        except ValueError as e:
            raise OdometryError(str(e)) from None
        return self.update_points(pts)


class EgoMotion:
    """Camera pose source for the tracker: ``none`` | ``odometry`` | ``given``.

    ``camera_pose(depth_m=..., K=..., mask_exclude=..., T_world_cam=...)`` returns T_world_cam
    (4, 4): identity for ``none``; odometry on the depth frame; or the given pose (required).
    """

    def __init__(self, source: EgoMotionSource = EgoMotionSource.NONE, config: OdometryConfig = OdometryConfig()):
        self.config = config
        self.source = EgoMotionSource(source)
        self._odometry = CameraOdometry(config) if self.source == EgoMotionSource.ODOMETRY else None

    def camera_pose(self, depth_m: Optional[np.ndarray] = None, K: Optional[np.ndarray] = None,
                    mask_exclude: Optional[np.ndarray] = None,
                    T_world_cam: Optional[np.ndarray] = None) -> np.ndarray:
        if self.source == EgoMotionSource.NONE:
            return np.eye(4)
        if self.source == EgoMotionSource.GIVEN:
            if T_world_cam is None:
                raise OdometryError("ego-motion source 'given' needs T_world_cam for every frame")
            try:
                return check_pose(T_world_cam, "T_world_cam")
            except Exception as e:
                raise OdometryError(str(e)) from None
        if depth_m is None or K is None:
            raise OdometryError("ego-motion source 'odometry' needs depth_m and K for every frame")
        return self._odometry.update(depth_m, K, mask_exclude)
