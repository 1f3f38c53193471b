"""The result type shared by every prior, so that evaluate/inspect/refine need no per-method cases."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class PriorResult:
    """What a physics prior returns.

    Attributes
    ----------
    method : str
        The method name as in :data:`uwprior.METHODS`.
    depth : ndarray
        float32 HxW, **relative depth**: larger = farther, arbitrary scale and offset (not metric,
        not disparity). Align it to metric depth with :func:`uwprior.metrics.align`.
    transmission : ndarray or None
        float32 HxW (one map for all channels) or HxWx3 (per channel R, G, B) in (0, 1];
        high = near. ``None`` where the method defines none.
    background : ndarray or None
        float32 (3,) background light B (R, G, B) in [0, 1], or ``None``.
    extras : dict
        Intermediate maps the method defines (e.g. the dark channel, the AIS channels), by name.
    params : dict
        The options the method ran with, for provenance.
    """

    method: str
    depth: np.ndarray
    transmission: np.ndarray | None = None
    background: np.ndarray | None = None
    extras: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


#: What a depth map's numbers mean: "relative" (larger = farther, arbitrary scale and offset)
#: or "metric" (metres along the optical axis).
DEPTH_KINDS = ("relative", "metric")


@dataclass
class DepthResult:
    """What a depth predictor returns (a network, a fusion rule, an evaluation method).

    The one prediction type beside :class:`PriorResult`: ``DepthNet.infer``, the self-supervised
    DepthNet, ``uwdepth.refine.infer.Predictor`` and the evaluation methods all return it.

    Attributes
    ----------
    depth : ndarray
        float32 HxW depth (never disparity).
    kind : str
        ``"relative"``: larger = farther, arbitrary scale (align before reading metres);
        ``"metric"``: metres.
    info : dict
        Provenance (model, variant, sparse fit, ...), JSON-able.
    """

    depth: np.ndarray
    kind: str = "relative"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in DEPTH_KINDS:
            raise ValueError(f"kind must be one of {DEPTH_KINDS}, got {self.kind!r}")


def as_depth_result(out) -> DepthResult:
    """A :class:`DepthResult` from what a predictor returned (a :class:`PriorResult` is relative)."""
    if isinstance(out, DepthResult):
        return out
    if isinstance(out, PriorResult):
        return DepthResult(out.depth, "relative", {"method": out.method})
    raise TypeError(f"a depth predictor must return DepthResult or PriorResult, got {type(out).__name__}")
