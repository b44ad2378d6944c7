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
a bare word that is not valid TOML is taken as a string). Relative paths, in the file and in
overrides alike, are relative to the config file's folder. Errors are
:class:`TrainConfigError` (a :class:`csa6d.errors.ConfigError`) naming the key path.
"""
from __future__ import annotations

import dataclasses
import os
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

from .config import ModelConfig
from .errors import ConfigError

__all__ = ["TrainConfigError", "SourceConfig", "DataConfig", "AugmentConfig", "OptimConfig", "RunConfig",
           "SegTrainConfig", "TrainConfig", "SOURCE_KINDS", "apply_overrides"]

SOURCE_KINDS = ("synth", "mcap", "ycbv", "bop")


class TrainConfigError(ConfigError):
    """A training configuration key or value is invalid (the message names the key path)."""


@dataclass(frozen=True)
class SourceConfig:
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
    kind: str = "synth"
    paths: tuple = ()
    seeds: tuple = ()
    frames: int = 10
    width: int = 320
    height: int = 240
    camera: str = "mixed"
    split: str = ""
    videos: tuple = ()
    models: str = ""
    symmetry: str = "posecnn"
    stride: int = 1
    max_frames: int = 0
    synthetic: Optional[bool] = None


@dataclass(frozen=True)
class DataConfig:
    """n_model_points: model points per sample in the loss (parent: 500); min_pixels: an
    object needs this many mask pixels with valid depth; sampling: "uniform" | "farthest";
    objects: restrict the catalogue to these names (empty = all objects of the sources)."""
    train: tuple = ()
    val: tuple = ()
    n_model_points: int = 500
    min_pixels: int = 50
    sampling: str = "uniform"
    objects: tuple = ()


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation of the parent design. colour_jitter: brightness, contrast, saturation,
    hue; translation_noise_m: uniform ±, added to cloud and target alike; background_p /
    pixel_noise (std, 0-255 units) on synthetic frames; occluder_p: probability of pasting
    another object's pixels over the crop (max_occlusion: largest share of the mask hidden);
    the segmentation trainer replaces the background of a frame by a random texture with
    background_p and blurs it (sigma 0.5-1.5 px) with blur_p."""
    enabled: bool = True
    colour_jitter: tuple = (0.2, 0.2, 0.2, 0.05)
    translation_noise_m: float = 0.03
    background_p: float = 0.3
    pixel_noise: float = 6.0
    occluder_p: float = 0.3
    max_occlusion: float = 0.5
    blur_p: float = 0.0


@dataclass(frozen=True)
class OptimConfig:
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


@dataclass(frozen=True)
class RunConfig:
    """epochs; epoch_samples: samples per epoch (0 = the whole training set); batch_size;
    seed; out_dir (checkpoints, CSV log, the config used); export: also copy the best
    checkpoint here after every epoch (e.g. models/demo/csa6d-small.pt); init: start from
    the matching weights of this checkpoint (e.g. a pose network before adding the refiner); device: "auto" |
    "cpu" | "cuda"; amp: mixed precision on CUDA; threads: torch CPU threads (0 = default);
    val_samples: cap on validation samples (0 = all); tensorboard: when installed."""
    epochs: int = 10
    epoch_samples: int = 0
    batch_size: int = 8
    seed: int = 0
    out_dir: str = "runs/csa6d"
    export: str = ""
    init: str = ""
    device: str = "auto"
    amp: bool = True
    threads: int = 0
    val_samples: int = 0
    tensorboard: bool = True
    progress: bool = True
    max_steps: int = 0


