"""The CSA6D pose network: appearance + geometry dense fusion, attention, three heads, refiner.

Shapes (B samples, N observed points, E embedding channels, O objects):

* ``rgb``: (B, 3, H, W) normalised crops (H, W multiples of 8), or a list of (3, Hi, Wi)
  crops of different sizes — these are grouped by size and each group runs through the
  appearance branch as one batch, so results equal per-sample forwards (no padding, which
  would change the pyramid pooling).
* ``points``: (B, N, 3) observed points, metres, camera frame.
* ``choose``: (B, N) int64 indices into each crop's flattened H*W pixel grid.
* ``obj``: (B,) int64 object slot (position in the model's catalogue order, 0-based); each
  sample's head outputs are gathered at its own slot.

Outputs are :class:`PoseOutput`: per-point unit quaternions (w, x, y, z) and translations
T_i = p_i + offset_i (metres, camera frame) of T_cam_obj, and confidences in (0, 1).
"""
from __future__ import annotations

from typing import NamedTuple, Sequence, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .attention import AttentionModule
from .backbone import PSPNet
from .config import ModelConfig
from .rotations import normalise_quat

__all__ = ["PoseOutput", "DenseFusionFeature", "PoseHeads", "PoseNet", "PoseRefiner", "CSA6D", "build_model"]

Crops = Union[Tensor, Sequence[Tensor]]


class PoseOutput(NamedTuple):
    quat_wxyz: Tensor   # (B, N, 4) unit quaternions of R_cam_obj per point
    trans: Tensor       # (B, N, 3) t_cam_obj per point, metres (point + predicted offset)
    conf: Tensor        # (B, N) confidence in (0, 1)
    emb: Tensor         # (B, E, N) appearance embedding at the points (input of the refiner)


def _conv1d_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(cin, cout, 1), nn.ReLU(inplace=True))


class DenseFusionFeature(nn.Module):
    """Per-point fusion of geometry (3 -> g1 -> g2) and colour (E -> g1 -> g2) features with a
    global feature (conv 2*g2 -> c5 -> c6, averaged over the points and repeated):
    (B, 3, N), (B, E, N) -> (B, 2*g1 + 2*g2 + c6, N)."""

    def __init__(self, embed_dim: int = 32, geometry: tuple = (64, 128), global_: tuple = (512, 1024)):
        super().__init__()
        g1, g2 = geometry
        self.geo1 = nn.Conv1d(3, g1, 1)
        self.col1 = nn.Conv1d(embed_dim, g1, 1)
        self.geo2 = nn.Conv1d(g1, g2, 1)
        self.col2 = nn.Conv1d(g1, g2, 1)
        self.global1 = nn.Conv1d(2 * g2, global_[0], 1)
        self.global2 = nn.Conv1d(global_[0], global_[1], 1)

    def forward(self, points: Tensor, emb: Tensor) -> Tensor:
        local, g = self.parts(points, emb)
        return torch.cat([local, g.unsqueeze(2).expand(-1, -1, points.shape[2])], dim=1)

    def parts(self, points: Tensor, emb: Tensor) -> tuple[Tensor, Tensor]:
        """The per-point part [pf1, pf2] (B, 2*g1 + 2*g2, N) and the global vector (B, c6)."""
        x, e = F.relu(self.geo1(points)), F.relu(self.col1(emb))
        pf1 = torch.cat([x, e], dim=1)
        x, e = F.relu(self.geo2(x)), F.relu(self.col2(e))
        pf2 = torch.cat([x, e], dim=1)
        g = F.relu(self.global2(F.relu(self.global1(pf2))))
        return torch.cat([pf1, pf2], dim=1), g.mean(dim=2)


