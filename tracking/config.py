"""Typed, frozen configuration of the tracking components.

Each component has one frozen dataclass; :class:`TrackingConfig` groups them under the TOML
table ``[track]`` (``[track.filter]``, ``[track.tracker]``, ``[track.odometry]``,
``[track.refine]``). ``from_dict(d, path)`` rejects unknown keys and bad values with a
:class:`~tracking.errors.ConfigError` naming the full key path, e.g.
``track.filter.sigma_acc: unknown key``. ``to_dict()`` gives back the plain form (to save the
configuration actually used next to the outputs).

Units are part of the field names or stated in the comments: metres, radians, seconds.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from .errors import ConfigError

__all__ = ["NoiseModel", "MotionModel", "EgoMotionSource", "FilterConfig", "TrackerConfig", "OdometryConfig",
           "RefineConfig", "VerifyConfig", "TrackingConfig"]


class NoiseModel(str, enum.Enum):
    """How detection confidence scales the measurement noise R."""
    CONSTANT = "constant"   # R = base noise, confidence ignored
    INVERSE = "inverse"     # sigma = base * clamp(confidence_ref / confidence, scale_min, scale_max)


class MotionModel(str, enum.Enum):
    """Constant-velocity model of the pose filter."""
    BODY_TWIST = "body_twist"   # T_k+1 = T_k Exp(xi dt): one body-frame twist (a screw motion)
    DECOUPLED = "decoupled"     # R_k+1 = R_k Exp(omega dt), p_k+1 = p_k + v_world dt: spin and travel apart


class EgoMotionSource(str, enum.Enum):
    """Where the camera pose T_world_cam comes from."""
    NONE = "none"           # world = camera frame (static camera)
    ODOMETRY = "odometry"   # kiss-icp depth odometry on background points
    GIVEN = "given"         # supplied per frame (ground truth, robot kinematics, ...)


class _Config:
    """Mixin: ``from_dict`` / ``to_dict`` for the frozen config dataclasses below."""

    _PATH: typing.ClassVar[str] = ""

    @classmethod
    def from_dict(cls, d: Optional[dict] = None, path: Optional[str] = None) -> Any:
        """Build from a plain dict (a TOML table); ``path`` prefixes key names in errors."""
        path = cls._PATH if path is None else path
        d = {} if d is None else d
        if not isinstance(d, dict):
            raise ConfigError(f"{path or cls.__name__}: expected a table, got {type(d).__name__}")
        hints = typing.get_type_hints(cls)
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in d.items():
            kpath = f"{path}.{key}" if path else str(key)
            if key not in names:
                raise ConfigError(f"{kpath}: unknown key (known: {', '.join(sorted(names))})")
            kwargs[key] = _convert(value, hints[key], kpath)
        try:
            return cls(**kwargs)
        except ConfigError as e:               # re-label the default path with the caller's
            msg = str(e)
            if cls._PATH and path != cls._PATH and msg.startswith(cls._PATH + "."):
                msg = path + msg[len(cls._PATH):]
            raise ConfigError(msg) from None

    def __post_init__(self) -> None:
        self._validate(self._PATH)

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, _Config):
                v = v.to_dict()
            elif isinstance(v, enum.Enum):
                v = v.value
            elif isinstance(v, tuple):
                v = list(v)
            if v is not None:
                out[f.name] = v
        return out

    def _validate(self, path: str) -> None:  # overridden
        pass

    def _check(self, path: str, name: str, ok: bool, what: str) -> None:
        if not ok:
            kpath = f"{path}.{name}" if path else name
            raise ConfigError(f"{kpath}: {getattr(self, name)!r} is invalid, expected {what}")


def _convert(value: Any, tp: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union:                      # Optional[X]
        if value is None:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], path)
    if isinstance(tp, type) and issubclass(tp, _Config):
        return tp.from_dict(value, path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(f"{path}: {value!r} is invalid, expected one of "
                              f"{', '.join(m.value for m in tp)}") from None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: {value!r} is invalid, expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: {value!r} is invalid, expected an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}: {value!r} is invalid, expected a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: {value!r} is invalid, expected a string")
        return value
    return value


@dataclass(frozen=True)
class FilterConfig(_Config):
    """Error-state constant-velocity filter on SE(3) (see :mod:`tracking.pose_filter`).

    Process noise: white acceleration with spectral densities ``sigma_acc_rot**2``
    ((rad/s^2)^2/Hz) and ``sigma_acc_trans**2`` ((m/s^2)^2/Hz), per axis
    Q = sigma^2 [dt^3/3, dt^2/2; dt^2/2, dt].
    Measurement noise: base standard deviations ``meas_sigma_t`` (m, per axis) and
    ``meas_sigma_rot`` (rad, per axis of the rotation vector), scaled by confidence
    (``noise_model``; ``inverse``: sigma = base * clamp(confidence_ref / c, scale_min, scale_max),
    following expected error ~ w / c).
    Gating: a measurement whose squared Mahalanobis distance y^T S^-1 y exceeds ``gate_chi2``
    (default chi^2 6 DoF 99 % = 16.81) is rejected (``gate = false`` disables gating).
    Motion model: ``body_twist`` (one body-frame twist, rotation and translation coupled as a
    screw) or ``decoupled`` (body angular velocity, world-frame linear velocity).
    """
    _PATH: typing.ClassVar[str] = "track.filter"

    motion_model: MotionModel = MotionModel.BODY_TWIST
    sigma_acc_rot: float = 1.0         # rad/s^2/sqrt(Hz)
    sigma_acc_trans: float = 0.2       # m/s^2/sqrt(Hz)
    meas_sigma_t: float = 0.005        # m
    meas_sigma_rot: float = 0.05       # rad (~2.9 deg)
    noise_model: NoiseModel = NoiseModel.INVERSE
    confidence_ref: float = 1.0        # confidence that gives the base noise
    noise_scale_min: float = 0.5
    noise_scale_max: float = 10.0
    gate: bool = True
    gate_chi2: float = 16.81
    init_sigma_omega: float = 1.0      # rad/s, initial angular-velocity std
    init_sigma_v: float = 0.3          # m/s, initial linear-velocity std
    max_dt: float = 1.0                # s, longer prediction gaps are clipped (covariance still grows)
    use_filterpy_update: bool = False  # run predict/update through filterpy (slower, same numbers)

    def _validate(self, path: str) -> None:
        for n in ("sigma_acc_rot", "sigma_acc_trans"):
            self._check(path, n, getattr(self, n) >= 0.0, "a number >= 0")
        for n in ("meas_sigma_t", "meas_sigma_rot", "confidence_ref", "noise_scale_min", "gate_chi2",
                  "init_sigma_omega", "init_sigma_v", "max_dt"):
            self._check(path, n, getattr(self, n) > 0.0, "a number > 0")
        self._check(path, "noise_scale_max", self.noise_scale_max >= self.noise_scale_min,
                    f"a number >= noise_scale_min ({self.noise_scale_min})")


@dataclass(frozen=True)
class TrackerConfig(_Config):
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
    _PATH: typing.ClassVar[str] = "track.tracker"

    n_init: int = 3
    max_misses: int = 15
    tentative_max_misses: int = 1
    gate_chi2: float = 16.81
    report_tentative: bool = False     # include tentative tracks in step() outputs
    confirm_confidence: float = 0.0    # > 0: a new track whose first detection has at least this confidence is confirmed at once
    reseed_distance_m: float = 0.03    # m: a superseding detection the gate rejects re-seeds the nearest track of its class within this (0: never)
    keep_history: bool = True          # record filter steps per track (for smoothing)
    max_history: int = 100000          # records kept per track (oldest dropped)

    def _validate(self, path: str) -> None:
        self._check(path, "n_init", self.n_init >= 1, "an integer >= 1")
        self._check(path, "max_misses", self.max_misses >= 1, "an integer >= 1")
        self._check(path, "tentative_max_misses", self.tentative_max_misses >= 1, "an integer >= 1")
        self._check(path, "gate_chi2", self.gate_chi2 > 0, "a number > 0")
        self._check(path, "reseed_distance_m", self.reseed_distance_m >= 0, "a number >= 0 (metres)")
        self._check(path, "max_history", self.max_history >= 2, "an integer >= 2")
        self._check(path, "confirm_confidence", 0.0 <= self.confirm_confidence <= 1.0, "a number in [0, 1]")


@dataclass(frozen=True)
class OdometryConfig(_Config):
    """Camera ego-motion (see :mod:`tracking.odometry`); kiss-icp settings for RGB-D range.

    ``source``: none | odometry | given. Ranges and voxel in metres. ``initial_threshold`` and
    ``min_motion_th`` (m) drive kiss-icp's adaptive correspondence threshold (its LiDAR defaults
    2 m / 0.1 m are far too large for a handheld RGB-D camera); ``fixed_threshold`` (m) overrides
    it. ``max_points`` back-projected background points are kept per frame (random subsample,
    ``seed``).
    """
    _PATH: typing.ClassVar[str] = "track.odometry"

    source: EgoMotionSource = EgoMotionSource.NONE
    max_range: float = 2.0
    min_range: float = 0.2
    voxel_size: float = 0.02
    max_points: int = 10000
    deskew: bool = False
    max_points_per_voxel: int = 20
    initial_threshold: float = 0.05
    min_motion_th: float = 0.005
    fixed_threshold: Optional[float] = None
    max_num_iterations: int = 500
    convergence_criterion: float = 1e-4
    max_num_threads: int = 0           # 0: kiss-icp chooses
    min_points: int = 500              # fewer valid background points -> OdometryError
    seed: int = 0

    def _validate(self, path: str) -> None:
        self._check(path, "min_range", self.min_range >= 0, "a number >= 0")
        self._check(path, "max_range", self.max_range > self.min_range, f"a number > min_range ({self.min_range})")
        self._check(path, "voxel_size", self.voxel_size > 0, "a number > 0")
        self._check(path, "max_points", self.max_points >= 100, "an integer >= 100")
        self._check(path, "max_points_per_voxel", self.max_points_per_voxel >= 1, "an integer >= 1")
        self._check(path, "initial_threshold", self.initial_threshold > 0, "a number > 0")
        self._check(path, "min_motion_th", self.min_motion_th >= 0, "a number >= 0")
        self._check(path, "fixed_threshold", self.fixed_threshold is None or self.fixed_threshold > 0,
                    "a number > 0 or absent")
        self._check(path, "max_num_iterations", self.max_num_iterations >= 1, "an integer >= 1")
        self._check(path, "convergence_criterion", self.convergence_criterion > 0, "a number > 0")
        self._check(path, "max_num_threads", self.max_num_threads >= 0, "an integer >= 0")
        self._check(path, "min_points", self.min_points >= 3, "an integer >= 3")


@dataclass(frozen=True)
class RefineConfig(_Config):
    """ICP refinement of an object pose against its visible model points (see :mod:`tracking.refine`).

    Distances in metres, angles in radians. ``hpr_exponent`` is gamma of the hidden-point-removal
    flip radius R = max|p| * 10**gamma. A refinement is accepted when the median observed-to-model
    nearest distance drops by at least ``min_improvement`` (relative) and the correction stays
    within ``max_correction_t`` / ``max_correction_rot``.
    """
    _PATH: typing.ClassVar[str] = "track.refine"

    enabled: bool = False
    voxel_size: float = 0.02
    max_correspondence: float = 0.03
    kernel: float = 0.01
    max_num_iterations: int = 100
    convergence_criterion: float = 1e-5
    max_num_threads: int = 1
    hpr_exponent: float = 2.5
    min_points: int = 30
    max_observed: int = 2000          # observed points used (even subsample); 0 = all
    max_points_per_voxel: int = 0     # model points kept per voxel of the kiss-icp map (0 = all)
    min_improvement: float = 0.0
    max_correction_t: float = 0.05
    max_correction_rot: float = 0.5

    def _validate(self, path: str) -> None:
        for n in ("voxel_size", "max_correspondence", "kernel", "convergence_criterion", "hpr_exponent",
                  "max_correction_t", "max_correction_rot"):
            self._check(path, n, getattr(self, n) > 0, "a number > 0")
        self._check(path, "max_num_iterations", self.max_num_iterations >= 1, "an integer >= 1")
        self._check(path, "max_num_threads", self.max_num_threads >= 0, "an integer >= 0")
        self._check(path, "min_points", self.min_points >= 3, "an integer >= 3")
        self._check(path, "max_observed", self.max_observed == 0 or self.max_observed >= self.min_points,
                    "0 (all) or an integer >= min_points")
        self._check(path, "min_improvement", 0.0 <= self.min_improvement < 1.0, "a number in [0, 1)")


@dataclass(frozen=True)
class VerifyConfig(_Config):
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
    _PATH: typing.ClassVar[str] = "estimate.verify"

    enabled: bool = False
    axis_flips: bool = True
    recentre: bool = True
    tau: float = 0.01
    refine_top: int = 3
    tie_margin: float = 0.02
    hold_margin: float = 0.05
    colour: bool = True
    colour_margin: float = 0.05
    colour_min_gain: float = 0.05
    colour_weight: float = 0.0
    max_observed: int = 500
    max_model_points: int = 1000
    coarse_tau: float = 0.0
    rounds: int = 1

    def _validate(self, path: str) -> None:
        self._check(path, "tau", self.tau > 0, "a number > 0 (metres)")
        self._check(path, "coarse_tau", self.coarse_tau >= 0, "a number >= 0 (metres; 0 = off)")
        self._check(path, "rounds", self.rounds >= 1, "an integer >= 1")
        self._check(path, "refine_top", self.refine_top >= 1, "an integer >= 1")
        self._check(path, "tie_margin", 0.0 <= self.tie_margin < 1.0, "a number in [0, 1)")
        self._check(path, "hold_margin", 0.0 <= self.hold_margin < 1.0, "a number in [0, 1)")
        self._check(path, "colour_margin", 0.0 <= self.colour_margin < 1.0, "a number in [0, 1)")
        self._check(path, "colour_min_gain", 0.0 <= self.colour_min_gain < 2.0, "a number in [0, 2)")
        self._check(path, "colour_weight", self.colour_weight >= 0.0, "a number >= 0")
        for n in ("max_observed", "max_model_points"):
            self._check(path, n, getattr(self, n) == 0 or getattr(self, n) >= 10, "0 (all) or an integer >= 10")


@dataclass(frozen=True)
class TrackingConfig(_Config):
    """All tracking settings, the ``[track]`` table: ``filter``, ``tracker``, ``odometry``, ``refine``."""
    filter: FilterConfig = field(default_factory=FilterConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)

    _PATH: typing.ClassVar[str] = "track"
