"""DepthNet and PoseNet of Yang et al. 2022 (Sec. 3.3, Fig. 4), Monodepth2-shaped.

* DepthNet: encoder-decoder with skip connections; a 3x3 convolution and a sigmoid give a
  disparity map at four scales (1, 1/2, 1/4, 1/8 of the input).
* PoseNet: two frames stacked on the channel axis -> encoder -> three convolutions -> 6 numbers,
  a rotation vector (axis * angle, radians) and a translation (units of the depth).

Two encoders: ``"mnv4"`` (the project's MobileNetV4-Conv-S style :class:`uwdepth.refine.blocks.Encoder`,
about 1.3 M parameters at width 1, what CPU training uses) and ``"resnet18"`` (the paper's backbone
shape, ResNet-18 basic blocks [2, 2, 2, 2], 64-512 channels, plain torch code; random
initialisation, since ImageNet weights cannot be downloaded here). The decoder is built from
:class:`uwdepth.refine.blocks.UpBlock`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

#: Monodepth2's input normalisation (ImageNet-like mean/std of its training images); kept inside
#: the model so that callers pass plain RGB in [0, 1].
_MEAN = 0.45
_STD = 0.225
#: Pose outputs are scaled down so that a freshly initialised PoseNet predicts near-identity motion
#: (Monodepth2 / SfMLearner use the same 0.01).
_POSE_SCALE = 0.01

from ..blocks import ConvBN, Encoder as MNv4Encoder, UpBlock

ENCODERS = ("mnv4", "resnet18")
_RESNET18_CHANNELS = (64, 64, 128, 256, 512)


@dataclass
class DepthNetConfig:
    """Architecture and disparity-to-depth mapping of :class:`DepthNet`.

    ``min_depth`` / ``max_depth`` bound the depth the sigmoid disparity can express
    (depth = 1 / (1/max + (1/min - 1/max) * sigmoid)); they are in the (unknown) units of the
    self-supervised scale, Monodepth2's 0.1 and 100. ``init_depth`` sets the disparity heads' bias
    so that an untrained net predicts that depth (None: zero bias, sigmoid 0.5, depth ~0.2, at
    the near end of the range, where training from scratch tends to pin the depth at min_depth).
    """

    encoder: str = "mnv4"
    width: float = 1.0
    decoder_channels: tuple = (16, 32, 48, 64, 96)
    min_depth: float = 0.1
    max_depth: float = 100.0
    scales: int = 4
    init_depth: float | None = None

    def __post_init__(self):
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder {self.encoder!r}: choose from {', '.join(ENCODERS)}")
        self.decoder_channels = tuple(self.decoder_channels)
        if len(self.decoder_channels) != 5:
            raise ValueError(f"decoder_channels needs 5 entries, got {self.decoder_channels}")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if not 1 <= self.scales <= 4:
            raise ValueError(f"scales must be 1..4, got {self.scales}")
        if self.init_depth is not None and not self.min_depth < self.init_depth < self.max_depth:
            raise ValueError(f"init_depth must lie in (min_depth, max_depth), got {self.init_depth}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["decoder_channels"] = list(self.decoder_channels)
        return d


def disp_to_depth(disp: torch.Tensor, *, min_depth: float, max_depth: float) -> torch.Tensor:
    """Sigmoid output in [0, 1] -> depth in [min_depth, max_depth] (Monodepth2's mapping; larger = farther)."""
    lo, hi = 1.0 / max_depth, 1.0 / min_depth
    return 1.0 / (lo + (hi - lo) * disp)


def _conv_bn(cin: int, cout: int, k: int, stride: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False),
                         nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Basic(nn.Module):
    """ResNet basic block (He et al. 2016)."""

    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.c1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.b1 = nn.BatchNorm2d(cout)
        self.c2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.b2 = nn.BatchNorm2d(cout)
        self.skip = None
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = self.b2(self.c2(F.relu(self.b1(self.c1(x)), inplace=True)))
        return F.relu(y + (x if self.skip is None else self.skip(x)), inplace=True)


class ResNet18Encoder(nn.Module):
    """ResNet-18 feature pyramid (7x7/2 stem, max-pool, four stages of two basic blocks).

    ``forward(x)`` returns five maps at strides 2, 4, 8, 16, 32; ``channels`` lists their widths.
    """

    def __init__(self, in_channels: int = 3):
        super().__init__()
        ch = _RESNET18_CHANNELS
        self.channels = list(ch)
        self.stem = _conv_bn(in_channels, ch[0], 7, 2)
        self.pool = nn.MaxPool2d(3, 2, 1)
        self.stages = nn.ModuleList(
            nn.Sequential(_Basic(ch[i - 1], ch[i], 1 if i == 1 else 2), _Basic(ch[i], ch[i], 1))
            for i in range(1, 5))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        feats = [self.stem(x)]
        y = self.pool(feats[0])
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        return feats


def make_encoder(kind: str, in_channels: int, *, width: float = 1.0) -> nn.Module:
    """Encoder returning five feature maps at strides 2..32 and exposing ``.channels``."""
    if kind == "mnv4":
        return MNv4Encoder(in_channels, width=width)
    if kind == "resnet18":
        return ResNet18Encoder(in_channels)
    raise ValueError(f"encoder {kind!r}: choose from {', '.join(ENCODERS)}")

class DepthNet(nn.Module):
    """Raw RGB (B, 3, H, W) in [0, 1] -> disparity (sigmoid) at ``config.scales`` scales.

    ``forward`` returns a list, finest first: ``disp[s]`` is (B, 1, H / 2^s, W / 2^s) in (0, 1),
    larger = nearer. H and W must be multiples of 32. Use :func:`disp_to_depth` for depth.
    """

    def __init__(self, config: DepthNetConfig | None = None):
        super().__init__()
        self.config = c = config or DepthNetConfig()
        self.encoder = make_encoder(c.encoder, 3, width=c.width)
        enc, dec = self.encoder.channels, c.decoder_channels
        self.bottleneck = ConvBN(enc[4], dec[4], 1)
        # up[k] goes from scale 5-k to 4-k (scale s = stride 2^s) with the encoder skip at that
        # stride; scale 0 (full resolution) has no skip. Level s has dec[s] channels.
        self.up = nn.ModuleList(
            UpBlock(dec[4] if k == 0 else dec[5 - k], enc[3 - k], dec[4 - k], conv="full") for k in range(4))
        self.final = nn.Sequential(ConvBN(dec[1], dec[0], 3), ConvBN(dec[0], dec[0], 3))
        # head for scale s (stride 2^s) reads the decoder level at that stride
        self.heads = nn.ModuleList(
            nn.Sequential(nn.ReflectionPad2d(1), nn.Conv2d(dec[s], 1, 3)) for s in range(c.scales))
        if c.init_depth is not None:
            lo, hi = 1.0 / c.max_depth, 1.0 / c.min_depth
            d0 = (1.0 / c.init_depth - lo) / (hi - lo)
            for head in self.heads:
                nn.init.constant_(head[1].bias, math.log(d0 / (1.0 - d0)))

    def forward(self, rgb: torch.Tensor) -> list[torch.Tensor]:
        if rgb.ndim != 4 or rgb.shape[1] != 3:
            raise ValueError(f"DepthNet: expected (B, 3, H, W), got {tuple(rgb.shape)}")
        if rgb.shape[2] % 32 or rgb.shape[3] % 32:
            raise ValueError(f"DepthNet: H and W must be multiples of 32, got {tuple(rgb.shape[2:])}")
        feats = self.encoder((rgb - _MEAN) / _STD)
        x = self.bottleneck(feats[4])
        levels = {}
        for k, up in enumerate(self.up):
            x = up(x, feats[3 - k])
            levels[4 - k] = x
        x = self.final(F.interpolate(x, size=rgb.shape[-2:], mode="bilinear", align_corners=False))
        levels[0] = x
        return [torch.sigmoid(self.heads[s](levels[s])) for s in range(self.config.scales)]

    def depth(self, rgb: torch.Tensor) -> torch.Tensor:
        """Full-resolution depth (B, 1, H, W), larger = farther, self-supervised (unknown) scale."""
        c = self.config
        return disp_to_depth(self.forward(rgb)[0], min_depth=c.min_depth, max_depth=c.max_depth)


@dataclass
class PoseNetConfig:
    """PoseNet architecture: encoder kind and the width of its three-convolution head."""

    encoder: str = "mnv4"
    width: float = 1.0
    head_channels: int = 128

    def __post_init__(self):
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder {self.encoder!r}: choose from {', '.join(ENCODERS)}")

    def to_dict(self) -> dict:
        return asdict(self)


class PoseNet(nn.Module):
    """Two frames -> relative camera motion (Yang et al. 2022, Fig. 4(b)).

    ``forward(target, source)`` takes two (B, 3, H, W) RGB frames in [0, 1] and returns
    ``(axis_angle, translation)``, each (B, 3), describing ``T_{t->s}`` (target camera frame ->
    source camera frame; build it with :func:`uwdepth.refine.ssl.geometry.pose_to_matrix`).
    """

    def __init__(self, config: PoseNetConfig | None = None):
        super().__init__()
        self.config = config or PoseNetConfig()
        self.encoder = make_encoder(self.config.encoder, 6, width=self.config.width)
        c, h = self.encoder.channels[4], self.config.head_channels
        self.head = nn.Sequential(
            nn.Conv2d(c, h, 1), nn.ReLU(inplace=True),
            nn.Conv2d(h, h, 3, 1, 1), nn.ReLU(inplace=True),
            nn.Conv2d(h, h, 3, 1, 1), nn.ReLU(inplace=True),
            nn.Conv2d(h, 6, 1))

    def forward(self, target: torch.Tensor, source: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if target.shape != source.shape or target.ndim != 4 or target.shape[1] != 3:
            raise ValueError(f"PoseNet: expected two equal (B, 3, H, W), got {tuple(target.shape)}, {tuple(source.shape)}")
        x = (torch.cat([target, source], 1) - _MEAN) / _STD
        p = _POSE_SCALE * self.head(self.encoder(x)[4]).mean((2, 3))
        return p[:, :3], p[:, 3:]


@dataclass
class ModelConfig:
    """Both networks' configs, stored in every checkpoint."""

    depth: DepthNetConfig = field(default_factory=DepthNetConfig)
    pose: PoseNetConfig = field(default_factory=PoseNetConfig)

    def to_dict(self) -> dict:
        return {"depth": self.depth.to_dict(), "pose": self.pose.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        return cls(depth=DepthNetConfig(**d["depth"]), pose=PoseNetConfig(**d["pose"]))