@dataclass(frozen=True)
class SegTrainConfig:
    """Segmentation network and its training: widths of the encoder stages, input scale
    (the network runs on the frame resized by this factor, output upsampled), lr, epochs,
    batch size, crop (random training crops, pixels h w; 0 0 = whole frames); focal_px: fx
    (pixels) the network works at: frames are resized to it in training and, where their K is
    known, at inference (0 = use ``scale`` instead); init: start from this segmentation
    checkpoint's weights (matching shapes); depth: the network also sees the depth image
    (:func:`csa6d.segmentation.depth_features`: relief against the surroundings, disparity,
    validity), so an RGB-D recording is needed at inference."""
    widths: tuple = (16, 32, 64, 96)
    depth: bool = False
    scale: float = 1.0
    focal_px: float = 0.0
    init: str = ""
    lr: float = 2e-3
    epochs: int = 10
    epoch_frames: int = 0
    batch_size: int = 8
    crop: tuple = (0, 0)
    out: str = "runs/seg/seg.pt"
    export: str = ""
    val_frames: int = 0


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig.small)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)
    seg: SegTrainConfig = field(default_factory=SegTrainConfig)

    # ------------------------------------------------------------------------------------------
    @staticmethod
    def from_dict(d: Mapping[str, Any], base_dir: "str | Path | None" = None) -> "TrainConfig":
        """Build from a parsed TOML document; relative paths resolve against ``base_dir``."""
        if not isinstance(d, Mapping):
            raise TrainConfigError(f"expected a table, got {type(d).__name__}")
        known = {"model", "data", "augment", "optim", "run", "seg"}
        for k in d:
            if k not in known:
                raise TrainConfigError(f"unknown key {k} (known: {', '.join(sorted(known))})")
        model_table = dict(d.get("model", {"preset": "small"}))
        if "preset" not in model_table:
            model_table = {"preset": "small", **model_table}
        try:
            model = ModelConfig.from_dict(model_table, path="model")
        except TrainConfigError:
            raise
        except ConfigError as e:
            raise TrainConfigError(str(e)) from None
        data_d = dict(d.get("data", {}))
        _check_table(data_d, "data")
        srcs = {}
        for part in ("train", "val"):
            items = data_d.pop(part, [])
            if isinstance(items, Mapping):
                items = [items]
            if not isinstance(items, list):
                raise TrainConfigError(f"data.{part}: expected a list of tables ([[data.{part}]])")
            srcs[part] = tuple(_source(s, f"data.{part}[{i}]", base_dir) for i, s in enumerate(items))
        data = _build(DataConfig, data_d, "data", train=srcs["train"], val=srcs["val"])
        if data.sampling not in ("uniform", "farthest"):
            raise TrainConfigError(f"data.sampling: {data.sampling!r} (expected uniform or farthest)")
        augment = _build(AugmentConfig, d.get("augment", {}), "augment")
        if len(augment.colour_jitter) != 4:
            raise TrainConfigError("augment.colour_jitter: expected 4 numbers (brightness, contrast, saturation, hue)")
        optim = _build(OptimConfig, d.get("optim", {}), "optim")
        run_d = dict(d.get("run", {}))
        _check_table(run_d, "run")
        for key in ("out_dir", "export", "init"):
            if run_d.get(key):
                run_d[key] = _resolve(run_d[key], base_dir)
        run = _build(RunConfig, run_d, "run")
        if run.device not in ("auto", "cpu", "cuda"):
            raise TrainConfigError(f"run.device: {run.device!r} (expected auto, cpu or cuda)")
        seg_d = dict(d.get("seg", {}))
        _check_table(seg_d, "seg")
        for key in ("out", "export", "init"):
            if seg_d.get(key):
                seg_d[key] = _resolve(seg_d[key], base_dir)
        seg = _build(SegTrainConfig, seg_d, "seg")
        if len(seg.crop) != 2:
            raise TrainConfigError("seg.crop: expected [height, width]")
        if seg.focal_px < 0 or seg.scale <= 0:
            raise TrainConfigError(f"seg.focal_px must be >= 0 and seg.scale > 0, got {seg.focal_px} and {seg.scale}")
        if seg.focal_px and seg.scale != 1.0:
            raise TrainConfigError("seg.focal_px and seg.scale: set one of them (focal_px resizes every frame to "
                                   "that focal length)")
        for name, v in (("run.epochs", run.epochs), ("run.batch_size", run.batch_size),
                        ("seg.epochs", seg.epochs), ("seg.batch_size", seg.batch_size),
                        ("data.n_model_points", data.n_model_points)):
            if v < 1:
                raise TrainConfigError(f"{name} must be >= 1, got {v}")
        return TrainConfig(model, data, augment, optim, run, seg)

    @staticmethod
    def from_toml(path: "str | Path | None", overrides: Sequence[str] = ()) -> "TrainConfig":
        """Read a TOML file (None: defaults only), apply ``key=value`` overrides, validate."""
        doc: dict = {}
        base = Path.cwd()
        if path is not None:
            try:
                with open(path, "rb") as fh:
                    doc = tomllib.load(fh)
            except FileNotFoundError:
                raise TrainConfigError(f"config file {path} does not exist") from None
            except OSError as e:
                raise TrainConfigError(f"cannot read config {path}: {e}") from None
            except tomllib.TOMLDecodeError as e:
                raise TrainConfigError(f"{path}: invalid TOML: {e}") from None
            base = Path(path).resolve().parent
        apply_overrides(doc, overrides)
        return TrainConfig.from_dict(doc, base_dir=base)

    def to_dict(self) -> dict:
        """Plain nested dict (the config actually used; saved with checkpoints)."""
        out = {"model": self.model.to_dict()}
        for name in ("data", "augment", "optim", "run", "seg"):
            out[name] = _plain(getattr(self, name))
        return out

    def to_toml(self) -> str:
        return _to_toml(self.to_dict())


# --- helpers ---------------------------------------------------------------------------------------

