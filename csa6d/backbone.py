"""Appearance branch: PSPNet on a dilated ResNet-18 producing a per-pixel embedding.

Layout of the DenseFusion reference (see docs/csa6d-architecture.md): bias-free basic blocks,
no normalisation layers in the paper configuration, output stride 8 (layers 3 and 4 keep the
resolution and dilate their second block by 2 and 4), pyramid pooling over 1/2/3/6 grids,
three x2 bilinear upsamplings back to the crop size and a 1x1 conv to ``embed_dim``
channels followed by a log-softmax over channels.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["BasicBlock", "DilatedResNet18", "PyramidPooling", "UpsampleBlock", "PSPNet"]


def _norm(kind: str, channels: int, groups: int) -> nn.Module:
    if kind == "none":
        return nn.Identity()
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(groups, channels)
    raise ValueError(f"norm {kind!r}: expected none, batch or group")


class BasicBlock(nn.Module):
    """conv3x3 -> norm -> ReLU -> conv3x3 -> norm (+ shortcut) -> ReLU, bias-free convs."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1, dilation: int = 1,
                 norm: str = "none", groups: int = 8):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.norm1 = _norm(norm, out_channels, groups)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.norm2 = _norm(norm, out_channels, groups)
        self.shortcut = None
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride, bias=False),
                                          _norm(norm, out_channels, groups))

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.shortcut is None else self.shortcut(x)
        y = F.relu(self.norm1(self.conv1(x)))
        y = self.norm2(self.conv2(y))
        return F.relu(y + identity)


class DilatedResNet18(nn.Module):
    """ResNet-18 with output stride 8: (B, 3, H, W) -> (B, 8*width, H/8, W/8)."""

    def __init__(self, width: int = 64, norm: str = "none", groups: int = 8):
        super().__init__()
        w = width
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, padding=3, bias=False), _norm(norm, w, groups),
                                  nn.ReLU(inplace=True), nn.MaxPool2d(3, 2, padding=1))
        self.layer1 = self._stage(w, w, stride=1, dilation=1, norm=norm, groups=groups)
        self.layer2 = self._stage(w, 2 * w, stride=2, dilation=1, norm=norm, groups=groups)
        self.layer3 = self._stage(2 * w, 4 * w, stride=1, dilation=2, norm=norm, groups=groups)
        self.layer4 = self._stage(4 * w, 8 * w, stride=1, dilation=4, norm=norm, groups=groups)
        self.out_channels = 8 * w

    @staticmethod
    def _stage(in_channels: int, out_channels: int, stride: int, dilation: int, norm: str, groups: int) -> nn.Sequential:
        # The first block strides / changes width without dilation; the second one dilates.
        return nn.Sequential(BasicBlock(in_channels, out_channels, stride, 1, norm, groups),
                             BasicBlock(out_channels, out_channels, 1, dilation, norm, groups))

    def forward(self, x: Tensor) -> Tensor:
        x = self.stem(x)
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x)


class PyramidPooling(nn.Module):
    """Average-pool to each grid size, 1x1 conv (no bias), resize back, concat with the input,
    1x1 conv (+bias) to ``out_channels`` and ReLU."""

    def __init__(self, channels: int, out_channels: int, sizes: tuple = (1, 2, 3, 6)):
        super().__init__()
        self.stages = nn.ModuleList(nn.Sequential(nn.AdaptiveAvgPool2d(s), nn.Conv2d(channels, channels, 1, bias=False))
                                    for s in sizes)
        self.bottleneck = nn.Conv2d(channels * (len(sizes) + 1), out_channels, 1)

    def forward(self, x: Tensor) -> Tensor:
        size = x.shape[-2:]
        priors = [F.interpolate(stage(x), size=size, mode="bilinear", align_corners=False) for stage in self.stages]
        return F.relu(self.bottleneck(torch.cat(priors + [x], dim=1)))


