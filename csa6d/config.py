"""Typed, frozen configuration of the CSA6D network.

One :class:`ModelConfig` describes everything the network builders need. Two presets:

* ``"paper"`` — the CSA6D / DenseFusion configuration (PSPNet on a dilated ResNet-18,
  1408-d fusion feature, heads 1408-640-256-128-k). With 13 objects and the refiner it has
  exactly 23,624,227 parameters (Table 4 of the paper).
* ``"small"`` — a narrow variant for CPU training and the demo (see :meth:`ModelConfig.small`).

Configs load from a dict or a TOML table; unknown keys are refused with the key path in the
message, and a ``preset`` key selects the base the other keys override.
"""
from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from .errors import ConfigError

__all__ = ["ModelConfig", "PRESETS", "NORMS", "COLOUR_RANGES"]

NORMS = ("none", "batch", "group")
COLOUR_RANGES = ("0-255", "0-1")


@dataclass(frozen=True)
class ModelConfig:
    """Configuration of the pose network, its attention module and the refiner.

    Input contract: RGB crops are normalised with the ImageNet mean/std applied to values in
    ``colour_range`` ("0-255": raw pixel values, as the DenseFusion reference does; "0-1":
    pixel values / 255). ``n_points`` is the number of observed points sampled per object.
    ``focal_px``: the focal length (pixels) of the training frames; frames of other cameras
    are resized to it before cropping (:mod:`csa6d.rescale`); 0 keeps frames as they are.
    """
    # task
    n_objects: int = 21
    n_points: int = 1000
    colour_range: str = "0-255"
    focal_px: float = 0.0                  # fx (pixels) of the training frames; inference resizes frames to it (0 = as they are)
    # appearance branch: PSPNet on a dilated ResNet-18
    backbone_width: int = 64               # channels of the stem / layer1; layers 2-4 use 2x, 4x, 8x
    backbone_norm: str = "none"            # none | batch | group (paper: none)
    norm_groups: int = 8                   # groups of GroupNorm when backbone_norm == "group"
    psp_sizes: tuple = (1, 2, 3, 6)        # pyramid pooling grid sizes
    psp_channels: int = 1024               # output channels of the PSP bottleneck
    up_channels: tuple = (256, 64, 64)     # channels after each of the three x2 upsamplings
    embed_dim: int = 32                    # per-pixel appearance embedding
    psp_dropout: float = 0.3
    up_dropout: float = 0.15
    classifier: bool = True                # PSPNet's auxiliary classifier: never used, but counted
    classifier_classes: int = 21
    classifier_width: int = 256
    # geometry branch and dense fusion
    geometry_channels: tuple = (64, 128)   # per-point conv1 / conv2 (geometry and colour alike)
    global_channels: tuple = (512, 1024)   # conv5 / conv6 before average pooling
    # attention on the fusion feature
    channel_attention: bool = True
    spatial_attention: bool = True
    reduction: int = 16                    # channel gate hidden width = fusion_dim // reduction
    spatial_kernel: int = 7                # Conv1d kernel over the point axis (paper text: 1)
    spatial_relu: bool = False             # ReLU after the spatial BatchNorm (paper text: yes)
    # heads (rotation, translation, confidence), hidden widths
    head_widths: tuple = (640, 256, 128)
    # refiner (DenseFusion's PoseRefineNet)
    refiner: bool = False
    refiner_attention: bool = False        # channel+spatial attention on the refiner's 2*(g1+g2) feature
    refiner_global: tuple = (512, 1024)
    refiner_widths: tuple = (512, 128)

    def __post_init__(self):
        self._validate()

    # --- derived sizes --------------------------------------------------------------------
    @property
    def fusion_dim(self) -> int:
        """Channels of the per-point fusion feature: [pf1, pf2, global] (1408 in the paper)."""
        g1, g2 = self.geometry_channels
        return 2 * g1 + 2 * g2 + self.global_channels[1]

    @property
    def refiner_fusion_dim(self) -> int:
        g1, g2 = self.geometry_channels
        return 2 * g1 + 2 * g2

    # --- presets ------------------------------------------------------------------------------
    @staticmethod
    def paper(**overrides: Any) -> "ModelConfig":
        """The paper / DenseFusion configuration (21 objects, 1000 points, no refiner by default)."""
        return ModelConfig.from_dict(overrides, _base=ModelConfig())

    @staticmethod
    def small(**overrides: Any) -> "ModelConfig":
        """A narrow configuration for CPU training and the demo.

        ResNet-18 layout at width 16 (16/32/64/128 channels) with GroupNorm, 128 PSP channels,
        upsampling 64/32/32, 32-d embedding, geometry 32/64, global 128/256 (fusion 448), heads
        256-128-64, 500 points, colours scaled to 0-1 before the ImageNet normalisation, no
        unused classifier. 1,504,175 parameters with 6 objects (1,652,345 with the refiner); a
        float32 forward with 500 points took 10 / 19 / 33 ms for one 80² / 160² / 240² crop on
        the project's 2-core CPU (quiet machine; ~0.7 / 2.0 / 4.1 GFLOP), versus 66-160 /
        ~175 / ~240 ms for the paper configuration with 1000 points.
        """
        base = ModelConfig(
            n_points=500, colour_range="0-1",
            backbone_width=16, backbone_norm="group", norm_groups=4,
            psp_channels=128, up_channels=(64, 32, 32), embed_dim=32,
            classifier=False,
            geometry_channels=(32, 64), global_channels=(128, 256),
            head_widths=(256, 128, 64),
            refiner_global=(128, 256), refiner_widths=(128, 64),
        )
        return ModelConfig.from_dict(overrides, _base=base)

    @staticmethod
    def preset(name: str, **overrides: Any) -> "ModelConfig":
        """A named preset ("paper" or "small") with keyword overrides."""
        try:
            factory = PRESETS[name]
        except KeyError:
            raise ConfigError(f"unknown model preset {name!r} (known: {', '.join(PRESETS)})") from None
        return factory(**overrides)

    # --- dict / TOML --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain dict (tuples as lists) that :meth:`from_dict` reads back; safe for torch.save."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in fields(self)}

    @staticmethod
    def from_dict(d: Mapping[str, Any], path: str = "model", *, _base: "ModelConfig | None" = None) -> "ModelConfig":
        """Build from a mapping; ``preset`` selects the base (default "paper"), other keys override.

        Unknown keys and wrongly typed values raise :class:`ConfigError` naming ``path.key``.
        """
        if not isinstance(d, Mapping):
            raise ConfigError(f"{path}: expected a table, got {type(d).__name__}")
        d = dict(d)
        if "preset" in d:
            name = d.pop("preset")
            if name not in PRESETS:
                raise ConfigError(f"{path}.preset: unknown preset {name!r} (known: {', '.join(PRESETS)})")
            base = PRESETS[name]()
        else:
            base = _base if _base is not None else ModelConfig()
        known = {f.name: f for f in fields(ModelConfig)}
        values = {}
        for key, value in d.items():
            if key not in known:
                raise ConfigError(f"unknown key {path}.{key} (known: preset, {', '.join(known)})")
            values[key] = _coerce(f"{path}.{key}", getattr(base, key), value)
        try:
            return dataclasses.replace(base, **values)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None

    @staticmethod
    def from_toml(source: "str | Path", table: str | None = "model") -> "ModelConfig":
        """Read a TOML file (path) and build from ``[table]`` (or the whole document if None)."""
        try:
            with open(source, "rb") as fh:
                doc = tomllib.load(fh)
        except OSError as e:
            raise ConfigError(f"cannot read {source}: {e}") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"{source}: invalid TOML: {e}") from None
        if table is not None:
            if table not in doc:
                raise ConfigError(f"{source}: no [{table}] table")
            doc = doc[table]
        return ModelConfig.from_dict(doc, path=table or "model")

    # --- validation ---------------------------------------------------------------------------
    def _validate(self) -> None:
        def positive(name: str, v) -> None:
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"{name} must be a positive integer, got {v!r}")

        for name in ("n_objects", "n_points", "backbone_width", "norm_groups", "psp_channels", "embed_dim",
                     "classifier_classes", "classifier_width", "reduction", "spatial_kernel"):
            positive(name, getattr(self, name))
        if not isinstance(self.focal_px, (int, float)) or isinstance(self.focal_px, bool) or not 0 <= self.focal_px < 1e5:
            raise ConfigError(f"focal_px must be 0 (frames as they are) or a focal length in pixels, got {self.focal_px!r}")
        for name, length in (("psp_sizes", None), ("up_channels", 3), ("geometry_channels", 2),
                             ("global_channels", 2), ("head_widths", None), ("refiner_global", 2),
                             ("refiner_widths", None)):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not v or (length is not None and len(v) != length):
                raise ConfigError(f"{name} must be a non-empty sequence"
                                  + (f" of {length} integers" if length else "") + f", got {v!r}")
            for x in v:
                positive(f"{name} element", x)
        if self.backbone_norm not in NORMS:
            raise ConfigError(f"backbone_norm {self.backbone_norm!r}: expected one of {', '.join(NORMS)}")
        if self.colour_range not in COLOUR_RANGES:
            raise ConfigError(f"colour_range {self.colour_range!r}: expected one of {', '.join(COLOUR_RANGES)}")
        if self.spatial_kernel % 2 == 0:
            raise ConfigError(f"spatial_kernel must be odd (same-length output), got {self.spatial_kernel}")
        if self.fusion_dim // self.reduction < 1:
            raise ConfigError(f"reduction {self.reduction} is larger than the fusion width {self.fusion_dim}")
        for name in ("psp_dropout", "up_dropout"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"{name} must be in [0, 1), got {v!r}")
        if self.backbone_norm == "group":
            for ch in (self.backbone_width, 2 * self.backbone_width, 4 * self.backbone_width, 8 * self.backbone_width):
                if ch % self.norm_groups:
                    raise ConfigError(f"norm_groups {self.norm_groups} does not divide backbone channels {ch}")


def _coerce(path: str, default: Any, value: Any) -> Any:
    """Check ``value`` against the type of the field's default and convert lists to tuples."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or any(isinstance(x, bool) or not isinstance(x, int) for x in value):
            raise ConfigError(f"{path}: expected a list of integers, got {value!r}")
        return tuple(value)
    raise ConfigError(f"{path}: unsupported value {value!r}")  # pragma: no cover


PRESETS = {"paper": ModelConfig.paper, "small": ModelConfig.small}
