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
