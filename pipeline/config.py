"""The pipeline configuration: one frozen dataclass per section of config.toml.

    cfg = load_config("config.toml", overrides=["estimate.estimator=oracle"])

Sections: [source], [segment], [estimate] (with [estimate.oracle] and [estimate.csa6d]),
[track] (its [track.filter], [track.tracker], [track.odometry] tables are validated by the
tracking package's own configs), [sink], [zenoh], [run].
Relative checkpoint paths are resolved against the folder of the config file.
"""
from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field
from typing import Literal, Optional

from csa6d.regions import RegionConfig

from .config_loader import apply_override, from_dict, to_dict
from .errors import ConfigError

__all__ = ["SourceConfig", "SegmentConfig", "OracleConfig", "Csa6dEstimatorConfig", "EstimateConfig",
           "TrackConfig", "SinkConfig", "ZenohConfig", "RunConfig", "PipelineConfig", "load_config",
           "default_config_path", "config_to_dict"]

PROJECT_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def default_config_path() -> str:
    return os.path.join(PROJECT_ROOT, "config.toml")


@dataclass(frozen=True)
class SourceConfig:
    """Reading the input MCAP. Empty topics are found by type."""
    color_topic: str = ""
    depth_topic: str = ""
    camera_info_topic: str = ""
    sync_tolerance_ms: float = 10.0
    max_in_flight: int = 4          # offline mode: frames between source and sink (credits; x estimate.replicas)
    realtime: bool = False          # live mode: replay at the recorded rate, stages take the newest frame
    rate: float = 1.0               # live-mode replay speed factor
    max_frames: int = 0             # 0 = all
    max_bad_fraction: float = 0.5   # undecodable frames cost themselves; above this share the run fails
    reorder_window_s: float = 0.5   # log order may differ from header-stamp order by this much

    def __post_init__(self):
        if self.max_in_flight < 1:
            raise ValueError("max_in_flight must be >= 1")
        if self.rate <= 0:
            raise ValueError("rate must be > 0")
        if self.sync_tolerance_ms < 0:
            raise ValueError("sync_tolerance_ms must be >= 0")
        if self.reorder_window_s < 0:
            raise ValueError(f"reorder_window_s must be >= 0 seconds, got {self.reorder_window_s}")
        if not 0.0 <= self.max_bad_fraction <= 1.0:
            raise ValueError(f"max_bad_fraction must be within [0, 1], got {self.max_bad_fraction}")
        if self.max_frames < 0:
            raise ValueError(f"max_frames must be >= 0 (0 = all), got {self.max_frames}")


@dataclass(frozen=True)
class SegmentConfig:
    """Where object masks come from: the recording's label topic or the segmentation network."""
    segmenter: Literal["label", "network"] = "label"
    checkpoint: str = "auto"        # "auto": the shipped model set that knows the recording's objects
    min_pixels: int = 50
    device: str = "cpu"
    precision: Literal["fp32", "bf16"] = "fp32"
    objects: tuple[str, ...] = ()   # network: the objects known to be in the scene (empty: any of the catalogue)
    regions: RegionConfig = field(default_factory=RegionConfig)   # network: depth regions classified by it


@dataclass(frozen=True)
class OracleConfig:
    """The oracle estimator (tests and tracker benchmarks only): ground truth plus noise."""
    translation_sigma_m: float = 0.005
    rotation_sigma_deg: float = 3.0
    outlier_rate: float = 0.0
    outlier_translation_m: float = 0.05
    outlier_rotation_deg: float = 30.0
    seed: int = 0

    def __post_init__(self):
        if not 0.0 <= self.outlier_rate <= 1.0:
            raise ValueError("oracle.outlier_rate must be within [0, 1]")
        if self.translation_sigma_m < 0 or self.rotation_sigma_deg < 0:
            raise ValueError("oracle noise sigmas must be >= 0")


