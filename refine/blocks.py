"""Reusable network blocks: MobileNetV4-style encoders (UIB blocks) and a cascaded decoder.

Public API (also used by :mod:`uwdepth.refine.ssl`):

* :class:`Encoder` -- ``Encoder(in_channels=3, *, width=1.0)``; ``forward(x)`` returns a list of
  five feature maps at strides 2, 4, 8, 16, 32 (finest first); ``encoder.channels`` lists their
  channel counts.
* :class:`Decoder` -- ``Decoder(in_channels, *, channels, conv="separable")`` takes that list
  (optionally with other channel counts, e.g. after fusion) and returns one map at stride
  ``2 ** (5 - len(channels) + 1)`` with ``channels[-1]`` channels (``decoder.out_stride``).

Inputs are (B, C, H, W) float tensors; H and W need not be multiples of 32 (the decoder resizes
to each skip's size).

References
----------
MobileNetV4: D. Qin et al., "MobileNetV4 -- Universal Models for the Mobile Ecosystem", ECCV 2024,
Sec. 3.1 (Universal Inverted Bottleneck) and the MNv4-Conv-S architecture table.
ULAD-Depth, Sec. III-B: two MNv4 encoders, a cascaded upsampling decoder with skips.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


def make_divisible(v: float, divisor: int = 8, min_value: int = 8) -> int:
    """Round a channel count to a multiple of ``divisor`` (not below 90 % of ``v``), as MobileNets do."""
    new_v = max(min_value, int(v + divisor / 2) // divisor * divisor)
    if new_v < 0.9 * v:
        new_v += divisor
    return new_v


class ConvBN(nn.Sequential):
    """k x k convolution -> BatchNorm -> optional ReLU (padding keeps the size at stride 1)."""

    def __init__(self, cin: int, cout: int, k: int = 3, stride: int = 1, *, groups: int = 1,
                 act: bool = True):
        layers = [nn.Conv2d(cin, cout, k, stride, (k - 1) // 2, groups=groups, bias=False),
                  nn.BatchNorm2d(cout)]
        if act:
            layers.append(nn.ReLU(inplace=True))
        super().__init__(*layers)


class UIB(nn.Module):
    """Universal Inverted Bottleneck (MobileNetV4 Sec. 3.1).

    Optional depthwise conv before the expansion (``start_k``), 1x1 expansion by ``expand``,
    optional depthwise conv after it (``mid_k``), 1x1 projection. ``start_k=0, mid_k=k`` is the
    classic inverted bottleneck; ``start_k=k, mid_k=0`` the ConvNeXt-like block; both set gives
    "ExtraDW". The stride goes to the middle depthwise conv if there is one, else to the first.
    A residual connection is used when the shape is unchanged.
    """

    def __init__(self, cin: int, cout: int, *, stride: int = 1, start_k: int = 3, mid_k: int = 3,
                 expand: float = 4.0):
        super().__init__()
        if stride not in (1, 2):
            raise ValueError(f"UIB stride must be 1 or 2, got {stride}")
        hidden = make_divisible(cin * expand)
        self.start = (ConvBN(cin, cin, start_k, stride if not mid_k else 1, groups=cin, act=False)
                      if start_k else nn.Identity())
        self.expand = ConvBN(cin, hidden, 1)
        self.mid = ConvBN(hidden, hidden, mid_k, stride, groups=hidden) if mid_k else nn.Identity()
        self.proj = ConvBN(hidden, cout, 1, act=False)
        self.residual = stride == 1 and cin == cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.proj(self.mid(self.expand(self.start(x))))
        return x + y if self.residual else y


@dataclass(frozen=True)
class BlockSpec:
    """One block of an encoder stage: ``kind`` "conv" (ConvBN, ``k``) or "uib" (``start_k``, ``k`` as mid)."""

    kind: str
    out: int
    stride: int = 1
    k: int = 3
    start_k: int = 0
    expand: float = 1.0


# MobileNetV4-Conv-S (Qin et al. 2024, architecture table), without the 960/1280 classifier head.
# Stage outputs: 32 @ 1/4, 64 @ 1/8, 96 @ 1/16, 128 @ 1/32 (stem: 32 @ 1/2).
MNV4_CONV_SMALL: tuple[tuple[BlockSpec, ...], ...] = (
    (BlockSpec("conv", 32, 2, 3), BlockSpec("conv", 32, 1, 1)),
    (BlockSpec("conv", 96, 2, 3), BlockSpec("conv", 64, 1, 1)),
    (BlockSpec("uib", 96, 2, 5, 5, 3.0),
     *[BlockSpec("uib", 96, 1, 3, 0, 2.0)] * 4,
     BlockSpec("uib", 96, 1, 0, 3, 4.0)),
    (BlockSpec("uib", 128, 2, 3, 3, 6.0),
     *[BlockSpec("uib", 128, 1, 5, 5, 4.0)] * 2,
     BlockSpec("uib", 128, 1, 5, 0, 4.0),
     BlockSpec("uib", 128, 1, 5, 0, 3.0),
     *[BlockSpec("uib", 128, 1, 3, 0, 4.0)] * 2),
)
STEM_CHANNELS = 32


class Encoder(nn.Module):
    """MobileNetV4-Conv-S style encoder returning multi-scale features.

    Parameters
    ----------
    in_channels : int
        3 for RGB, or the number of prior maps stacked as channels.
    width : float
        Channel multiplier applied to every layer (1.0 = MNv4-Conv-S).
    spec : tuple of stages
        Block specs per stage; defaults to :data:`MNV4_CONV_SMALL`.

    Notes
    -----
    ``forward(x)`` with x (B, in_channels, H, W) returns ``[f2, f4, f8, f16, f32]`` (stride 2 ...
    32); ``self.channels`` holds their channel counts. Normalisation of the input (e.g. ImageNet
    mean/std) is the caller's model's job, not the encoder's.
    """

    def __init__(self, in_channels: int = 3, *, width: float = 1.0,
                 spec: Sequence[Sequence[BlockSpec]] = MNV4_CONV_SMALL):
        super().__init__()
        if in_channels < 1:
            raise ValueError(f"in_channels must be >= 1, got {in_channels}")
        if width <= 0:
            raise ValueError(f"width must be > 0, got {width}")
        c = make_divisible(STEM_CHANNELS * width)
        self.stem = ConvBN(in_channels, c, 3, 2)
        channels = [c]
        stages = []
        for stage in spec:
            blocks = []
            for b in stage:
                out = make_divisible(b.out * width)
                if b.kind == "conv":
                    blocks.append(ConvBN(c, out, b.k, b.stride))
                elif b.kind == "uib":
                    blocks.append(UIB(c, out, stride=b.stride, start_k=b.start_k, mid_k=b.k,
                                      expand=b.expand))
                else:
                    raise ValueError(f"unknown block kind {b.kind!r}")
                c = out
            stages.append(nn.Sequential(*blocks))
            channels.append(c)
        self.stages = nn.ModuleList(stages)
        self.channels: list[int] = channels

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        if x.ndim != 4:
            raise ValueError(f"Encoder expects (B, C, H, W), got shape {tuple(x.shape)}")
        feats = [self.stem(x)]
        for stage in self.stages:
            feats.append(stage(feats[-1]))
        return feats


class SeparableConv(nn.Sequential):
    """Depthwise k x k -> pointwise 1x1 -> BN -> ReLU (a cheap stand-in for a full 3x3 conv)."""

    def __init__(self, cin: int, cout: int, k: int = 3):
        super().__init__(nn.Conv2d(cin, cin, k, 1, k // 2, groups=cin, bias=False),
                         nn.Conv2d(cin, cout, 1, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class UpBlock(nn.Module):
    """Bilinear upsampling to the skip's size, concatenation with the skip, two convolutions."""

    def __init__(self, cin: int, cskip: int, cout: int, *, conv: str = "separable"):
        super().__init__()
        if conv == "separable":
            self.convs = nn.Sequential(SeparableConv(cin + cskip, cout), SeparableConv(cout, cout))
        elif conv == "full":
            self.convs = nn.Sequential(ConvBN(cin + cskip, cout, 3), ConvBN(cout, cout, 3))
        else:
            raise ValueError(f"conv must be 'separable' or 'full', got {conv!r}")

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.convs(torch.cat([x, skip], dim=1))


