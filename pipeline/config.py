"""The pipeline configuration: one section (:mod:`configuration`) per table of the
configuration file (the shipped default: ``pipeline/config.toml``, :data:`DEFAULT_CONFIG`).

    cfg = load_config(None, overrides=["estimate.estimator=oracle"])     # the default: DEFAULT_CONFIG

Every table is a typed section, and the code's defaults are the shipped file's (a test checks
it): a key left out of a user's file means what it means in pipeline/config.toml.
[estimate.icp_refine] and [estimate.verify] are fitting.config's estimator sections, [track.tracker]
the tracking package's with the stage's history default. Relative paths resolve against the config file's folder (:meth:`PipelineConfig.resolve`); ``csa6d config schema`` prints
the JSON schema (committed as docs/config.schema.json).
"""
from __future__ import annotations

import os
from importlib import resources
from typing import Literal, Optional

from pydantic import Field
from pydantic.json_schema import SkipJsonSchema

from configuration import Section, load, read_toml
from csa6d.regions import RegionConfig
from fitting.config import EstimateRefineConfig, EstimateVerifyConfig
from tracking.config import FilterConfig, OdometryConfig, TrackerConfig

from .errors import ConfigError

__all__ = ["SourceConfig", "SegmentConfig", "OracleConfig", "Csa6dEstimatorConfig", "EstimateConfig",
           "TrackConfig", "SinkConfig", "ZenohTlsConfig", "ZenohAuthConfig", "ZenohConfig", "RunConfig", "Ros2Config", "PipelineConfig", "load_config", "config_to_dict"]

# The shipped default configuration: package data of this package (pipeline/config.toml), found
# the same way in a source tree and in an installed wheel.
DEFAULT_CONFIG = str(resources.files(__package__).joinpath("config.toml"))


class SourceConfig(Section, path="source", error=ConfigError):
    """Reading the input MCAP. Empty topics are found by type."""
    color_topic: str = ""
    depth_topic: str = ""
    camera_info_topic: str = ""
    sync_tolerance_ms: float = Field(10.0, ge=0)
    max_in_flight: int = Field(16, ge=1)             # offline mode: frames between source and sink (credits; x estimate.replicas)
    realtime: bool = False                           # live mode: replay at the recorded rate, stages take the newest frame
    rate: float = Field(1.0, gt=0)                   # live-mode replay speed factor
    max_frames: int = Field(0, ge=0, description="0 = all")
    max_bad_fraction: float = Field(0.5, ge=0, le=1)   # undecodable frames cost themselves; above this share the run fails
    reorder_window_s: float = Field(0.5, ge=0, description="seconds")   # log order may differ from header-stamp order by this much
    objects: str = ""        # a recording without a catalogue: a model set ("ycbv", "demo") or a comma list of its objects

    def stream_config(self):
        """The reader's :class:`recordings.streams.StreamConfig` of these keys."""
        from recordings.streams import StreamConfig
        return StreamConfig(self.color_topic, self.depth_topic, self.camera_info_topic, self.sync_tolerance_ms,
                            max_bad_fraction=self.max_bad_fraction, reorder_window_s=self.reorder_window_s)


class SegmentConfig(Section, path="segment", error=ConfigError):
    """Where object masks come from: the recording's label topic or the segmentation network."""
    segmenter: Literal["auto", "label", "network"] = "auto"   # auto: the label topic where the recording has one
    checkpoint: str = "auto"        # "auto": the shipped model set that knows the recording's objects
    min_pixels: int = 50
    device: str = "cpu"
    precision: Literal["fp32", "bf16"] = "fp32"
    objects: tuple[str, ...] = ()   # network: the objects known to be in the scene (empty: any of the catalogue)
    regions: RegionConfig   # network: depth regions classified by it
    replicas: int = Field(1, ge=1)  # 1 or estimate.replicas: segment process k segments the frames of estimate replica k (docs/zenoh.md)
    every: int = Field(1, ge=1)     # network, refine mode: segments every N-th frame; on the frames between, the estimate stage follows the objects it posed (track.follow_distance_m)


class OracleConfig(Section, path="estimate.oracle", error=ConfigError):
    """The oracle estimator (tests and tracker benchmarks only): ground truth plus noise."""
    translation_sigma_m: float = Field(0.005, ge=0)
    rotation_sigma_deg: float = Field(3.0, ge=0)
    outlier_rate: float = Field(0.0, ge=0, le=1)
    outlier_translation_m: float = 0.05
    outlier_rotation_deg: float = 30.0
    seed: int = 0


