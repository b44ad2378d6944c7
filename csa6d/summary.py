"""Per-part parameter counts of a CSA6D model (what ``csa6d model summary`` prints)."""
from __future__ import annotations

from dataclasses import dataclass

from torch import nn

__all__ = ["PartCount", "count_parameters", "parameter_table", "format_parameter_table"]


@dataclass(frozen=True)
class PartCount:
    part: str
    parameters: int
    subtotal: bool = False   # a sum of the rows above it rather than a part of its own


def count_parameters(module: "nn.Module | None") -> int:
    """Number of parameters (not buffers) of a module; 0 for None."""
    return 0 if module is None else sum(p.numel() for p in module.parameters())


def parameter_table(model) -> list[PartCount]:
    """Rows for each part of a :class:`csa6d.network.CSA6D`, subtotals and the total."""
    pose = model.pose
    app = pose.appearance
    bb = app.backbone
    rows = [PartCount("appearance: ResNet-18 stem", count_parameters(bb.stem))]
    for i in range(1, 5):
        rows.append(PartCount(f"appearance: ResNet-18 layer{i}", count_parameters(getattr(bb, f"layer{i}"))))
    rows += [
        PartCount("appearance: pyramid pooling", count_parameters(app.psp)),
        PartCount("appearance: upsampling (3 stages)", count_parameters(app.up1) + count_parameters(app.up2)
                  + count_parameters(app.up3)),
        PartCount("appearance: embedding conv", count_parameters(app.final)),
        PartCount("appearance: classifier (unused)", count_parameters(app.classifier)),
        PartCount("PSPNet", count_parameters(app), subtotal=True),
        PartCount("geometry + dense fusion", count_parameters(pose.fusion)),
        PartCount("attention: channel block", count_parameters(pose.attention.channel)),
        PartCount("attention: spatial block", count_parameters(pose.attention.spatial)),
        PartCount("head: rotation", count_parameters(pose.heads.rotation)),
        PartCount("head: translation", count_parameters(pose.heads.translation)),
        PartCount("head: confidence", count_parameters(pose.heads.confidence)),
        PartCount("PoseNet", count_parameters(pose), subtotal=True),
        PartCount("refiner", count_parameters(model.refiner)),
        PartCount("total", count_parameters(model), subtotal=True),
    ]
    return rows


def format_parameter_table(rows: list[PartCount]) -> str:
    """Text table with thousands separators, e.g. ``total ... 23,624,227``."""
    width = max(len(r.part) for r in rows)
    nums = [f"{r.parameters:,}" for r in rows]
    nwidth = max(len(n) for n in nums)
    lines = [f"{'part':<{width}}  {'parameters':>{nwidth}}"]
    for r, n in zip(rows, nums):
        if r.subtotal:
            lines.append("-" * (width + 2 + nwidth))
        lines.append(f"{r.part:<{width}}  {n:>{nwidth}}")
    return "\n".join(lines)