def _head(cin: int, widths: Sequence[int], cout: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for w in widths:
        layers += [nn.Conv1d(cin, w, 1), nn.ReLU(inplace=True)]
        cin = w
    layers.append(nn.Conv1d(cin, cout, 1))
    return nn.Sequential(*layers)


class PoseHeads(nn.Module):
    """Rotation (4), translation (3) and confidence (1) branches, each for all objects."""

    def __init__(self, channels: int, widths: Sequence[int], n_objects: int):
        super().__init__()
        self.n_objects = n_objects
        self.rotation = _head(channels, widths, 4 * n_objects)
        self.translation = _head(channels, widths, 3 * n_objects)
        self.confidence = _head(channels, widths, n_objects)

    def forward(self, feat: Tensor, obj: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """(B, C, N), (B,) -> raw quaternion (B, N, 4), offset (B, N, 3), logit (B, N)."""
        b, _, n = feat.shape
        rows = torch.arange(b, device=feat.device)
        r = self.rotation(feat).view(b, self.n_objects, 4, n)[rows, obj]
        t = self.translation(feat).view(b, self.n_objects, 3, n)[rows, obj]
        c = self.confidence(feat).view(b, self.n_objects, n)[rows, obj]
        return r.transpose(1, 2), t.transpose(1, 2), c

    def forward_factorised(self, local: Tensor, g: Tensor, s: Tensor | None, obj: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Same result as ``forward(s * [local, g repeated])`` without repeating g per point.

        local (B, Cl, N), g (B, Cg) (channel weights already applied), s (B, 1, N) spatial
        weights or None. The first layer of each branch splits as W_l·local_i + W_g·g, so the
        global part (1024 of 1408 input channels in the paper) is computed once per sample.
        """
        b, cl, n = local.shape
        rows = torch.arange(b, device=local.device)
        outs = []
        for branch, k in ((self.rotation, 4), (self.translation, 3), (self.confidence, 1)):
            first = branch[0]
            w = first.weight[:, :, 0]
            h = F.conv1d(local, w[:, :cl, None]) + (g @ w[:, cl:].T).unsqueeze(2)
            if s is not None:
                h = h * s
            h = branch[1:](h + first.bias[None, :, None])
            outs.append(h.view(b, self.n_objects, k, n)[rows, obj])
        r, t, c = outs
        return r.transpose(1, 2), t.transpose(1, 2), c[:, 0]


class PoseNet(nn.Module):
    """The per-point pose estimator (DenseFusion's PoseNet plus the CSA6D attention module)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.n_objects = cfg.n_objects
        self.appearance = PSPNet(cfg.backbone_width, cfg.backbone_norm, cfg.norm_groups, cfg.psp_sizes,
                                 cfg.psp_channels, cfg.up_channels, cfg.embed_dim, cfg.psp_dropout, cfg.up_dropout,
                                 cfg.classifier, cfg.classifier_width, cfg.classifier_classes)
        self.fusion = DenseFusionFeature(cfg.embed_dim, cfg.geometry_channels, cfg.global_channels)
        self.attention = AttentionModule(cfg.fusion_dim, cfg.channel_attention, cfg.spatial_attention,
                                         cfg.reduction, cfg.spatial_kernel, cfg.spatial_relu)
        self.heads = PoseHeads(cfg.fusion_dim, cfg.head_widths, cfg.n_objects)
        self.factorised = True

    def embed(self, rgb: Crops, choose: Tensor) -> Tensor:
        """Appearance embedding gathered at the chosen pixels: -> (B, E, N).

        A list of crops is grouped by size; each group is one batched appearance forward.
        """
        if isinstance(rgb, Tensor):
            return self.appearance.at(rgb, choose)
        if len(rgb) != choose.shape[0]:
            raise ValueError(f"{len(rgb)} crops but {choose.shape[0]} rows of choose")
        groups: dict[tuple, list[int]] = {}
        for i, crop in enumerate(rgb):
            groups.setdefault(tuple(crop.shape), []).append(i)
        parts, order = [], []
        for idx in groups.values():
            parts.append(self.appearance.at(torch.stack([rgb[i] for i in idx]), choose[idx]))
            order += idx
        out = torch.cat(parts, dim=0)
        inverse = torch.empty(len(order), dtype=torch.long, device=out.device)
        inverse[torch.as_tensor(order, device=out.device)] = torch.arange(len(order), device=out.device)
        return out[inverse]

    def predict(self, emb: Tensor, points: Tensor, obj: Tensor) -> PoseOutput:
        """Heads on gathered embeddings (B, E, N) and points (B, N, 3) for slots obj (B,).

        Uses :meth:`predict_factorised` when ``self.factorised`` (the default), else the
        literal :meth:`predict_reference`; both give the same result up to rounding.
        """
        if self.factorised:
            return self.predict_factorised(emb, points, obj)
        return self.predict_reference(emb, points, obj)

    def predict_reference(self, emb: Tensor, points: Tensor, obj: Tensor) -> PoseOutput:
        """Literal order: fusion feature (B, 1408, N) -> attention -> heads."""
        feat = self.attention(self.fusion(points.transpose(1, 2), emb))
        r, t, c = self.heads(feat, obj)
        return PoseOutput(normalise_quat(r), points + t, torch.sigmoid(c), emb)

    def predict_factorised(self, emb: Tensor, points: Tensor, obj: Tensor) -> PoseOutput:
        """As :meth:`predict_reference`, exploiting that the global part of the fusion feature
        is the same at every point: the channel gate scales it per sample, the spatial gate
        scales whole points, so its share of each head's first layer is one matrix-vector
        product per sample instead of per point (about a third fewer FLOPs at 80² crops)."""
        local, g = self.fusion.parts(points.transpose(1, 2), emb)
        att = self.attention
        if att.channel is not None:
            cw = att.channel.weights_from_pooled(torch.cat([local.mean(dim=2), g], dim=1),
                                                 torch.cat([local.amax(dim=2), g], dim=1))
            cl = local.shape[1]
            local, g = local * cw[:, :cl, None], g * cw[:, cl:]
        s = None
        if att.spatial is not None:
            channels = local.shape[1] + g.shape[1]
            mean = (local.sum(dim=1) + g.sum(dim=1, keepdim=True)) / channels
            max_ = torch.maximum(local.amax(dim=1), g.amax(dim=1, keepdim=True))
            s = att.spatial.weights_from_stats(mean, max_)
        r, t, c = self.heads.forward_factorised(local, g, s, obj)
        return PoseOutput(normalise_quat(r), points + t, torch.sigmoid(c), emb)

    def forward(self, rgb: Crops, points: Tensor, choose: Tensor, obj: Tensor) -> PoseOutput:
        return self.predict(self.embed(rgb, choose), points, obj)


class PoseRefiner(nn.Module):
    """DenseFusion's PoseRefineNet: a residual pose from points in the current estimate's frame.

    forward(points (B, N, 3) in the frame of the current estimate (metres), emb (B, E, N),
    obj (B,)) -> (quat_wxyz (B, 4) unit, t (B, 3) metres) of T_est_new, so that the refined
    pose is T_cam_obj = T_cam_est @ T_est_new.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.n_objects = cfg.n_objects
        g1, g2 = cfg.geometry_channels
        c5, c6 = cfg.refiner_global
        self.geo1 = nn.Conv1d(3, g1, 1)
        self.col1 = nn.Conv1d(cfg.embed_dim, g1, 1)
        self.geo2 = nn.Conv1d(g1, g2, 1)
        self.col2 = nn.Conv1d(g1, g2, 1)
        self.attention = None
        if cfg.refiner_attention:
            self.attention = AttentionModule(cfg.refiner_fusion_dim, cfg.channel_attention, cfg.spatial_attention,
                                             cfg.reduction, cfg.spatial_kernel, cfg.spatial_relu)
        self.global1 = nn.Conv1d(cfg.refiner_fusion_dim, c5, 1)
        self.global2 = nn.Conv1d(c5, c6, 1)
        self.rotation = self._mlp(c6, cfg.refiner_widths, 4 * cfg.n_objects)
        self.translation = self._mlp(c6, cfg.refiner_widths, 3 * cfg.n_objects)

    @staticmethod
    def _mlp(cin: int, widths: Sequence[int], cout: int) -> nn.Sequential:
        layers: list[nn.Module] = []
        for w in widths:
            layers += [nn.Linear(cin, w), nn.ReLU(inplace=True)]
            cin = w
        layers.append(nn.Linear(cin, cout))
        return nn.Sequential(*layers)

    def forward(self, points: Tensor, emb: Tensor, obj: Tensor) -> tuple[Tensor, Tensor]:
        x, e = F.relu(self.geo1(points.transpose(1, 2))), F.relu(self.col1(emb))
        pf1 = torch.cat([x, e], dim=1)
        x, e = F.relu(self.geo2(x)), F.relu(self.col2(e))
        feat = torch.cat([pf1, x, e], dim=1)
        if self.attention is not None:
            feat = self.attention(feat)
        g = F.relu(self.global2(F.relu(self.global1(feat)))).mean(dim=2)
        b = g.shape[0]
        rows = torch.arange(b, device=g.device)
        r = self.rotation(g).view(b, self.n_objects, 4)[rows, obj]
        t = self.translation(g).view(b, self.n_objects, 3)[rows, obj]
        return normalise_quat(r), t


class CSA6D(nn.Module):
    """The whole model: ``pose`` (:class:`PoseNet`) and optionally ``refiner``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.config = cfg
        self.pose = PoseNet(cfg)
        self.refiner = PoseRefiner(cfg) if cfg.refiner else None

    def forward(self, rgb: Crops, points: Tensor, choose: Tensor, obj: Tensor) -> PoseOutput:
        return self.pose(rgb, points, choose, obj)

    def refine(self, points_est: Tensor, emb: Tensor, obj: Tensor) -> tuple[Tensor, Tensor]:
        if self.refiner is None:
            raise RuntimeError("this model has no refiner")
        return self.refiner(points_est, emb, obj)


def build_model(cfg: ModelConfig) -> CSA6D:
    """Build a randomly initialised :class:`CSA6D` from a config."""
    return CSA6D(cfg)