class Csa6dEstimatorConfig(Section, path="estimate.csa6d", error=ConfigError):
    checkpoint: str = "auto"        # "auto": the shipped model set that knows the recording's objects (pipeline.model_choice)
    device: str = "cpu"
    refine_iterations: int = 0      # refiner iterations; -1: as many as the checkpoint was trained with (0: ICP refines; the shipped YCB refiner does not help)
    precision: Literal["fp32", "bf16"] = "fp32"   # bf16: bfloat16 autocast (CPU AMX / AVX-512 BF16, CUDA)
    hypotheses: int = Field(8, ge=1)   # > 1: that many rotation-distinct hypotheses, the one fitting the depth best is kept
    threads: int = Field(0, ge=0, description="0 = the process's share of the cores")   # torch threads per estimate process; 0: cores / replicas
    redraws: int = Field(5, ge=0)   # label masks: an object whose best pose scores below redraw_below is estimated again on another draw of its points, up to this many times (the best fit kept)
    redraw_below: float = Field(0.3, ge=0, le=1)
    redraw_wait: int = Field(10, ge=0)   # frames: an object whose redraws all fitted below redraw_below gets none for this many frames (a mostly hidden object is searched on every frame)
    seed: int = Field(0, ge=0)      # the point sampling's seed (each object's draw: seed, frame, object); results vary with it (python -m benchmarks real --seeds)
    batch_objects: bool = False     # one batched forward per frame (faster on a GPU); false: one per object, so that an object's pose does not depend on the frame's other objects to the bit (estimate replicas sharing the objects give one process's output)
    freeze: bool = True             # CPU, fp32: the appearance branch as frozen TorchScript: 10 % less network time per object (2.3 of 23 ms, the YCB-Video network; real benchmark 4 % more frames/s) for 0.25 s more start-up (its trace and first runs); the real scenes' poses the same to the bit


class StageTrackerConfig(TrackerConfig, path="track.tracker", error=ConfigError):
    """Track life cycle and association (tracking.tracker) in the track stage."""
    keep_history: Optional[bool] = None              # None: only the records the start smoothing needs (flat memory on long runs)
    max_per_class: int = Field(1, ge=0)             # tracks of one class reported at most (YCB-Video and most BOP scenes hold each object once; a second, coasting track of a class after a gated-out estimate was a false object); 0: any number
    occupied_fraction: float = Field(0.4, ge=0, le=1)   # a track not measured this frame whose centre lies within this fraction of the smaller diameter of a confirmed track of another class measured in it is deleted (a false object on a real one's place, coasting once the real one is found); 0: off


class EstimateConfig(Section, path="estimate", error=ConfigError):
    estimator: Literal["csa6d", "oracle"] = "csa6d"
    icp_refine: EstimateRefineConfig
    verify: EstimateVerifyConfig
    csa6d: Csa6dEstimatorConfig
    oracle: OracleConfig
    replicas: int = Field(1, ge=1)  # estimate processes side by side (docs/zenoh.md), sharing the frames or the objects (estimate.share)
    share: Literal["auto", "frames", "objects"] = "auto"   # estimate.replicas > 1: frames (replica k takes every N-th frame; frame-independent estimation only) or objects (every replica takes every frame and estimates its objects: refine mode, hysteresis); auto: objects where the estimate carries state from frame to frame, else frames
    verify_workers: int = Field(0, ge=0, description="0 = twice the process's share of the cores (none on one core)")   # processes the verification search of a frame's objects runs on (an object each); 1 = in the estimate process
    live_retry_frames: int = Field(5, ge=0)   # live: an object whose search behind gave no pose is searched again this many frames later at the earliest
    live_search: Literal["background", "inline"] = "background"   # live, refine mode: new or lost objects are searched in a thread while the tracked ones are refined on each frame (inline: the frame waits for the search)


