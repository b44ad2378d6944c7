"""Typed, frozen configuration of `csa6d train` and `csa6d train-seg`, read from TOML.

    cfg = TrainConfig.from_toml("configs/train-demo.toml", overrides=["optim.lr=3e-4"])

Layout (every table optional; unknown keys are refused naming the key path)::

    [model]            # csa6d.config.ModelConfig (preset = "small" | "paper", any field)
    [[data.train]]     # one or more sources (see SourceConfig)
    [[data.val]]
    [data]             # n_model_points, min_pixels, sampling, objects
    [augment]          # AugmentConfig
    [optim]            # OptimConfig: lr, weight (w), decay_margin, decay_factor ...
    [run]              # RunConfig: epochs, batch_size, seed, out_dir, export ...
    [seg]              # SegTrainConfig (train-seg only)

Overrides are ``key.path=value`` with a TOML value (``optim.lr=3e-4``, ``run.out_dir="x"``;
a bare word that is not valid TOML is taken as a string; ``data.train.seeds=[1]`` sets the
first ``[[data.train]]`` table). Relative paths, in the file and in overrides alike, are
relative to the config file's folder. The sections are :mod:`configuration` sections; errors
are :class:`TrainConfigError` (a :class:`csa6d.errors.ConfigError`) naming the key path.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Sequence

from pydantic import Field, WithJsonSchema, field_validator

from configuration import Invalid, RelPath, Section, load, section

from .config import ModelConfig
from .errors import ConfigError

__all__ = ["TrainConfigError", "SourceConfig", "DataConfig", "AugmentConfig", "OptimConfig", "RunConfig",
           "SegTrainConfig", "TrainConfig", "SOURCE_KINDS", "parse_seeds"]

SOURCE_KINDS = ("synth", "mcap", "ycbv", "bop")


class TrainConfigError(ConfigError):
    """A training configuration key or value is invalid (the message names the key path)."""


def parse_seeds(v: Any) -> tuple:
    """[1, 5, 9] or [[1, 400], [500, 520]] (inclusive ranges) or "1-400,500"; ValueError otherwise."""
    if isinstance(v, str):
        out = []
        for part in v.split(","):
            a, _, b = part.strip().partition("-")
            try:
                out += list(range(int(a), int(b or a) + 1))
            except ValueError:
                raise ValueError(f"bad seed range {part!r}") from None
        return tuple(out)
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"expected a list of seeds or [first, last] pairs, got {v!r}")
    out = []
    for x in v:
        if isinstance(x, list) and len(x) == 2 and all(isinstance(y, int) and not isinstance(y, bool) for y in x):
            out += list(range(x[0], x[1] + 1))
        elif isinstance(x, int) and not isinstance(x, bool):
            out.append(x)
        else:
            raise ValueError(f"bad entry {x!r} (expected a seed or a [first, last] pair)")
    return tuple(out)


_PATHS = {"anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}]}
_SEEDS = {"anyOf": [{"type": "string"}, {"type": "array", "items": {"anyOf": [
    {"type": "integer"}, {"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}]}}],
    "description": 'seeds, [first, last] pairs (inclusive) or "1-400,500"'}


@section("source", TrainConfigError)
class SourceConfig(Section):
    """One data source.

    kind "synth": scenes rendered in memory by recordings.synth — ``seeds`` (list of seeds or
    [first, last] pairs, inclusive), ``frames`` per seed, ``width`` / ``height``, ``camera``
    ("mixed" = the shard mix of csa6d.datasets.shards, or handheld / orbit / static).
    kind "mcap": recordings with ground truth — ``paths`` (files, folders of *.mcap, globs).
    kind "ycbv": the YCB-Video layout — ``paths`` = [root]; ``split`` = "" (every video under
    root/data), a list file relative to root (lines like data/0000/000001 or data_syn/000001)
    or "keyframes" (image_sets/keyframe.txt); ``videos`` restricts to those video names.
    kind "bop": ``paths`` = scene folders, ``models`` = the models folder (models_info.json).
    Common: ``stride`` (every k-th frame), ``max_frames`` (0 = all), ``synthetic`` (whether
    background / pixel-noise augmentation applies; default true for synth).
    """
    kind: Literal[SOURCE_KINDS] = "synth"
    paths: Annotated[tuple[RelPath, ...], WithJsonSchema(_PATHS)] = ()    # one string: a list of one
    seeds: Annotated[tuple[int, ...], WithJsonSchema(_SEEDS)] = ()
    frames: int = 10
    width: int = 320
    height: int = 240
    camera: Literal["mixed", "handheld", "orbit", "static"] = "mixed"
    split: str = ""
    videos: tuple[str, ...] = ()
    models: RelPath = ""
    symmetry: str = "posecnn"
    stride: int = Field(1, ge=1)
    max_frames: int = 0
    synthetic: Optional[bool] = None

    @field_validator("paths", mode="before")
    @classmethod
    def _one_path(cls, v: Any) -> Any:
        return [v] if isinstance(v, str) else v

    @field_validator("seeds", mode="before")
    @classmethod
    def _seed_ranges(cls, v: Any) -> tuple:
        return parse_seeds(v)

    def __post_init__(self):
        if self.kind == "synth" and not self.seeds:
            raise Invalid("seeds", "a synth source needs seeds")
        if self.kind != "synth" and not self.paths:
            raise Invalid("paths", f"a {self.kind} source needs paths")
        if self.kind == "bop" and not self.models:
            raise Invalid("models", "a bop source needs models (the models folder)")


@section("data", TrainConfigError)
class DataConfig(Section):
    """n_model_points: model points per sample in the loss (parent: 500); min_pixels: an
    object needs this many mask pixels with valid depth; sampling: "uniform" | "farthest";
    objects: restrict the catalogue to these names (empty = all objects of the sources)."""
    train: tuple[SourceConfig, ...] = Field((), description="[[data.train]] tables")   # one [data.train] table: a list of one
    val: tuple[SourceConfig, ...] = Field((), description="[[data.val]] tables")
    n_model_points: int = Field(500, ge=1)
    min_pixels: int = 50
    sampling: Literal["uniform", "farthest"] = "uniform"
    objects: tuple[str, ...] = ()

    @field_validator("train", "val", mode="before")
    @classmethod
    def _one_table(cls, v: Any) -> Any:
        return [v] if isinstance(v, dict) else v


@section("augment", TrainConfigError)
class AugmentConfig(Section):
    """Augmentation of the parent design. colour_jitter: brightness, contrast, saturation,
    hue; translation_noise_m: uniform ±, added to cloud and target alike; background_p /
    pixel_noise (std, 0-255 units) on synthetic frames; occluder_p: probability of pasting
    another object's pixels over the crop (max_occlusion: largest share of the mask hidden);
    the segmentation trainer replaces the background of a frame by a random texture with
    background_p and blurs it (sigma 0.5-1.5 px) with blur_p."""
    enabled: bool = True
    colour_jitter: tuple[float, ...] = Field((0.2, 0.2, 0.2, 0.05), min_length=4, max_length=4,
                                             description="brightness, contrast, saturation, hue")
    translation_noise_m: float = 0.03
    background_p: float = 0.3
    pixel_noise: float = 6.0
    occluder_p: float = 0.3
    max_occlusion: float = 0.5
    blur_p: float = 0.0


@section("optim", TrainConfigError)
class OptimConfig(Section):
    """Adam; lr and the confidence weight w are multiplied by decay_factor once the validation
    distance falls below decay_margin (parent: 1e-4, 0.015, 0.3, 0.016). The refiner stage
    (models with a refiner) starts when it falls below refine_margin (parent 0.013) or after
    refine_epoch epochs (0: from the start, e.g. with run.init = a trained pose network; -1:
    margin only); then only the refiner trains, refine_iterations per sample."""
    lr: float = 1e-4
    weight: float = 0.015
    decay_margin: float = 0.016
    decay_factor: float = 0.3
    refine_margin: float = 0.013
    refine_epoch: int = -1
    refine_iterations: int = 2
    weight_decay: float = 0.0
    grad_clip: float = 0.0


@section("run", TrainConfigError)
class RunConfig(Section):
    """epochs; epoch_samples: samples per epoch (0 = the whole training set); batch_size;
    seed; out_dir (checkpoints, CSV log, the config used); export: also copy the best
    checkpoint here after every epoch (e.g. models/demo/csa6d-small.pt); init: start from
    the matching weights of this checkpoint (e.g. a pose network before adding the refiner); device: "auto" |
    "cpu" | "cuda"; amp: mixed precision on CUDA; threads: torch CPU threads (0 = default);
    val_samples: cap on validation samples (0 = all); tensorboard: when installed."""
    epochs: int = Field(10, ge=1)
    epoch_samples: int = 0
    batch_size: int = Field(8, ge=1)
    seed: int = 0
    out_dir: RelPath = "runs/csa6d"
    export: RelPath = ""
    init: RelPath = ""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    amp: bool = True
    threads: int = 0
    val_samples: int = 0
    tensorboard: bool = True
    progress: bool = True
    max_steps: int = 0


@section("seg", TrainConfigError)
class SegTrainConfig(Section):
    """Segmentation network and its training: widths of the encoder stages, input scale
    (the network runs on the frame resized by this factor, output upsampled), lr, epochs,
    batch size, crop (random training crops, pixels h w; 0 0 = whole frames); focal_px: fx
    (pixels) the network works at: frames are resized to it in training and, where their K is
    known, at inference (0 = use ``scale`` instead); init: start from this segmentation
    checkpoint's weights (matching shapes); depth: the network also sees the depth image
    (:func:`csa6d.segmentation.depth_features`: relief against the surroundings, disparity,
    validity), so an RGB-D recording is needed at inference."""
    widths: tuple[int, ...] = (16, 32, 64, 96)
    depth: bool = False
    scale: float = Field(1.0, gt=0)
    focal_px: float = Field(0.0, ge=0)
    init: RelPath = ""
    lr: float = 2e-3
    epochs: int = Field(10, ge=1)
    epoch_frames: int = 0
    batch_size: int = Field(8, ge=1)
    crop: tuple[int, ...] = Field((0, 0), min_length=2, max_length=2, description="height, width")
    out: RelPath = "runs/seg/seg.pt"
    export: RelPath = ""
    val_frames: int = 0

    def __post_init__(self):
        self.check("scale", not self.focal_px or self.scale == 1.0,
                   "1.0 when focal_px is set (focal_px resizes every frame to that focal length)")


@section("", TrainConfigError)
class TrainConfig(Section):
    """The whole training configuration: one field per table of the TOML file."""
    model: ModelConfig = Field(default_factory=ModelConfig.small)   # without preset: the "small" preset
    data: DataConfig
    augment: AugmentConfig
    optim: OptimConfig
    run: RunConfig
    seg: SegTrainConfig

    @field_validator("model", mode="before")
    @classmethod
    def _small(cls, v: Any) -> Any:
        return {"preset": "small", **v} if isinstance(v, dict) and "preset" not in v else v

    @classmethod
    def from_dict(cls, d: Any, base_dir: "str | Path | None" = None) -> "TrainConfig":
        """Build from a parsed TOML document; relative paths resolve against ``base_dir``."""
        return super().from_dict(d, "", context={"base_dir": base_dir})

    @staticmethod
    def from_toml(path: "str | Path | None", overrides: Sequence[str] = ()) -> "TrainConfig":
        """Read a TOML file (None: defaults only), apply ``key=value`` overrides, validate."""
        base = Path(path).resolve().parent if path is not None else Path.cwd()
        return load(TrainConfig, path, overrides, context={"base_dir": base})
