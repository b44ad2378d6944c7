"""Typed, frozen configuration of the tracking components (sections of :mod:`configuration`).

Each component has one section; :class:`TrackingConfig` groups them under the TOML table
``[track]`` (``[track.filter]``, ``[track.tracker]``, ``[track.odometry]``, ``[track.refine]``).
``from_dict(d, path)`` refuses unknown keys and bad values with a
:class:`~tracking.errors.ConfigError` naming the full key path, e.g.
``track.filter.sigma_acc: unknown key; did you mean 'sigma_acc_rot'?``. ``to_dict()`` gives back
the plain form (to save the configuration actually used next to the outputs).

Units are part of the field names or stated in the comments: metres, radians, seconds.
"""
from __future__ import annotations

import enum
from typing import Optional

from pydantic import Field

from configuration import Section, section

from .errors import ConfigError

__all__ = ["NoiseModel", "MotionModel", "EgoMotionSource", "FilterConfig", "TrackerConfig", "OdometryConfig",
           "RefineConfig", "VerifyConfig", "TrackingConfig"]


class NoiseModel(str, enum.Enum):
    """How detection confidence scales the measurement noise R."""
    CONSTANT = "constant"   # R = base noise, confidence ignored
    INVERSE = "inverse"     # sigma = base * clamp(confidence_ref / confidence, scale_min, scale_max)
    ADAPTIVE = "adaptive"   # "inverse" times a factor per track learned from its innovations


class MotionModel(str, enum.Enum):
    """Constant-velocity model of the pose filter."""
    BODY_TWIST = "body_twist"   # T_k+1 = T_k Exp(xi dt): one body-frame twist (a screw motion)
    DECOUPLED = "decoupled"     # R_k+1 = R_k Exp(omega dt), p_k+1 = p_k + v_world dt: spin and travel apart


class EgoMotionSource(str, enum.Enum):
    """Where the camera pose T_world_cam comes from."""
    NONE = "none"           # world = camera frame (static camera)
    ODOMETRY = "odometry"   # kiss-icp depth odometry on background points
    GIVEN = "given"         # supplied per frame (ground truth, robot kinematics, ...)


@section("track.filter", ConfigError)
class FilterConfig(Section):
    """Error-state constant-velocity filter on SE(3) (see :mod:`tracking.pose_filter`).

    Process noise: white acceleration with spectral densities ``sigma_acc_rot**2``
    ((rad/s^2)^2/Hz) and ``sigma_acc_trans**2`` ((m/s^2)^2/Hz), per axis
    Q = sigma^2 [dt^3/3, dt^2/2; dt^2/2, dt].
    Measurement noise: base standard deviations ``meas_sigma_t`` (m, per axis) and
    ``meas_sigma_rot`` (rad, per axis of the rotation vector), scaled by confidence
    (``noise_model``; ``inverse``: sigma = base * clamp(confidence_ref / c, scale_min, scale_max),
    following expected error ~ w / c; ``adaptive``, the default: that, with its rotation and
    translation blocks times factors learned per track from the innovations (their mean square
    relative to the noise they were measured with), averaged with weight ``adapt_rate`` and
    clamped to [adapt_min, adapt_max]).
    Gating: a measurement whose squared Mahalanobis distance y^T S^-1 y exceeds ``gate_chi2``
    (default chi^2 6 DoF 99 % = 16.81) is rejected (``gate = false`` disables gating).
    Motion model: ``body_twist`` (one body-frame twist, rotation and translation coupled as a
    screw) or ``decoupled`` (body angular velocity, world-frame linear velocity).
    """

    motion_model: MotionModel = MotionModel.BODY_TWIST
    sigma_acc_rot: float = Field(1.0, ge=0)          # rad/s^2/sqrt(Hz)
    sigma_acc_trans: float = Field(0.2, ge=0)        # m/s^2/sqrt(Hz)
    meas_sigma_t: float = Field(0.005, gt=0)         # m
    meas_sigma_rot: float = Field(0.05, gt=0)        # rad (~2.9 deg)
    noise_model: NoiseModel = NoiseModel.ADAPTIVE
    confidence_ref: float = Field(1.0, gt=0)         # confidence that gives the base noise
    noise_scale_min: float = Field(0.5, gt=0)
    noise_scale_max: float = 10.0                    # >= noise_scale_min
    adapt_rate: float = Field(0.2, gt=0, le=1)       # noise_model "adaptive": weight of each new innovation
    adapt_min: float = Field(0.05, gt=0)             # ... bounds of the learned factor on the noise's sigma
    adapt_max: float = 10.0                          # >= adapt_min
    gate: bool = True
    gate_chi2: float = Field(16.81, gt=0)
    init_sigma_omega: float = Field(1.0, gt=0)       # rad/s, initial angular-velocity std
    init_sigma_v: float = Field(0.3, gt=0)           # m/s, initial linear-velocity std
    max_dt: float = Field(1.0, gt=0)                 # s, longer prediction gaps are clipped (covariance still grows)
    use_filterpy_update: bool = False                # run predict/update through filterpy (slower, same numbers)

    def __post_init__(self) -> None:
        self.check("noise_scale_max", self.noise_scale_max >= self.noise_scale_min,
                   f"a number >= noise_scale_min ({self.noise_scale_min})")
        self.check("adapt_max", self.adapt_max >= self.adapt_min, f"a number >= adapt_min ({self.adapt_min})")