class TrackConfig(Section, path="track", error=ConfigError):
    enabled: bool = True
    publish_poses: bool = True      # live poses on csa6d/<run>/poses/<object> (JSON, see docs/zenoh.md)
    ego_motion: Literal["auto", "none", "odometry", "ground_truth"] = "auto"   # auto: recorded camera pose if any, else odometry
    backfill: bool = True           # offline: hold n_init - 1 frames back and write the hits that confirmed a track as part of it
    smooth_backfill: bool = True    # ... those frames RTS-smoothed over the hits that confirmed the track (backfill only)
    smooth_lag: int = Field(5, ge=0)   # offline: each frame leaves the track stage this many frames late with its tracks RTS-smoothed over the measurements up to then (fixed-lag smoothing; 0 = causal, as live runs are)
    live_reorder_s: float = Field(0.1, ge=0, description="seconds")   # live, estimate replicas: a result that overtook one still being estimated waits for it at most this long (0 = never)
    live_confirm_confidence: float = Field(0.5, ge=0, le=1)   # live mode: a first detection this confident, or with a depth fit (verification score, 0-1) this good, confirms its track at once (0 = never)
    near_symmetry_m: float = 0.01   # principal-axis turns moving the model points less than this (and, unless the object is declared symmetric, 3 % of the diameter) count as symmetries in association (0 = off)
    mode: Literal["estimate", "refine"] = "refine"   # refine: confirmed tracks are refined (ICP) from their predicted pose
    reinit_every: int = Field(10, ge=0, description="0 = never")   # refine mode: the network estimates every object on every N-th frame
    refine_visibility: Literal["hpr", "zbuffer"] = "zbuffer"   # refine mode: the tracked objects' visible model points (fitting.visibility); the verification's ICP keeps estimate.icp_refine.visibility
    refine_stages: int = Field(2, ge=1)   # refine mode: ICP stages per tracked object (each after the first at half the correspondence distance)
    live_refine_stages: int = Field(1, ge=1)   # ... in live runs (one: 30 against 46 ms for 3 objects; offline real scenes ADD(S) 84.1 -> 79.7)
    refine_max_observed: int = Field(0, ge=0)   # refine mode: observed points per tracked object's ICP (an even subsample; 0 = estimate.icp_refine.max_observed)
    live_refine_max_observed: int = Field(250, ge=0)   # ... in live runs (0 = as refine_max_observed)
    live_refine_iterations: int = Field(10, ge=0)   # live: ICP iterations per stage for tracked objects (0 = estimate.icp_refine.max_num_iterations)
    refine_min_score: float = Field(0.5, ge=0, le=1)   # refine mode: a refined pose whose fit (fitting.verify score) is lower gets the network
    follow_distance_m: float = Field(0.01, gt=0, description="metres")   # frames the segmentation network skips (segment.every): a posed object's mask is the depth within this of its model at the predicted pose
    feedback_timeout_s: float = Field(120.0, gt=0, description="seconds")   # refine mode, offline: how long the estimate stage waits for the track stage's poses
    filter: FilterConfig
    tracker: StageTrackerConfig
    odometry: OdometryConfig


class SinkConfig(Section, path="sink", error=ConfigError):
    copy_input: bool = False
    foxglove: bool = True            # also /csa6d/scene (foxglove.SceneUpdate) and /csa6d/annotations (ImageAnnotations)
    live_view: str = ""              # HOST:PORT: a live Foxglove WebSocket server in the sink (csa6d run --foxglove); "" = none
    live_image_hz: float = 10.0      # live view: colour frames sent per second at most
    live_image_width: int = 640      # live view: colour frames resized to at most this width (pixels)
    compression: Literal["lz4", "zstd", "none"] = "lz4"
    late_ms: float = Field(100.0, gt=0, description="milliseconds")   # live: a frame written more than this after the source sent it counts as late (the summary's "late")


class ZenohTlsConfig(Section, path="zenoh.tls", error=ConfigError):
    """TLS on ``tls/`` endpoints (Zenoh's transport/link/tls). PEM files; relative paths from the
    working folder. docs/zenoh.md has the recipe (certificates, a router with mutual TLS)."""
    root_ca_certificate: str = ""     # the CA that signed the other ends' certificates
    certificate: str = ""             # this process's certificate: shown when listening, and when connecting with mtls
    private_key: str = ""             # ... and its key
    mtls: bool = False                # mutual TLS: a connecting process must show a certificate signed by the CA too
    verify_name: bool = True          # a connecting process checks the listener's certificate names its host

    def __post_init__(self):
        self.check("private_key", bool(self.certificate) == bool(self.private_key),
                   text="zenoh.tls.certificate and zenoh.tls.private_key go together")
        self.check("mtls", not self.mtls or bool(self.certificate and self.root_ca_certificate),
                   text="mutual TLS needs zenoh.tls.certificate, private_key and root_ca_certificate")