class UpsampleBlock(nn.Module):
    """Bilinear x2, conv3x3 (+bias), PReLU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 3, padding=1)
        self.act = nn.PReLU()

    def forward(self, x: Tensor) -> Tensor:
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        return self.act(self.conv(x))


class PSPNet(nn.Module):
    """(B, 3, H, W) normalised RGB crop, H and W multiples of 8 -> (B, embed_dim, H, W)
    per-pixel log-probability embedding.

    ``classifier`` is PSPNet's auxiliary classification head; the reference builds it but never
    calls it. It is kept (and counted) only so the paper configuration has the paper's count.
    """

    def __init__(self, width: int = 64, norm: str = "none", groups: int = 8, psp_sizes: tuple = (1, 2, 3, 6),
                 psp_channels: int = 1024, up_channels: tuple = (256, 64, 64), embed_dim: int = 32,
                 psp_dropout: float = 0.3, up_dropout: float = 0.15, classifier: bool = True,
                 classifier_width: int = 256, classifier_classes: int = 21, channels_last: bool = True):
        super().__init__()
        self.channels_last = channels_last
        self.backbone = DilatedResNet18(width, norm, groups)
        c = self.backbone.out_channels
        self.psp = PyramidPooling(c, psp_channels, psp_sizes)
        self.drop_psp = nn.Dropout2d(psp_dropout)
        self.up1 = UpsampleBlock(psp_channels, up_channels[0])
        self.up2 = UpsampleBlock(up_channels[0], up_channels[1])
        self.up3 = UpsampleBlock(up_channels[1], up_channels[2])
        self.drop_up = nn.Dropout2d(up_dropout)
        self.final = nn.Conv2d(up_channels[2], embed_dim, 1)
        self.classifier = None
        if classifier:
            self.classifier = nn.Sequential(nn.Linear(4 * width, classifier_width), nn.ReLU(inplace=True),
                                            nn.Linear(classifier_width, classifier_classes))

    def _half(self, rgb: Tensor) -> Tensor:
        """Everything before the last upsampling: (B, C, H/2, W/2)."""
        if self.channels_last:  # oneDNN's NHWC convolutions: 1.2x (160²) to 1.8x (240²) faster on CPU
            rgb = rgb.contiguous(memory_format=torch.channels_last)
        x = self.drop_psp(self.psp(self.backbone(rgb)))
        x = self.drop_up(self.up1(x))
        return self.drop_up(self.up2(x))

    def forward(self, rgb: Tensor) -> Tensor:
        _check_crop(rgb)
        return F.log_softmax(self.final(self.up3(self._half(rgb))), dim=1)

    def freeze_for_inference(self, example: Tensor) -> None:
        """Trace and freeze (TorchScript) everything before the last upsampling for inference
        in float32 on ``example``'s device, used by :meth:`at` while the module is in eval
        mode and fed float32 on that device (any crop size; 11 % less time per frame for the
        demo network on CPU, the same outputs). Leaves the module in eval mode, its convolution
        weights channels-last when its inputs are. Kept outside its
        registered children: parameters, state dict and counts are unchanged. The frozen graph
        uses the module's weight tensors, but what freezing folds into constants would not follow
        later changes, so ``train()`` and loading a state dict drop it (call this again after
        changing the weights otherwise)."""
        import warnings
        self.eval()
        if self.channels_last:      # weights in the inputs' layout: oneDNN and the native convolutions
            self.to(memory_format=torch.channels_last)      # otherwise reorder them at every call (5 % of a frame)
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")         # TracerWarnings: no shape-dependent branches are left in _half
            frozen = torch.jit.freeze(torch.jit.trace(_Half(self).eval(), example, check_trace=False))
        object.__setattr__(self, "_frozen_half", (frozen, example.device))

    def train(self, mode: bool = True) -> "PSPNet":
        if mode:                            # training changes the weights: the frozen copy is stale
            self.__dict__.pop("_frozen_half", None)
        return super().train(mode)

    def _load_from_state_dict(self, *args, **kwargs):
        self.__dict__.pop("_frozen_half", None)      # new weights: the frozen copy is stale
        return super()._load_from_state_dict(*args, **kwargs)

    def at(self, rgb: Tensor, choose: Tensor) -> Tensor:
        """The embedding at chosen pixels only: (B, 3, H, W), (B, N) flat pixel indices
        (row * W + col) -> (B, embed_dim, N), equal to ``forward(rgb)`` gathered at ``choose``
        up to rounding. The last upsampling block's 3x3 conv, the 1x1 embedding conv and the
        log-softmax are per pixel (the conv over its 3x3 neighbourhood), so they run on the N
        pixels instead of all H x W: at 160² crops and 500 points a third of the branch's time."""
        _check_crop(rgb)
        frozen = self.__dict__.get("_frozen_half")
        if frozen is not None and not self.training and rgb.dtype == torch.float32 and rgb.device == frozen[1] \
                and not _autocast_on(rgb.device.type):
            half = frozen[0](rgb)
        else:
            half = self._half(rgb)
        u = F.interpolate(half, scale_factor=2, mode="bilinear", align_corners=False)
        b, c, h, w = u.shape
        if choose.shape[0] != b:
            raise ValueError(f"{b} crops but {choose.shape[0]} rows of choose")
        if int(choose.min()) < 0 or int(choose.max()) >= h * w:
            raise ValueError(f"choose holds pixel indices outside a {h}x{w} crop")
        flat = u.permute(0, 2, 3, 1).reshape(b, h * w, c)       # a view for channels-last maps
        n = choose.shape[1]
        d = torch.arange(-1, 2, device=u.device)
        row = (choose // w).unsqueeze(2) + d.repeat_interleave(3)      # (B, N, 9): the 3x3 neighbourhood, row-major
        col = (choose % w).unsqueeze(2) + d.repeat(3)
        inside = ((row >= 0) & (row < h) & (col >= 0) & (col < w)).unsqueeze(3).to(u.dtype)   # else the conv's zero padding
        idx = (row.clamp(0, h - 1) * w + col.clamp(0, w - 1)).reshape(b, n * 9, 1).expand(-1, -1, c)
        patches = (torch.gather(flat, 1, idx).reshape(b, n, 9, c) * inside).reshape(b, n, 9 * c)
        conv = self.up3.conv
        weight = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, 9 * c)       # (Cout, 3, 3, C) as patches
        x = self.up3.act(F.linear(patches, weight, conv.bias).transpose(1, 2))           # (B, Cout, N)
        return F.log_softmax(F.conv1d(x, self.final.weight[:, :, :, 0], self.final.bias), dim=1)


def _autocast_on(device_type: str) -> bool:
    try:
        return bool(torch.is_autocast_enabled(device_type))
    except TypeError:                  # torch < 2.4: no device argument
        return bool(torch.is_autocast_cpu_enabled() if device_type == "cpu" else torch.is_autocast_enabled())


def _check_crop(rgb: Tensor) -> None:
    if rgb.shape[-1] % 8 or rgb.shape[-2] % 8:
        raise ValueError(f"crop size {tuple(rgb.shape[-2:])} is not a multiple of 8")


class _Half(nn.Module):
    """PSPNet._half as a module's forward (what :meth:`PSPNet.freeze_for_inference` traces)."""

    def __init__(self, net: "PSPNet"):
        super().__init__()
        self.net = net

    def forward(self, rgb: Tensor) -> Tensor:
        return self.net._half(rgb)