def apply_overrides(doc: dict, overrides: Sequence[str]) -> None:
    """Apply ``a.b.c=value`` strings to a parsed TOML dict in place."""
    for item in overrides:
        if "=" not in item:
            raise TrainConfigError(f"--set {item!r}: expected key.path=value")
        key, raw = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not all(parts):
            raise TrainConfigError(f"--set {item!r}: bad key path {key!r}")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        node = doc
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if isinstance(nxt, list):   # [[data.train]] lists: address the first table
                if not nxt:
                    nxt.append({})
                nxt = nxt[0]
            if not isinstance(nxt, dict):
                raise TrainConfigError(f"--set {key}: {p} is not a table")
            node = nxt
        node[parts[-1]] = value


def _check_table(d: Any, path: str) -> None:
    if not isinstance(d, Mapping):
        raise TrainConfigError(f"{path}: expected a table, got {type(d).__name__}")


def _resolve(p: str, base_dir) -> str:
    if not isinstance(p, str):
        raise TrainConfigError(f"expected a path string, got {p!r}")
    if base_dir is None or os.path.isabs(p) or p == "":
        return p
    return str((Path(base_dir) / p))


def _source(d: Any, path: str, base_dir) -> SourceConfig:
    _check_table(d, path)
    d = dict(d)
    if "paths" in d:
        if isinstance(d["paths"], str):
            d["paths"] = [d["paths"]]
        if not isinstance(d["paths"], list):
            raise TrainConfigError(f"{path}.paths: expected a list of paths")
        d["paths"] = [_resolve(p, base_dir) for p in d["paths"]]
    if d.get("models"):
        d["models"] = _resolve(d["models"], base_dir)
    if "seeds" in d:
        d["seeds"] = tuple(_seeds(d["seeds"], f"{path}.seeds"))
    src = _build(SourceConfig, d, path)
    if src.kind not in SOURCE_KINDS:
        raise TrainConfigError(f"{path}.kind: {src.kind!r} (expected one of {', '.join(SOURCE_KINDS)})")
    if src.kind == "synth" and not src.seeds:
        raise TrainConfigError(f"{path}: a synth source needs seeds")
    if src.kind != "synth" and not src.paths:
        raise TrainConfigError(f"{path}: a {src.kind} source needs paths")
    if src.kind == "bop" and not src.models:
        raise TrainConfigError(f"{path}: a bop source needs models (the models folder)")
    if src.camera not in ("mixed", "handheld", "orbit", "static"):
        raise TrainConfigError(f"{path}.camera: {src.camera!r} (expected mixed, handheld, orbit or static)")
    if src.stride < 1:
        raise TrainConfigError(f"{path}.stride must be >= 1")
    return src


def _seeds(v: Any, path: str) -> list[int]:
    """[1, 5, 9] or [[1, 400], [500, 520]] (inclusive ranges) or "1-400"."""
    if isinstance(v, str):
        out = []
        for part in v.split(","):
            a, _, b = part.strip().partition("-")
            try:
                out += list(range(int(a), int(b or a) + 1))
            except ValueError:
                raise TrainConfigError(f"{path}: bad seed range {part!r}") from None
        return out
    if not isinstance(v, list):
        raise TrainConfigError(f"{path}: expected a list of seeds or [first, last] pairs")
    out = []
    for x in v:
        if isinstance(x, list) and len(x) == 2 and all(isinstance(y, int) for y in x):
            out += list(range(x[0], x[1] + 1))
        elif isinstance(x, int) and not isinstance(x, bool):
            out.append(x)
        else:
            raise TrainConfigError(f"{path}: bad entry {x!r}")
    return out


def _build(cls, d: Any, path: str, **given):
    _check_table(d, path)
    known = {f.name: f for f in fields(cls)}
    values = dict(given)
    for key, value in d.items():
        if key not in known or key in given:
            if key in given:
                continue
            raise TrainConfigError(f"unknown key {path}.{key} (known: {', '.join(known)})")
        values[key] = _coerce(f"{path}.{key}", known[key], value)
    return cls(**values)


def _coerce(path: str, f: dataclasses.Field, value: Any) -> Any:
    default = f.default if f.default is not dataclasses.MISSING else None
    if f.name == "synthetic":
        if value is not None and not isinstance(value, bool):
            raise TrainConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise TrainConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TrainConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TrainConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise TrainConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)):
            raise TrainConfigError(f"{path}: expected a list, got {value!r}")
        return tuple(value)
    return value


def _plain(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _to_toml(d: dict) -> str:
    lines: list[str] = []
    for section, table in d.items():
        scalars = {k: v for k, v in table.items() if not (isinstance(v, list) and v and isinstance(v[0], dict))}
        lists = {k: v for k, v in table.items() if k not in scalars}
        lines.append(f"[{section}]")
        for k, v in scalars.items():
            if v is None:
                continue
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
        for k, items in lists.items():
            for item in items:
                lines.append(f"[[{section}.{k}]]")
                for kk, vv in item.items():
                    if vv is None:
                        continue
                    lines.append(f"{kk} = {_toml_value(vv)}")
                lines.append("")
    return "\n".join(lines)
