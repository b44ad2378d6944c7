"""The tracking components' configuration sections, grouped as :class:`TrackingConfig` under ``[track]``.

Units: metres, radians, seconds (in the field names or comments). Bad keys and values raise
:class:`~tracking.errors.ConfigError` naming the key path, e.g. ``track.filter.sigma_acc: unknown key;
did you mean 'sigma_acc_rot'?``; ``to_dict()`` gives the plain form back.
"""
from __future__ import annotations

import enum
from typing import Optional

from pydantic import Field

from configuration import Section

from .errors import ConfigError

__all__ = ["NoiseModel", "MotionModel", "EgoMotionSource", "FilterConfig", "TrackerConfig", "OdometryConfig",
           "TrackingConfig"]


class NoiseModel(str, enum.Enum):
    """How detection confidence scales the measurement noise R: constant (not at all), inverse (sigma =
    base * clamp(confidence_ref / confidence, scale_min, scale_max)), adaptive (inverse times a learned factor)."""
    CONSTANT, INVERSE, ADAPTIVE = "constant", "inverse", "adaptive"


class MotionModel(str, enum.Enum):
    """Constant-velocity model of the pose filter: body_twist (T_k+1 = T_k Exp(xi dt), a screw motion) or
    decoupled (R_k+1 = R_k Exp(omega dt), p_k+1 = p_k + v_world dt)."""
    BODY_TWIST, DECOUPLED = "body_twist", "decoupled"


class EgoMotionSource(str, enum.Enum):
    """Where the camera pose T_world_cam comes from: none (world = camera frame), odometry (kiss-icp on
    background depth points) or given (per frame: ground truth, robot kinematics, ...)."""
    NONE, ODOMETRY, GIVEN = "none", "odometry", "given"


class FilterConfig(Section, path="track.filter", error=ConfigError):
    """Error-state constant-velocity filter on SE(3) (:mod:`tracking.pose_filter`); process noise: white
    acceleration, per axis Q = sigma_acc^2 [dt^3/3, dt^2/2; dt^2/2, dt]."""
    motion_model: MotionModel = MotionModel.BODY_TWIST
    sigma_acc_rot: float = Field(1.0, ge=0)          # rad/s^2/sqrt(Hz)
    sigma_acc_trans: float = Field(0.8, ge=0)        # m/s^2/sqrt(Hz) (0.2 before the steady model: an object picked up fast was lost)
    meas_sigma_t: float = Field(0.005, gt=0)         # m, measurement std per axis
    meas_sigma_rot: float = Field(0.05, gt=0)        # rad (~2.9 deg), per axis of the rotation vector
    noise_model: NoiseModel = NoiseModel.ADAPTIVE    # how confidence scales the measurement noise
    confidence_ref: float = Field(1.0, gt=0)         # confidence that gives the base noise
    noise_scale_min: float = Field(0.5, gt=0)        # "inverse": clamp of confidence_ref / confidence ...
    noise_scale_max: float = 10.0                    # ... >= noise_scale_min
    adapt_rate: float = Field(0.2, gt=0, le=1)       # "adaptive": weight of each new innovation (mean square vs. its noise)
    adapt_warmup: bool = True                        # ... the first measurements averaged evenly (weight 1/(n+1)), the track re-filtered with them, then adapt_rate
    adapt_min: float = Field(0.05, gt=0)             # ... bounds of the learned factor on the noise's sigma
    adapt_max: float = 10.0                          # >= adapt_min
    gate: bool = True                                # reject measurements beyond gate_chi2
    gate_chi2: float = Field(16.81, gt=0)            # squared Mahalanobis distance y^T S^-1 y (chi^2 6 DoF 99 %)
    init_sigma_omega: float = Field(1.0, gt=0)       # rad/s, initial angular-velocity std
    init_sigma_v: float = Field(0.3, gt=0)           # m/s, initial linear-velocity std
    max_dt: float = Field(1.0, gt=0)                 # s, longer prediction gaps are clipped (covariance still grows)
    use_filterpy_update: bool = False                # run predict/update through filterpy (slower, same numbers)
    rest_mode: bool = True                           # an IMM of the moving model and one "at rest" (pose held, velocity 0)
    rest_switch_prob: float = Field(0.05, gt=0, lt=1)  # rest mode: per-step probability of switching to another model (shared evenly among them)
    rest_sigma_scale: float = Field(0.1, ge=0)       # rest mode: its process noise, a fraction of the moving model's sigma
    steady_sigma_scale: float = Field(0.15, ge=0, lt=1)  # rest mode: > 0 adds a third model, constant velocity with this fraction of the moving model's sigma (slow, steady motion); 0 = rest and moving only

    def __post_init__(self) -> None:
        self.check("noise_scale_max", self.noise_scale_max >= self.noise_scale_min,
                   f"a number >= noise_scale_min ({self.noise_scale_min})")
        self.check("adapt_max", self.adapt_max >= self.adapt_min, f"a number >= adapt_min ({self.adapt_min})")


