"""Typed configuration of the depth network and its named presets.

What a network has is decided by explicit fields of :class:`ModelConfig` (``rgb_branch``,
``prior_branch``, the sizes); a *variant* is a named preset of those fields (:data:`PRESETS`,
:func:`config_for`), and ``variant`` is stored as the preset's name. To add a variant, add one
entry to :data:`PRESETS`. Presets:

``fused`` (default)
    RGB encoder + prior encoder (AIS map), FusionMamba cross fusion at 1/32, small decoder to 1/4,
    adaptive-bins head; runs at 240x320 internally.
``rgb``
    The same network without the prior branch (ablation).
``prior``
    The same network without the RGB branch: the prior maps are the only input (ablation).
``ulad-paper``
    The sizes of the released ULAD-Depth code (PEERS.md): two full-width MNv4-Conv-S encoders,
    fusion at 1/16 and twice at 1/32, 768-channel decoder with full 3x3 convolutions to 1/2,
    80-bin mViT head, 480x640 input. A speed/size reference, not shipped.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

#: variant name -> the ModelConfig fields that differ from the defaults
PRESETS = {
    "fused": {},
    "rgb": {"prior_branch": False},
    "prior": {"rgb_branch": False},
    "ulad-paper": dict(input_size=(480, 640), prior_patch=15, rgb_width=1.0, prior_width=1.0,
                       fusion=((16, 1), (32, 2)), decoder_channels=(768, 384, 192, 96, 48),
                       decoder_conv="full", bins=80, bins_embed=128, bins_queries=48, bins_patch=16,
                       bins_layers=4),
}
VARIANTS = tuple(PRESETS)
#: the branch fields; a config built without them takes them from its variant's preset
BRANCH_FIELDS = ("rgb_branch", "prior_branch")

#: channels each prior map contributes to the prior stack; any other uwprior method gives 1
PRIOR_CHANNELS = {"ais": 3}


@dataclass(frozen=True)
class ModelConfig:
    """All sizes of one network. Stored inside every checkpoint; a checkpoint is only loaded into
    a model built from the same config.

    Attributes
    ----------
    variant : str
        The name of the preset (:data:`PRESETS`) the config was made from.
    rgb_branch, prior_branch : bool
        Which encoders exist: RGB, prior maps, or both (then FusionMamba cross-fuses them; with
        one branch the fusion layers are self-Mamba layers). ``None`` (the default) takes the
        value of the ``variant``'s preset, so configs stored before these fields existed load
        unchanged.
    prior_maps : tuple of str
        Prior maps stacked as the prior encoder's input: ``"ais"`` (3 channels: AD, L, gradient;
        ULAD-Depth, Sec. III-A) or any method of :data:`uwprior.METHODS` (1 channel: its relative
        depth, min-max stretched to [0, 1]).
    ais_variant : str
        ``"paper"`` (AD on patch minima, L of LAB) or ``"released"`` (the authors' code).
    prior_patch : int
        Patch of the AD min filter at the network resolution; 7 at 240x320 covers the same scene
        area as the paper's 15 at 480x640.
    input_size : (int, int)
        (H, W) the image is resized to before the network; outputs are resized back.
    rgb_width, prior_width : float
        Channel multipliers of the two MNv4-Conv-S encoders.
    fusion : tuple of (stride, layers)
        Where FusionMamba layers sit (stride 16 and/or 32) and how many at each.
    d_state, expand, d_conv, scan_chunk :
        Selective-scan sizes (Mamba: state size N, inner expansion, causal conv width) and the
        chunk length of the chunked scan used at inference (0 = plain loop).
    decoder_channels, decoder_conv :
        :class:`~uwdepth.refine.blocks.Decoder` sizes; 4 entries end at 1/4, 5 at 1/2 resolution.
    bins, bins_embed, bins_queries, bins_patch, bins_layers, bins_heads :
        Adaptive-bins mViT head (AdaBins): number of bins, embedding size, range-attention
        queries, patch size, transformer layers and heads.
    min_depth, max_depth : float
        Range of the relative depth the head outputs (ULAD-Depth: [1e-4, 1]).
    coords : bool
        Two more input channels for the first encoder (RGB where present, else prior): the
        pixel's row and column, each -1 at the top/left edge and +1 at the bottom/right (issue 11:
        the image row alone is a strong depth baseline in water). Off in the presets.
    """

    variant: str = "fused"
    rgb_branch: bool | None = None
    prior_branch: bool | None = None
    prior_maps: tuple = ("ais",)
    ais_variant: str = "paper"
    prior_patch: int = 7
    input_size: tuple = (240, 320)
    rgb_width: float = 0.75
    prior_width: float = 0.5
    fusion: tuple = ((32, 1),)
    d_state: int = 8
    expand: int = 1
    d_conv: int = 4
    scan_chunk: int = 0
    decoder_channels: tuple = (96, 64, 48, 32)
    decoder_conv: str = "separable"
    bins: int = 64
    bins_embed: int = 32
    bins_queries: int = 32
    bins_patch: int = 8
    bins_layers: int = 2
    bins_heads: int = 4
    min_depth: float = 1e-4
    max_depth: float = 1.0
    coords: bool = False

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        for name in BRANCH_FIELDS:
            if getattr(self, name) is None:
                object.__setattr__(self, name, PRESETS[self.variant].get(name, True))
        if not (self.rgb_branch or self.prior_branch):
            raise ValueError("a network needs rgb_branch or prior_branch")
        if self.uses_prior and not self.prior_maps:
            raise ValueError(f"variant {self.variant!r} needs at least one prior map")
        for stride, n in self.fusion:
            if stride not in (16, 32) or n < 1:
                raise ValueError(f"fusion entries must be (16|32, layers >= 1), got {self.fusion}")
        if len(self.input_size) != 2 or min(self.input_size) < 32:
            raise ValueError(f"input_size must be (H, W) >= 32, got {self.input_size}")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError("need 0 < min_depth < max_depth")

    @property
    def uses_rgb(self) -> bool:
        return bool(self.rgb_branch)

    @property
    def uses_prior(self) -> bool:
        return bool(self.prior_branch)

    @property
    def cross_fusion(self) -> bool:
        """Both branches: the fusion layers fuse RGB with prior features (FusionMamba)."""
        return self.uses_rgb and self.uses_prior

    @property
    def prior_channels(self) -> int:
        return sum(PRIOR_CHANNELS.get(m, 1) for m in self.prior_maps) if self.uses_prior else 0

    def to_dict(self) -> dict:
        """Plain JSON-able dict (tuples become lists)."""
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        """Inverse of :meth:`to_dict`; unknown keys are an error (a checkpoint of another version)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}")
        return cls(**{k: _tuples(v) for k, v in d.items()})

    def diff(self, other: "ModelConfig") -> dict:
        """Fields that differ: name -> (self's value, other's value)."""
        a, b = self.to_dict(), other.to_dict()
        return {k: (a[k], b[k]) for k in a if a[k] != b[k]}


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _tuples(v):
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    return v


def config_for(variant: str = "fused", **overrides) -> ModelConfig:
    """The config of a named preset (:data:`PRESETS`), with optional field overrides."""
    if variant not in PRESETS:
        raise ValueError(f"variant must be one of {VARIANTS}, got {variant!r}")
    return ModelConfig(variant=variant, **{**PRESETS[variant], **overrides})


__all__ = ["ModelConfig", "config_for", "PRESETS", "VARIANTS", "PRIOR_CHANNELS"]