class ZenohAuthConfig(Section, path="zenoh.auth", error=ConfigError):
    """Zenoh user/password authentication of the transport (transport/auth/usrpwd)."""
    user: str = ""                    # the name this process connects with
    password_file: str = ""           # its password (the file's text); the environment variable CSA6D_ZENOH_PASSWORD overrides it
    dictionary_file: str = ""         # a listening process (the router): the "user:password" lines it accepts


class ZenohConfig(Section, path="zenoh", error=ConfigError):
    """Transport. Defaults: peer mode, loopback only, multicast scouting off."""
    mode: Literal["peer", "client", "router"] = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()      # empty: a free loopback TCP port is chosen
    config_file: str = ""             # a zenoh JSON5 config (routers, access control, anything below) applied first
    multicast_scouting: bool = False
    shared_memory: bool = True
    tls: ZenohTlsConfig
    auth: ZenohAuthConfig


class RunConfig(Section, path="run", error=ConfigError):
    run_id: str = "default"
    on_stage_failure: Literal["stop", "restart"] = "stop"
    max_restarts: int = Field(2, ge=0)
    start_timeout_s: float = Field(120.0, gt=0, description="seconds")
    stall_timeout_s: float = Field(300.0, gt=0, description="seconds")
    resend_after_s: float = Field(5.0, gt=0, description="seconds")   # offline: a frame missing this long while later ones wait is asked for again
    secret_file: str = ""            # the run's secret for stages started by hand (csa6d stage; a path from the working folder); CSA6D_RUN_SECRET overrides it; csa6d run makes a fresh one unless set (docs/zenoh.md)
    max_message_mb: float = Field(256.0, gt=0, description="MiB")   # a data message (frame, masks, estimates, tracks) larger than this is dropped unread
    start_method: Literal["auto", "forkserver", "spawn"] = "auto"   # how csa6d run starts its stage processes: forkserver (a fresh process that imported the stages' modules once, about 0.6 s less until ready) where the OS has one (auto), else spawn (each imports them itself)


_ROS_NAME = r"^[A-Za-z_][A-Za-z0-9_]*$"                                  # ROS 2 node names
_ROS_NAMESPACE = r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$"
_ROS_TOPIC = r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$"      # absolute, or relative to the namespace


class Ros2Config(Section, path="ros2", error=ConfigError):
    """ROS 2 over rmw_zenoh, without a ROS install (docs/ros2.md): the results as ROS 2 topics
    (``csa6d run --ros2``) and live cameras as a source (``csa6d run ros2``)."""
    publish: bool = False             # the sink also publishes estimates, tracks (vision_msgs/Detection3DArray) and /tf as they are written
    domain_id: int = Field(-1, ge=-1, le=232)   # ROS_DOMAIN_ID; -1: the environment's ROS_DOMAIN_ID, else 0
    node: str = Field("csa6d", pattern=_ROS_NAME)       # the node name on the ROS 2 graph
    namespace: str = Field("/", pattern=_ROS_NAMESPACE)  # the node's namespace; relative topic names resolve in it
    estimates_topic: str = Field("/csa6d/estimates", pattern=_ROS_TOPIC)
    tracks_topic: str = Field("/csa6d/tracks", pattern=_ROS_TOPIC)
    tf_topic: str = Field("/tf", pattern=_ROS_TOPIC)
    depth: int = Field(10, ge=1)      # the publishers' keep-last history depth (QoS advertised in their tokens)
    mode: Literal["peer", "client"] = "peer"   # peer: as rmw_zenoh's nodes (direct links where they can connect); client: everything through the router (a router on another machine)
    connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)   # the Zenoh router of the ROS 2 graph (rmw_zenohd's default endpoint)
    listen: tuple[str, ...] = ()      # peer mode; empty: a free loopback port (ROS 2 nodes on this machine connect to it directly)
    config_file: str = ""             # a Zenoh JSON5 session config (TLS, access control) applied first, as ZENOH_SESSION_CONFIG_URI is by rmw_zenoh
    camera_reliability: Literal["best_effort", "reliable"] = "best_effort"   # csa6d run ros2: the camera subscriptions' QoS (drivers publish sensor data best effort)
    duration_s: float = Field(0.0, ge=0, description="seconds")   # csa6d run ros2: end the stream after this long (0 = at Ctrl-C)
    discovery_timeout_s: float = Field(10.0, gt=0, description="seconds")   # csa6d run ros2: how long to wait for the camera publishers and their first frame
    max_queue: int = Field(8, ge=1)   # csa6d run ros2: images of a topic waiting for their partner; older ones are dropped (counted)

    def resolved_domain(self) -> int:
        if self.domain_id >= 0:
            return self.domain_id
        env = os.environ.get("ROS_DOMAIN_ID", "").strip()
        if not env:
            return 0
        if not env.isdigit() or int(env) > 232:
            raise ConfigError(f"ROS_DOMAIN_ID={env!r}: expected a domain id 0-232 (or set ros2.domain_id)")
        return int(env)