class Decoder(nn.Module):
    """Cascaded upsampling decoder with skip connections (ULAD-Depth Sec. III-B, after UDepth).

    Parameters
    ----------
    in_channels : sequence of 5 ints
        Channels of the features at strides 2, 4, 8, 16, 32 (finest first), e.g. ``Encoder.channels``.
    channels : sequence of ints
        ``channels[0]``: 1x1 bottleneck on the stride-32 map; ``channels[i]``, i >= 1: output of the
        i-th up block (32 -> 16 -> 8 -> 4 -> 2). 4 entries end at stride 4, 5 at stride 2.
    conv : {"separable", "full"}
        Depthwise-separable or full 3x3 convolutions in the up blocks.

    Notes
    -----
    ``forward(feats)`` takes the list of five maps and returns (B, channels[-1], H/s, W/s) with
    s = ``self.out_stride``.
    """

    def __init__(self, in_channels: Sequence[int], *, channels: Sequence[int] = (96, 64, 48, 32),
                 conv: str = "separable"):
        super().__init__()
        if len(in_channels) != 5:
            raise ValueError(f"Decoder needs the channels of 5 feature maps, got {list(in_channels)}")
        if not 2 <= len(channels) <= 5:
            raise ValueError(f"Decoder channels must have 2..5 entries, got {list(channels)}")
        self.bottleneck = ConvBN(in_channels[4], channels[0], 1)
        ups = []
        for i in range(1, len(channels)):
            ups.append(UpBlock(channels[i - 1], in_channels[4 - i], channels[i], conv=conv))
        self.ups = nn.ModuleList(ups)
        self.out_channels = int(channels[-1])
        self.out_stride = 2 ** (5 - (len(channels) - 1))

    def forward(self, feats: Sequence[torch.Tensor]) -> torch.Tensor:
        if len(feats) != 5:
            raise ValueError(f"Decoder expects 5 feature maps, got {len(feats)}")
        x = self.bottleneck(feats[4])
        for i, up in enumerate(self.ups, start=1):
            x = up(x, feats[4 - i])
        return x
