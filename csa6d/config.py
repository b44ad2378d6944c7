"""Typed, frozen configuration of the CSA6D network (:class:`ModelConfig`), with two presets:
"paper" (CSA6D / DenseFusion: PSPNet on a dilated ResNet-18, 1408-d fusion feature, heads 1408-640-256-128-k;
23,624,227 parameters with 13 objects and the refiner, Table 4 of the paper) and "small" (CPU and the demo).
A table's ``preset`` key selects the base its other keys override.
"""
from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, PositiveInt, model_validator

from configuration import Invalid, Section, load, read_toml

from .errors import ConfigError

__all__ = ["ModelConfig", "PRESETS"]

# "small": ResNet-18 layout at width 16 with GroupNorm, fusion 448; 1,504,175 parameters with 6 objects
# (1,652,345 with the refiner); a 500-point float32 forward took 10 / 19 / 33 ms for one 80² / 160² / 240² crop
# on the project's 2-core CPU (~0.7 / 2.0 / 4.1 GFLOP), the paper configuration 66-160 / ~175 / ~240 ms.
_SMALL = dict(n_points=500, colour_range="0-1", backbone_width=16, backbone_norm="group", norm_groups=4,
              psp_channels=128, up_channels=(64, 32, 32), embed_dim=32, classifier=False, geometry_channels=(32, 64),
              global_channels=(128, 256), head_widths=(256, 128, 64), refiner_global=(128, 256), refiner_widths=(128, 64))


class ModelConfig(Section, path="model", error=ConfigError, json_schema_extra=lambda s: s.update(properties={
        "preset": {"enum": ["paper", "small"], "description": "the base the other keys override"}, **s["properties"]})):
    """The pose network, its attention module and the refiner. RGB crops are normalised with the ImageNet
    mean/std applied to values in ``colour_range``; widths and counts are positive integers."""
    _extra_keys = ("preset",)
    # task
    n_objects: int = Field(21, ge=1)
    n_points: int = Field(1000, ge=1)                # observed points sampled per object
    colour_range: Literal["0-255", "0-1"] = "0-255"   # "0-255": raw pixel values (as DenseFusion), "0-1": / 255
    focal_px: float = Field(0.0, ge=0, lt=1e5, description="0 = frames as they are, else pixels")   # fx of the training frames; other cameras' frames are resized to it (csa6d.rescale)
    # appearance branch: PSPNet on a dilated ResNet-18
    backbone_width: int = Field(64, ge=1)            # channels of the stem / layer1; layers 2-4 use 2x, 4x, 8x
    backbone_norm: Literal["none", "batch", "group"] = "none"   # none | batch | group (paper: none)
    norm_groups: int = Field(8, ge=1)                # groups of GroupNorm when backbone_norm == "group"
    psp_sizes: tuple[PositiveInt, ...] = Field((1, 2, 3, 6), min_length=1)   # pyramid pooling grid sizes
    psp_channels: int = Field(1024, ge=1)            # output channels of the PSP bottleneck
    up_channels: tuple[PositiveInt, ...] = Field((256, 64, 64), min_length=3, max_length=3)   # channels after each of the three x2 upsamplings
    embed_dim: int = Field(32, ge=1)                 # per-pixel appearance embedding
    psp_dropout: float = Field(0.3, ge=0, lt=1)
    up_dropout: float = Field(0.15, ge=0, lt=1)
    classifier: bool = True                          # PSPNet's auxiliary classifier: never used, but counted
    classifier_classes: int = Field(21, ge=1)
    classifier_width: int = Field(256, ge=1)
    # geometry branch and dense fusion
    geometry_channels: tuple[PositiveInt, ...] = Field((64, 128), min_length=2, max_length=2)   # per-point conv1 / conv2 (geometry and colour alike)
    global_channels: tuple[PositiveInt, ...] = Field((512, 1024), min_length=2, max_length=2)   # conv5 / conv6 before average pooling
    # attention on the fusion feature
    channel_attention: bool = True
    spatial_attention: bool = True
    reduction: int = Field(16, ge=1)                 # channel gate hidden width = fusion_dim // reduction
    spatial_kernel: int = Field(7, ge=1)             # Conv1d kernel over the point axis, odd (paper text: 1)
    spatial_relu: bool = False                       # ReLU after the spatial BatchNorm (paper text: yes)
    # heads (rotation, translation, confidence), hidden widths
    head_widths: tuple[PositiveInt, ...] = Field((640, 256, 128), min_length=1)
    # refiner (DenseFusion's PoseRefineNet)
    refiner: bool = False
    refiner_attention: bool = False                  # channel+spatial attention on the refiner's 2*(g1+g2) feature
    refiner_global: tuple[PositiveInt, ...] = Field((512, 1024), min_length=2, max_length=2)
    refiner_widths: tuple[PositiveInt, ...] = Field((512, 128), min_length=1)

    @model_validator(mode="before")
    @classmethod
    def _preset(cls, data: Any) -> Any:
        if not isinstance(data, dict) or "preset" not in data:
            return data
        if (name := data["preset"]) not in PRESETS:
            raise Invalid("preset", f"expected one of {', '.join(map(repr, PRESETS))}, got {name!r}")
        return {**(_SMALL if name == "small" else {}), **{k: v for k, v in data.items() if k != "preset"}}

    def __post_init__(self):
        self.check("spatial_kernel", self.spatial_kernel % 2 == 1, "an odd integer (same-length output)")
        self.check("reduction", self.fusion_dim // self.reduction >= 1,
                   f"an integer <= the fusion width {self.fusion_dim}")
        self.check("norm_groups", self.backbone_norm != "group" or self.backbone_width % self.norm_groups == 0,
                   f"a divisor of the backbone channels {self.backbone_width}")   # then of 2x, 4x, 8x too

    @property
    def fusion_dim(self) -> int:
        """Channels of the per-point fusion feature: [pf1, pf2, global] (1408 in the paper)."""
        return self.refiner_fusion_dim + self.global_channels[1]

    @property
    def refiner_fusion_dim(self) -> int:
        return 2 * sum(self.geometry_channels)

    @staticmethod
    def preset(name: str, **overrides: Any) -> "ModelConfig":
        """A named preset ("paper" or "small") with keyword overrides."""
        return ModelConfig.from_dict({"preset": name, **overrides})

    paper = staticmethod(lambda **overrides: ModelConfig.preset("paper", **overrides))   # DenseFusion's: 21 objects, 1000 points, no refiner
    small = staticmethod(lambda **overrides: ModelConfig.preset("small", **overrides))   # narrow (_SMALL): CPU training, the demo

    @staticmethod
    def from_toml(source, table: str | None = "model") -> "ModelConfig":
        """Read a TOML file (path) and build from ``[table]`` (or the whole document if None)."""
        doc = read_toml(source, ConfigError)
        if table is not None and table not in doc:
            raise ConfigError(f"{source}: no [{table}] table")
        return load(ModelConfig, source, doc=doc[table] if table else doc, path=table or "model")


PRESETS = {"paper": ModelConfig.paper, "small": ModelConfig.small}
