"""Adaptive-bins depth head with a mini vision transformer (mViT).

AdaBins (Bhat, Alhashim & Wonka, CVPR 2021, Sec. 3.1-3.3), as used by ULAD-Depth
(Sec. III-B-1): a transformer over patch embeddings of the decoder output yields (a) adaptive bin
widths from an MLP head and (b) range-attention queries; the dot products of the queries with
per-pixel keys give range-attention maps, a 1x1 conv turns them into N bin logits, and

    depth(x) = sum_k softmax_k(logits(x)) * c_k,   c_k = centre of bin k in [min_depth, max_depth].

Difference from AdaBins: the MLP-head token and the queries are learned tokens prepended to the
patch sequence (AdaBins reads them off the first patch outputs), so any input size works.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

# AdaBins adds a small constant to the ReLU'd widths so that no bin collapses to zero width.
_WIDTH_EPS = 0.1


def bin_centers(widths: torch.Tensor, min_depth: float, max_depth: float) -> torch.Tensor:
    """Bin centres from normalised widths (B, N) summing to 1 -> (B, N) in [min_depth, max_depth]."""
    w = widths * (max_depth - min_depth)
    edges = torch.cumsum(F.pad(w, (1, 0), value=min_depth), dim=1)
    return 0.5 * (edges[:, :-1] + edges[:, 1:])


class AdaptiveBins(nn.Module):
    """mViT adaptive-bins head.

    Parameters
    ----------
    in_channels : int
        Channels of the decoder output.
    bins : int
        Number of adaptive bins N.
    embed : int
        Transformer width E (also the key/query size of range attention).
    queries : int
        Number of range-attention queries.
    patch : int
        Patch size of the embedding convolution.
    layers, heads : int
        Transformer encoder depth and heads.
    min_depth, max_depth : float
        Output range (relative depth in ULAD-Depth: [1e-4, 1]).

    Notes
    -----
    ``forward(x)`` with x (B, C, h, w) returns ``(depth, centers)``: depth (B, 1, h, w) in
    [min_depth, max_depth], larger = farther; centers (B, N).
    """

    def __init__(self, in_channels: int, *, bins: int = 64, embed: int = 32, queries: int = 32,
                 patch: int = 8, layers: int = 2, heads: int = 4, min_depth: float = 1e-4,
                 max_depth: float = 1.0, max_tokens: int = 1024):
        super().__init__()
        if embed % heads:
            raise ValueError(f"embed ({embed}) must be divisible by heads ({heads})")
        self.min_depth, self.max_depth, self.queries, self.patch = min_depth, max_depth, queries, patch
        self.embed = nn.Conv2d(in_channels, embed, patch, patch)
        self.pos = nn.Parameter(torch.randn(1, max_tokens, embed) * 0.02)
        self.tokens = nn.Parameter(torch.randn(1, 1 + queries, embed) * 0.02)
        layer = nn.TransformerEncoderLayer(embed, heads, dim_feedforward=2 * embed, dropout=0.0,
                                           batch_first=True)
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.width_head = nn.Sequential(nn.Linear(embed, 2 * embed), nn.ReLU(inplace=True),
                                        nn.Linear(2 * embed, bins))
        self.keys = nn.Conv2d(in_channels, embed, 3, padding=1)
        self.logits = nn.Conv2d(queries, bins, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.ndim != 4:
            raise ValueError(f"AdaptiveBins expects (B, C, H, W), got shape {tuple(x.shape)}")
        b = x.shape[0]
        p = self.embed(x if min(x.shape[-2:]) >= self.patch else
                       F.interpolate(x, size=(self.patch, self.patch), mode="bilinear",
                                     align_corners=False))
        p = p.flatten(2).transpose(1, 2)                                     # (B, S, E)
        if p.shape[1] > self.pos.shape[1]:
            raise ValueError(f"{p.shape[1]} patches exceed the head's {self.pos.shape[1]} positions; "
                             "use a larger patch or a smaller input")
        seq = torch.cat([self.tokens.expand(b, -1, -1), p + self.pos[:, :p.shape[1]]], dim=1)
        out = self.transformer(seq)
        widths = torch.relu(self.width_head(out[:, 0])) + _WIDTH_EPS
        widths = widths / widths.sum(dim=1, keepdim=True)
        centers = bin_centers(widths, self.min_depth, self.max_depth)       # (B, N)
        q = out[:, 1:1 + self.queries]                                       # (B, Q, E)
        att = torch.einsum("bqe,behw->bqhw", q, self.keys(x))
        prob = torch.softmax(self.logits(att), dim=1)                        # (B, N, h, w)
        depth = torch.einsum("bnhw,bn->bhw", prob, centers).unsqueeze(1)
        return depth, centers