@dataclass(frozen=True)
class Csa6dEstimatorConfig:
    checkpoint: str = "auto"        # "auto": the shipped model set that knows the recording's objects (pipeline.model_choice)
    device: str = "cpu"
    refine_iterations: int = -1     # -1: as many as the checkpoint was trained with
    precision: Literal["fp32", "bf16"] = "fp32"   # bf16: bfloat16 autocast (CPU AMX / AVX-512 BF16, CUDA)
    hypotheses: int = 1             # > 1: that many rotation-distinct hypotheses, the one fitting the depth best is kept
    threads: int = 0                # torch threads per estimate process; 0: its share of the cores (cores / replicas)

    def __post_init__(self):
        if self.hypotheses < 1:
            raise ValueError(f"hypotheses must be >= 1, got {self.hypotheses}")
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0 (0 = the process's share of the cores), got {self.threads}")


@dataclass(frozen=True)
class EstimateConfig:
    estimator: Literal["csa6d", "oracle"] = "csa6d"
    icp_refine: dict = field(default_factory=dict)   # tracking.config.RefineConfig keys; enabled = false by default
    verify: dict = field(default_factory=dict)       # tracking.config.VerifyConfig keys; enabled = false by default
    csa6d: Csa6dEstimatorConfig = field(default_factory=Csa6dEstimatorConfig)
    oracle: OracleConfig = field(default_factory=OracleConfig)
    replicas: int = 1               # estimate processes sharing the frames (docs/zenoh.md); frame-independent only

    def __post_init__(self):
        if self.replicas < 1:
            raise ValueError(f"replicas must be >= 1, got {self.replicas}")


@dataclass(frozen=True)
class TrackConfig:
    enabled: bool = True
    publish_poses: bool = True      # live poses on csa6d/<run>/poses/<object> (JSON, see docs/zenoh.md)
    ego_motion: Literal["auto", "none", "odometry", "ground_truth"] = "auto"   # auto: recorded camera pose if any, else odometry
    backfill: bool = True           # offline: hold n_init - 1 frames back and write the hits that confirmed a track as part of it
    live_confirm_confidence: float = 0.5   # live mode: a first detection this confident, or with a depth fit (verification score, 0-1) this good, confirms its track at once (0 = never)
    near_symmetry_m: float = 0.01   # principal-axis turns moving the model points less than this (and, unless the object is declared symmetric, 3 % of the diameter) count as symmetries in association (0 = off)
    mode: Literal["estimate", "refine"] = "estimate"   # refine: confirmed tracks are refined (ICP) from their predicted pose
    reinit_every: int = 10          # refine mode: the network estimates every object on every N-th frame (0 = never)
    refine_min_score: float = 0.5   # refine mode: a refined pose whose fit (tracking.verify score) is lower gets the network
    feedback_timeout_s: float = 120.0   # refine mode, offline: how long the estimate stage waits for the track stage's poses
    filter: dict = field(default_factory=dict)
    tracker: dict = field(default_factory=dict)
    odometry: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SinkConfig:
    copy_input: bool = False
    foxglove: bool = True            # also /csa6d/scene (foxglove.SceneUpdate) and /csa6d/annotations (ImageAnnotations)
    live_view: str = ""              # HOST:PORT: a live Foxglove WebSocket server in the sink (csa6d run --foxglove); "" = none
    live_image_hz: float = 10.0      # live view: colour frames sent per second at most
    live_image_width: int = 640      # live view: colour frames resized to at most this width (pixels)
    compression: Literal["lz4", "zstd", "none"] = "lz4"


@dataclass(frozen=True)
class ZenohConfig:
    """Transport. Defaults: peer mode, loopback only, multicast scouting off."""
    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()      # empty: a free loopback TCP port is chosen
    config_file: str = ""             # a zenoh JSON5 config (routers, TLS, access control) applied first
    multicast_scouting: bool = False
    shared_memory: bool = True


@dataclass(frozen=True)
class RunConfig:
    run_id: str = "default"
    on_stage_failure: Literal["stop", "restart"] = "stop"
    max_restarts: int = 2
    start_timeout_s: float = 120.0
    stall_timeout_s: float = 300.0
    resend_after_s: float = 5.0     # offline: a frame missing this long while later ones wait is asked for again

    def __post_init__(self):
        if self.max_restarts < 0:
            raise ValueError(f"max_restarts must be >= 0, got {self.max_restarts}")
        for name in ("start_timeout_s", "stall_timeout_s", "resend_after_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0 seconds, got {getattr(self, name)}")


@dataclass(frozen=True)
class PipelineConfig:
    source: SourceConfig = field(default_factory=SourceConfig)
    segment: SegmentConfig = field(default_factory=SegmentConfig)
    estimate: EstimateConfig = field(default_factory=EstimateConfig)
    track: TrackConfig = field(default_factory=TrackConfig)
    sink: SinkConfig = field(default_factory=SinkConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    run: RunConfig = field(default_factory=RunConfig)
    base_dir: str = PROJECT_ROOT

    @property
    def refine_tracking(self) -> bool:
        """Tracking by refinement in effect: ``track.mode = "refine"`` with the network estimator
        and tracking on (with the oracle, or without tracks, every frame is estimated)."""
        return self.track.mode == "refine" and self.estimate.estimator == "csa6d" and self.track.enabled

    def resolve(self, path: str) -> str:
        """A config path, relative to the config file's folder unless absolute."""
        return path if not path or os.path.isabs(path) else os.path.normpath(os.path.join(self.base_dir, path))


def _validate_track(track: TrackConfig, refine: dict, source: SourceConfig, verify: Optional[dict] = None) -> None:
    if track.reinit_every < 0:
        raise ConfigError(f"track.reinit_every: {track.reinit_every!r} (expected an integer >= 0, 0 = never)")
    if not 0.0 <= track.refine_min_score <= 1.0:
        raise ConfigError(f"track.refine_min_score: {track.refine_min_score!r} (expected a number in [0, 1])")
    if track.feedback_timeout_s <= 0:
        raise ConfigError(f"track.feedback_timeout_s: {track.feedback_timeout_s!r} (expected a number > 0, seconds)")
    if not 0.0 <= track.live_confirm_confidence <= 1.0:
        raise ConfigError(f"track.live_confirm_confidence: {track.live_confirm_confidence!r} (expected a number in [0, 1])")
    try:
        from tracking.config import FilterConfig, OdometryConfig, RefineConfig, TrackerConfig, VerifyConfig
    except ImportError:  # tracking not importable: nothing more to check
        return
    from tracking.errors import TrackingError
    try:
        FilterConfig.from_dict(track.filter, "track.filter")
        TrackerConfig.from_dict(track.tracker, "track.tracker")
        OdometryConfig.from_dict(track.odometry, "track.odometry")
        RefineConfig.from_dict(refine, "estimate.icp_refine")
        VerifyConfig.from_dict(verify or {}, "estimate.verify")
    except TrackingError as e:
        raise ConfigError(str(e)) from None


def _validate_replicas(cfg: PipelineConfig) -> None:
    """Replicas each see every N-th frame, so the estimate stage must not carry state from one
    frame to the next: no tracking by refinement, no frame-to-frame hysteresis in the verification."""
    if cfg.estimate.replicas == 1:
        return
    n = cfg.estimate.replicas
    if cfg.refine_tracking:
        raise ConfigError(f"estimate.replicas = {n} needs track.mode = \"estimate\": tracking by refinement "
                          f"estimates each frame from the previous one, which another replica has")
    from tracking.config import VerifyConfig
    verify = VerifyConfig.from_dict(cfg.estimate.verify, "estimate.verify")
    if cfg.estimate.estimator == "csa6d" and verify.enabled and verify.hold_margin != 0:
        raise ConfigError(f"estimate.replicas = {n} needs estimate.verify.hold_margin = 0: the verification's "
                          f"hysteresis holds each object to the previous frame's pose, which another replica has")


def config_from_dict(data: dict, base_dir: str = PROJECT_ROOT) -> PipelineConfig:
    data = dict(data)
    data.pop("base_dir", None)
    cfg = from_dict(PipelineConfig, data, "")
    cfg = dataclasses.replace(cfg, base_dir=base_dir)
    _validate_track(cfg.track, cfg.estimate.icp_refine, cfg.source, cfg.estimate.verify)
    _validate_replicas(cfg)

    return cfg


def load_config(path: Optional[str] = None, overrides: tuple[str, ...] | list[str] = ()) -> PipelineConfig:
    """Load ``path`` (default: the project's config.toml), apply ``section.key=value`` overrides."""
    path = path or default_config_path()
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: invalid TOML ({e})") from None
    base_dir = os.path.dirname(os.path.abspath(path))
    try:
        cfg = config_from_dict(data, base_dir)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    if not overrides:
        return cfg
    for o in overrides:
        try:
            apply_override(data, o)
        except ConfigError as e:
            raise ConfigError(f"--set {o}: {e}") from None
    try:
        return config_from_dict(data, base_dir)
    except ConfigError as e:            # the file alone was valid: an override is at fault
        raise ConfigError(f"--set {' '.join(overrides)}: {e}") from None


def config_to_dict(cfg: PipelineConfig) -> dict:
    return to_dict(cfg)