class PipelineConfig(Section, error=ConfigError):
    source: SourceConfig
    segment: SegmentConfig
    estimate: EstimateConfig
    track: TrackConfig
    sink: SinkConfig
    zenoh: ZenohConfig
    run: RunConfig
    ros2: Ros2Config
    base_dir: SkipJsonSchema[str] = Field(os.path.dirname(DEFAULT_CONFIG), exclude=True)   # the config file's folder (not a key of it)

    def __post_init__(self):   # replicas sharing frames each see every N-th frame: no state from one frame to the next
        n = self.estimate.replicas
        if n > 1 and self.estimate.share == "frames":
            self.check("estimate.replicas", not self.refine_tracking, text=f'{n} with estimate.share = "frames" needs '
                       'track.mode = "estimate": tracking by refinement estimates each frame from the previous one, '
                       'which another replica has (or share the objects: estimate.share = "objects")')
            self.check("estimate.replicas", not self._hysteresis, text=f'{n} with estimate.share = "frames" needs '
                       "estimate.verify.hold_margin = 0: the verification's hysteresis holds each object to the "
                       'previous frame\'s pose, which another replica has (or estimate.share = "objects")')
        if self.replica_share == "objects":
            self.check("segment.replicas", self.segment.replicas == 1, text=f"{self.segment.replicas} must be 1 with "
                       f"estimate replicas sharing the objects (every estimate replica takes every frame)")
        self.check("segment.replicas", self.segment.replicas in (1, n), text=f"{self.segment.replicas} must be 1 or "
                   f"estimate.replicas ({n}): segment process k takes the frames of estimate replica k")

    @property
    def _hysteresis(self) -> bool:
        v = self.estimate.verify
        return self.estimate.estimator == "csa6d" and v.enabled and v.hold_margin > 0

    @property
    def replica_share(self) -> str:
        """What estimate replicas share: "frames" (replica k takes frames with seq % N == k - 1),
        "objects" (every replica takes every frame and estimates the objects it owns:
        :func:`pipeline.replicas.owner`), or "" with one estimate process."""
        if self.estimate.replicas == 1:
            return ""
        if self.estimate.share != "auto":
            return self.estimate.share
        return "objects" if self.refine_tracking or self._hysteresis else "frames"

    @property
    def refine_tracking(self) -> bool:
        """``track.mode = "refine"`` in effect: with the network estimator and tracking on."""
        return self.track.mode == "refine" and self.estimate.estimator == "csa6d" and self.track.enabled

    def resolve(self, path: str) -> str:
        """A config path, relative to the config file's folder unless absolute."""
        return path if not path or os.path.isabs(path) else os.path.normpath(os.path.join(self.base_dir, path))


def load_config(path: Optional[str] = None, overrides: tuple[str, ...] | list[str] = ()) -> PipelineConfig:
    """Load ``path`` (default: :data:`DEFAULT_CONFIG`), apply ``section.key=value`` overrides."""
    path = path or DEFAULT_CONFIG
    doc = {**read_toml(path, ConfigError), "base_dir": os.path.dirname(os.path.abspath(path))}
    return load(PipelineConfig, path, overrides, doc=doc)


def config_to_dict(cfg: PipelineConfig) -> dict:
    """The plain form with ``base_dir`` (as the output's ``csa6d.config`` metadata records it)."""
    return {**cfg.to_dict(), "base_dir": cfg.base_dir}
