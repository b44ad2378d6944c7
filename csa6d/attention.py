"""CBAM-style channel and spatial attention on a per-point feature (B, C, N) — the CSA6D module.

Channel gate: average- and max-pool over the N points, a shared MLP C -> C/r -> C (with bias)
on both, sum, sigmoid -> one weight per channel. Spatial gate: mean and max over the channels
(B, 2, N), Conv1d 2 -> 1 (no bias, kernel k, same padding), BatchNorm1d(1), optional ReLU,
sigmoid -> one weight per point. The module applies the channel gate, then the spatial gate,
each multiplying its map into the feature (F' = Mc(F) * F, F'' = Ms(F') * F').
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["ChannelGate", "SpatialGate", "AttentionModule"]


class ChannelGate(nn.Module):
    def __init__(self, channels: int, reduction: int = 16):
        super().__init__()
        hidden = channels // reduction
        if hidden < 1:
            raise ValueError(f"reduction {reduction} too large for {channels} channels")
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels))

    def weights(self, x: Tensor) -> Tensor:
        """(B, C, N) -> (B, C, 1) channel weights in (0, 1)."""
        return self.weights_from_pooled(x.mean(dim=2), x.amax(dim=2)).unsqueeze(2)

    def weights_from_pooled(self, avg: Tensor, max_: Tensor) -> Tensor:
        """Average- and max-pooled features (B, C) -> (B, C) channel weights."""
        return torch.sigmoid(self.mlp(avg) + self.mlp(max_))

    def forward(self, x: Tensor) -> Tensor:
        return x * self.weights(x)


class SpatialGate(nn.Module):
    def __init__(self, kernel_size: int = 7, relu: bool = False):
        super().__init__()
        if kernel_size % 2 == 0:
            raise ValueError(f"kernel_size must be odd, got {kernel_size}")
        self.conv = nn.Conv1d(2, 1, kernel_size, padding=kernel_size // 2, bias=False)
        self.norm = nn.BatchNorm1d(1)
        self.relu = relu

    def weights(self, x: Tensor) -> Tensor:
        """(B, C, N) -> (B, 1, N) per-point weights in (0, 1)."""
        return self.weights_from_stats(x.mean(dim=1), x.amax(dim=1))

    def weights_from_stats(self, mean: Tensor, max_: Tensor) -> Tensor:
        """Per-point channel mean and max (B, N) -> (B, 1, N) per-point weights."""
        s = self.norm(self.conv(torch.stack([mean, max_], dim=1)))
        if self.relu:
            s = torch.relu(s)
        return torch.sigmoid(s)

    def forward(self, x: Tensor) -> Tensor:
        return x * self.weights(x)


class AttentionModule(nn.Module):
    """Channel then spatial gate; either may be switched off (then it is an identity)."""

    def __init__(self, channels: int, channel: bool = True, spatial: bool = True, reduction: int = 16,
                 kernel_size: int = 7, relu: bool = False):
        super().__init__()
        self.channel = ChannelGate(channels, reduction) if channel else None
        self.spatial = SpatialGate(kernel_size, relu) if spatial else None

    def forward(self, x: Tensor) -> Tensor:
        if self.channel is not None:
            x = self.channel(x)
        if self.spatial is not None:
            x = self.spatial(x)
        return x