@section("track.tracker", ConfigError)
class TrackerConfig(Section):
    """Track life cycle and association (see :mod:`tracking.tracker`).

    A track is tentative until ``n_init`` associated hits, then confirmed; a confirmed track
    that misses coasts on its prediction and is deleted after ``max_misses`` consecutive misses;
    a tentative track is deleted after ``tentative_max_misses`` misses. Association per class by
    squared Mahalanobis distance (Hungarian), gated by ``gate_chi2``; confirmed/coasting tracks
    are matched before tentative ones. With ``confirm_confidence`` > 0 a first detection at
    least that confident confirms its track at once (live use, where no frame can wait).
    A detection marked ``supersedes`` that the gate keeps from every track re-seeds the nearest
    confirmed or coasting track of its class within ``reseed_distance_m`` (same id, the filter
    restarted at it) instead of starting a second track of the same object.
    """

    n_init: int = Field(3, ge=1)
    max_misses: int = Field(15, ge=1)
    tentative_max_misses: int = Field(1, ge=1)
    gate_chi2: float = Field(16.81, gt=0)
    report_tentative: bool = False                   # include tentative tracks in step() outputs
    confirm_confidence: float = Field(0.0, ge=0, le=1)   # > 0: a new track whose first detection has at least this confidence is confirmed at once
    reseed_distance_m: float = Field(0.03, ge=0, description="metres")   # a superseding detection the gate rejects re-seeds the nearest track of its class within this (0: never)
    keep_history: bool = True                        # record filter steps per track (for smoothing)
    max_history: int = Field(100000, ge=2)           # records kept per track (oldest dropped)


@section("track.odometry", ConfigError)
class OdometryConfig(Section):
    """Camera ego-motion (see :mod:`tracking.odometry`); kiss-icp settings for RGB-D range.

    ``source``: none | odometry | given. Ranges and voxel in metres. ``initial_threshold`` and
    ``min_motion_th`` (m) drive kiss-icp's adaptive correspondence threshold (its LiDAR defaults
    2 m / 0.1 m are far too large for a handheld RGB-D camera); ``fixed_threshold`` (m) overrides
    it. ``max_points`` back-projected background points are kept per frame (random subsample,
    ``seed``).
    """

    source: EgoMotionSource = EgoMotionSource.NONE
    max_range: float = 2.0                           # > min_range
    min_range: float = Field(0.2, ge=0)
    voxel_size: float = Field(0.02, gt=0)
    max_points: int = Field(10000, ge=100)
    deskew: bool = False
    max_points_per_voxel: int = Field(20, ge=1)
    initial_threshold: float = Field(0.05, gt=0)
    min_motion_th: float = Field(0.005, ge=0)
    fixed_threshold: Optional[float] = Field(None, gt=0)   # absent: the adaptive threshold
    max_num_iterations: int = Field(500, ge=1)
    convergence_criterion: float = Field(1e-4, gt=0)
    max_num_threads: int = Field(0, ge=0)            # 0: kiss-icp chooses
    min_points: int = Field(500, ge=3)               # fewer valid background points -> OdometryError
    seed: int = 0

    def __post_init__(self) -> None:
        self.check("max_range", self.max_range > self.min_range, f"a number > min_range ({self.min_range})")


