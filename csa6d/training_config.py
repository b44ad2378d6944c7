"""Typed, frozen configuration of `csa6d train` and `csa6d train-seg`, read from TOML.

    cfg = TrainConfig.from_toml("configs/train-demo.toml", overrides=["optim.lr=3e-4"])

Tables (each optional): [model] (csa6d.config.ModelConfig, preset "small" unless given), [[data.train]],
[[data.val]] (SourceConfig), [data], [augment], [optim], [run], [seg] (train-seg only). ``data.train.seeds=[1]``
sets the first ``[[data.train]]`` table; relative paths, in the file and in overrides alike, are relative
to the config file's folder. Errors are :class:`TrainConfigError` naming the key path.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Sequence

from pydantic import BeforeValidator, Field, WithJsonSchema

from configuration import RelPath, Section, load

from .config import ModelConfig
from .errors import ConfigError

__all__ = ["TrainConfigError", "SourceConfig", "DataConfig", "AugmentConfig", "OptimConfig", "RunConfig",
           "SegTrainConfig", "TrainConfig", "parse_seeds"]


class TrainConfigError(ConfigError):
    """A training configuration key or value is invalid (the message names the key path)."""


def parse_seeds(v: Any) -> tuple:
    """[1, 5, 9] or [[1, 400], [500, 520]] (inclusive ranges) or "1-400,500"; ValueError otherwise."""
    if not isinstance(v, (str, list, tuple)):
        raise ValueError(f"expected a list of seeds or [first, last] pairs, got {v!r}")
    out = []
    for x in v.split(",") if isinstance(v, str) else v:
        if isinstance(v, str):
            try:
                x = [int((ab := x.strip().partition("-"))[0]), int(ab[2] or ab[0])]
            except ValueError:
                raise ValueError(f"bad seed range {x!r}") from None
        if isinstance(x, list) and len(x) == 2 and all(type(y) is int for y in x):
            out += range(x[0], x[1] + 1)
        elif type(x) is int:
            out.append(x)
        else:
            raise ValueError(f"bad entry {x!r} (expected a seed or a [first, last] pair)")
    return tuple(out)


def _one(kind: type) -> BeforeValidator:
    """A single ``kind`` (a string, a table) taken as a list of one."""
    return BeforeValidator(lambda v: [v] if isinstance(v, kind) else v)


_PATHS = {"anyOf": [{"type": "string"}, {"type": "array", "items": {"type": "string"}}]}
_SEEDS = {"anyOf": [{"type": "string"}, {"type": "array", "items": {"anyOf": [
    {"type": "integer"}, {"type": "array", "items": {"type": "integer"}, "minItems": 2, "maxItems": 2}]}}],
    "description": 'seeds, [first, last] pairs (inclusive) or "1-400,500"'}


class SourceConfig(Section, path="source", error=TrainConfigError):
    """One data source (a ``[[data.train]]`` / ``[[data.val]]`` table)."""
    kind: Literal["synth", "mcap", "ycbv", "bop"] = "synth"   # synth: rendered in memory (recordings.synth); mcap: recordings with ground truth
    paths: Annotated[tuple[RelPath, ...], _one(str), WithJsonSchema(_PATHS)] = ()   # mcap: files, folders of *.mcap, globs; ycbv: [root]; bop: scene folders
    seeds: Annotated[tuple[int, ...], BeforeValidator(parse_seeds), WithJsonSchema(_SEEDS)] = ()   # synth: seeds or [first, last] pairs
    frames: int = 10                                 # synth: frames per seed
    width: int = 320                                 # synth: pixels
    height: int = 240                                # synth: pixels
    camera: Literal["mixed", "handheld", "orbit", "static"] = "mixed"   # synth; mixed: the shard mix of csa6d.datasets.shards
    split: str = ""                                  # ycbv: "" (all of root/data), a list file relative to root (data/0000/000001 lines) or "keyframes"
    videos: tuple[str, ...] = ()                     # ycbv: only these video names
    models: RelPath = ""                             # bop: the models folder (models_info.json)
    symmetry: str = "posecnn"                        # ycbv: which objects count as symmetric ("posecnn" or "bop")
    stride: int = Field(1, ge=1)                     # every k-th frame
    max_frames: int = 0                              # 0 = all
    synthetic: Optional[bool] = None                 # background / pixel-noise augmentation applies (None: for synth)

    def __post_init__(self):
        self.check("seeds", self.kind != "synth" or self.seeds, text="a synth source needs seeds")
        self.check("paths", self.kind == "synth" or self.paths, text=f"a {self.kind} source needs paths")
        self.check("models", self.kind != "bop" or self.models, text="a bop source needs models (the models folder)")


class DataConfig(Section, path="data", error=TrainConfigError):
    """The data and its sampling."""
    train: Annotated[tuple[SourceConfig, ...], _one(dict)] = Field((), description="[[data.train]] tables")
    val: Annotated[tuple[SourceConfig, ...], _one(dict)] = Field((), description="[[data.val]] tables")
    n_model_points: int = Field(500, ge=1)           # model points per sample in the loss (parent: 500)
    min_pixels: int = 50                             # an object needs this many mask pixels with valid depth
    sampling: Literal["uniform", "farthest"] = "uniform"
    objects: tuple[str, ...] = ()                    # only these catalogue names (empty: all objects of the sources)


class AugmentConfig(Section, path="augment", error=TrainConfigError):
    """Augmentation of the parent design (train-seg: texture backgrounds with background_p, blur with blur_p)."""
    enabled: bool = True
    colour_jitter: tuple[float, ...] = Field((0.2, 0.2, 0.2, 0.05), min_length=4, max_length=4,
                                             description="brightness, contrast, saturation, hue")
    translation_noise_m: float = 0.03                # uniform ±, added to cloud and target alike
    background_p: float = 0.3                        # synthetic frames: random background probability
    pixel_noise: float = 6.0                         # synthetic frames: pixel noise std, 0-255 units
    occluder_p: float = 0.3                          # probability of pasting another object's pixels over the crop
    max_occlusion: float = 0.5                       # ... hiding at most this share of the mask
    blur_p: float = 0.0                              # train-seg: blur probability (sigma 0.5-1.5 px)


class OptimConfig(Section, path="optim", error=TrainConfigError):
    """Adam; lr and w are multiplied by decay_factor once the validation distance falls below decay_margin."""
    lr: float = 1e-4                                 # parent: 1e-4
    weight: float = 0.015                            # confidence weight w (parent: 0.015)
    decay_margin: float = 0.016                      # parent: 0.016
    decay_factor: float = 0.3                        # parent: 0.3
    refine_margin: float = 0.013                     # refiner stage below this validation distance (parent 0.013) ...
    refine_epoch: int = -1                           # ... or after this many epochs (0: from the start; -1: margin only)
    refine_iterations: int = 2                       # refiner stage: only the refiner trains, this many per sample
    weight_decay: float = 0.0
    grad_clip: float = 0.0


class RunConfig(Section, path="run", error=TrainConfigError):
    """The run: epochs, batches, device, outputs."""
    epochs: int = Field(10, ge=1)
    epoch_samples: int = 0                           # samples per epoch (0 = the whole training set)
    batch_size: int = Field(8, ge=1)
    seed: int = 0
    out_dir: RelPath = "runs/csa6d"                  # checkpoints, CSV log, the config used
    export: RelPath = ""                             # also copy the best checkpoint here after every epoch
    init: RelPath = ""                               # start from the matching weights of this checkpoint
    device: Literal["auto", "cpu", "cuda"] = "auto"
    amp: bool = True                                 # mixed precision on CUDA
    threads: int = 0                                 # torch CPU threads (0 = default)
    val_samples: int = 0                             # cap on validation samples (0 = all)
    tensorboard: bool = True                         # when installed
    progress: bool = True
    max_steps: int = 0


class SegTrainConfig(Section, path="seg", error=TrainConfigError):
    """The segmentation network (csa6d.segnet) and its training (csa6d.segmentation_train)."""
    widths: tuple[int, ...] = (16, 32, 64, 96)       # encoder stages
    depth: bool = False                              # the network also sees depth features (RGB-D needed at inference)
    scale: float = Field(1.0, gt=0)                  # the network runs on the frame resized by this, output upsampled
    focal_px: float = Field(0.0, ge=0)               # fx (pixels) frames are resized to (training; inference where K is known); 0: scale
    init: RelPath = ""                               # start from this checkpoint's weights (matching shapes)
    lr: float = 2e-3
    epochs: int = Field(10, ge=1)
    epoch_frames: int = 0
    batch_size: int = Field(8, ge=1)
    crop: tuple[int, ...] = Field((0, 0), min_length=2, max_length=2, description="height, width")   # random training crops, pixels; 0 0 = whole frames
    out: RelPath = "runs/seg/seg.pt"
    export: RelPath = ""
    val_frames: int = 0

    def __post_init__(self):
        self.check("scale", not self.focal_px or self.scale == 1.0,
                   "1.0 when focal_px is set (focal_px resizes every frame to that focal length)")


class TrainConfig(Section, error=TrainConfigError):
    """The whole training configuration: one field per table of the TOML file."""
    model: Annotated[ModelConfig, BeforeValidator(lambda v: {"preset": "small", **v} if isinstance(v, dict) else v)] = \
        Field(default_factory=ModelConfig.small)   # without preset: the "small" preset
    data: DataConfig
    augment: AugmentConfig
    optim: OptimConfig
    run: RunConfig
    seg: SegTrainConfig

    @staticmethod
    def from_toml(path: "str | Path | None", overrides: Sequence[str] = ()) -> "TrainConfig":
        """Read a TOML file (None: defaults only), apply ``key=value`` overrides, validate."""
        base = Path(path).resolve().parent if path is not None else Path.cwd()
        return load(TrainConfig, path, overrides, context={"base_dir": base})
