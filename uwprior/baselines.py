"""Trivial depth baselines that every prior and network has to beat.

They return :class:`uwprior.PriorResult` like the priors, so evaluation treats them alike.
Both ignore the image content; both give **relative depth** (larger = farther, arbitrary scale).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .io import as_float_rgb
from .result import PriorResult


def image_row(image: np.ndarray) -> PriorResult:
    """'Farther = higher in the frame': depth = H - 1 - row.

    A forward-looking camera above a seabed sees the ground recede towards the top of the frame,
    so the row index alone ranks depth well on such scenes (the reference table in
    ``data/README.md`` gives it Spearman 0.69 on FLSea, above every physics prior).

    Returns a :class:`PriorResult` whose ``depth`` is float32 HxW, 0 at the bottom row and H - 1 at
    the top row, the same in every column.
    """
    image = as_float_rgb(image)
    h, w = image.shape[:2]
    rows = np.arange(h - 1, -1, -1, dtype=np.float32)
    depth = np.ascontiguousarray(np.broadcast_to(rows[:, None], (h, w)))
    return PriorResult("row", depth, params={})


def constant(image: np.ndarray, *, value: float = 1.0) -> PriorResult:
    """Constant depth ``value`` everywhere (float32 HxW).

    Aligned by least squares it becomes the mean ground-truth depth of the image: the error of
    knowing only the typical range. Its correlations with ground truth are 0 by definition
    (:func:`uwprior.metrics.pearson`).
    """
    image = as_float_rgb(image)
    depth = np.full(image.shape[:2], value, dtype=np.float32)
    return PriorResult("constant", depth, params={"value": float(value)})


#: baseline name -> (function, one-line description)
BASELINES = {
    "row": (image_row, "image row: farther = higher in the frame, depth = H - 1 - row"),
    "constant": (constant, "constant depth (aligned: the mean ground-truth depth)"),
}


def estimate_baseline(image: np.ndarray, name: str) -> PriorResult:
    """Run the baseline ``name`` (a key of :data:`BASELINES`) on an RGB image."""
    try:
        fn = BASELINES[name][0]
    except KeyError:
        raise InputError(f"unknown baseline {name!r}; choose from {', '.join(BASELINES)}") from None
    return fn(image)