class TrackerConfig(Section, path="track.tracker", error=ConfigError):
    """Track life cycle and association (:mod:`tracking.tracker`): per class, Hungarian on the squared
    Mahalanobis distance; confirmed and coasting tracks are matched before tentative ones."""
    n_init: int = Field(3, ge=1)                     # hits until a tentative track is confirmed
    max_misses: int = Field(15, ge=1)                # consecutive misses (coasting) before a confirmed track is deleted
    tentative_max_misses: int = Field(1, ge=1)       # misses before a tentative track is deleted
    gate_chi2: float = Field(16.81, gt=0)            # association gate, squared Mahalanobis distance
    report_tentative: bool = False                   # include tentative tracks in step() outputs
    confirm_confidence: float = Field(0.0, ge=0, le=1)   # > 0: a new track whose first detection has at least this confidence is confirmed at once
    reseed_distance_m: float = Field(0.03, ge=0, description="metres")   # a superseding detection the gate rejects re-seeds the nearest track of its class within this (same id; 0: never)
    max_per_class: int = Field(0, ge=0)             # confirmed and coasting tracks of one class at most (0: any number); beyond it the ones measured least recently are deleted
    occupied_fraction: float = Field(0.0, ge=0, le=1)   # a track not measured this frame whose centre lies within this fraction of the smaller diameter of a confirmed track of another class measured in it is deleted: two objects do not share one place (0: off; needs the sizes)
    keep_history: bool = True                        # record filter steps per track (for smoothing)
    max_history: int = Field(100000, ge=2)           # records kept per track (oldest dropped)


class OdometryConfig(Section, path="track.odometry", error=ConfigError):
    """Camera ego-motion (:mod:`tracking.odometry`): kiss-icp set for RGB-D range (its LiDAR defaults
    2 m / 0.1 m are far too large for a handheld camera). Metres."""
    max_range: float = 2.0                           # > min_range
    min_range: float = Field(0.2, ge=0)
    voxel_size: float = Field(0.02, gt=0)
    max_points: int = Field(10000, ge=100)           # background points kept per frame (random subsample, seed)
    deskew: bool = False
    max_points_per_voxel: int = Field(20, ge=1)
    initial_threshold: float = Field(0.05, gt=0)     # kiss-icp's adaptive correspondence threshold ...
    min_motion_th: float = Field(0.005, ge=0)        # ... and its minimum motion
    fixed_threshold: Optional[float] = Field(None, gt=0)   # absent: the adaptive threshold
    max_num_iterations: int = Field(500, ge=1)
    convergence_criterion: float = Field(1e-4, gt=0)
    max_num_threads: int = Field(0, ge=0)            # 0: kiss-icp chooses
    min_points: int = Field(500, ge=3)               # fewer valid background points -> OdometryError
    seed: int = 0

    def __post_init__(self) -> None:
        self.check("max_range", self.max_range > self.min_range, f"a number > min_range ({self.min_range})")


class TrackingConfig(Section, path="track", error=ConfigError):
    """All tracking settings, the ``[track]`` table."""
    filter: FilterConfig
    tracker: TrackerConfig
    odometry: OdometryConfig