@section("track.refine", ConfigError)
class RefineConfig(Section):
    """ICP refinement of an object pose against its visible model points (see :mod:`tracking.refine`).

    Distances in metres, angles in radians. ``hpr_exponent`` is gamma of the hidden-point-removal
    flip radius R = max|p| * 10**gamma. A refinement is accepted when the median observed-to-model
    nearest distance drops by at least ``min_improvement`` (relative) and the correction stays
    within ``max_correction_t`` / ``max_correction_rot``.
    """

    enabled: bool = False
    voxel_size: float = Field(0.02, gt=0)
    max_correspondence: float = Field(0.03, gt=0)
    kernel: float = Field(0.01, gt=0)
    max_num_iterations: int = Field(100, ge=1)
    convergence_criterion: float = Field(1e-5, gt=0)
    max_num_threads: int = Field(1, ge=0)
    hpr_exponent: float = Field(2.5, gt=0)
    min_points: int = Field(30, ge=3)
    max_observed: int = 2000                         # observed points used (even subsample); 0 = all, else >= min_points
    max_points_per_voxel: int = 0                    # model points kept per voxel of the kiss-icp map (0 = all)
    min_improvement: float = Field(0.0, ge=0, lt=1)
    max_correction_t: float = Field(0.05, gt=0)
    max_correction_rot: float = Field(0.5, gt=0)

    def __post_init__(self) -> None:
        self.check("max_observed", self.max_observed == 0 or self.max_observed >= self.min_points,
                   f"0 (all) or an integer >= min_points ({self.min_points})")


@section("estimate.verify", ConfigError)
class VerifyConfig(Section):
    """Pose hypothesis verification and principal-axis flip search (see :mod:`tracking.verify`).

    ``tau``: depth agreement distance (m); ``refine_top``: candidates ICP-refined after the
    cheap scoring; ``tie_margin``: scores this close to the best count as tied, and a tie goes
    to the candidate nearest in rotation to the first (the network's most confident);
    ``hold_margin``: the same with the pose kept in the previous frame as the reference, when
    there is one, which is also a candidate itself (hysteresis: no flipping between symmetric
    twins; 0 = none, each frame on its own, as estimate replicas need); ``colour``: for objects with
    coloured models, pick among the twins that score within ``colour_margin`` of the kept pose
    the one whose colours agree with the image best, if by at least ``colour_min_gain`` (NCC;
    the margin widens by ``colour_weight`` times the NCC gain);
    ``max_observed`` / ``max_model_points``: even subsamples used for scoring (0 = all);
    ``coarse_tau`` (m, 0 = off): when fewer than ``refine_top`` candidates fit at ``tau`` before
    ICP (all a few tens of degrees off, which ICP would align), the rest are ranked for ICP by
    their score at this looser distance instead of in arbitrary order;
    ``rounds``: flip searches, each further one about the best pose of the one before.
    """

    enabled: bool = False
    axis_flips: bool = True
    recentre: bool = True
    tau: float = Field(0.01, gt=0, description="metres")
    refine_top: int = Field(3, ge=1)
    tie_margin: float = Field(0.02, ge=0, lt=1)
    hold_margin: float = Field(0.05, ge=0, lt=1)
    colour: bool = True
    colour_margin: float = Field(0.05, ge=0, lt=1)
    colour_min_gain: float = Field(0.05, ge=0, lt=2)
    colour_weight: float = Field(0.0, ge=0)
    max_observed: int = 500                          # 0 = all, else >= 10
    max_model_points: int = 1000                     # 0 = all, else >= 10
    coarse_tau: float = Field(0.0, ge=0, description="metres; 0 = off")
    rounds: int = Field(1, ge=1)

    def __post_init__(self) -> None:
        for n in ("max_observed", "max_model_points"):
            self.check(n, getattr(self, n) == 0 or getattr(self, n) >= 10, "0 (all) or an integer >= 10")


@section("track", ConfigError)
class TrackingConfig(Section):
    """All tracking settings, the ``[track]`` table: ``filter``, ``tracker``, ``odometry``, ``refine``."""
    filter: FilterConfig
    tracker: TrackerConfig
    odometry: OdometryConfig
    refine: RefineConfig
