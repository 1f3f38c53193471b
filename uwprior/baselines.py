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
    so the row index alone ranks depth well on such scenes (the FLSea reference
    table, README "Results", gives it Spearman 0.69, above every physics prior).

    Returns a :class:`PriorResult` whose ``depth`` is float32 HxW, 0 at the bottom row and H - 1 at
    the top row, the same in every column.
    """
    image = as_float_rgb(image)
    h, w = image.shape[:2]
    rows = np.arange(h - 1, -1, -1, dtype=np.float32)
    depth = np.ascontiguousarray(np.broadcast_to(rows[:, None], (h, w)))
    return PriorResult("row", depth, params={})


def row_agreement(depth: np.ndarray, *, valid: np.ndarray | None = None, max_pixels: int | None = None,
                  seed: int = 0) -> float:
    """How closely a depth map follows the image row: Spearman rho between ``depth`` and the
    :func:`image_row` baseline's depth (1 = farther exactly where higher in the frame, -1 = the
    reverse, 0 = unrelated; 0 for a constant map). Used to measure the "row shortcut" of the
    learned networks and of the renders that train them.

    Parameters
    ----------
    depth : HxW array, depth or relative depth (larger = farther)
    valid : HxW bool array, optional
        The pixels to compare (e.g. ground truth > 0); default every pixel.
    max_pixels : int, optional
        Compare a fixed random subsample of at most this many of them (seeded by ``seed``).
    """
    from .metrics import spearman

    d = np.asarray(depth, np.float64)
    if d.ndim != 2:
        raise InputError(f"row_agreement needs an HxW depth map, got shape {d.shape}")
    row = image_row(np.zeros(d.shape + (3,), np.float32)).depth.astype(np.float64)
    d, row = d.ravel(), row.ravel()
    if valid is not None:
        keep = np.asarray(valid, bool).ravel()
        d, row = d[keep], row[keep]
    if max_pixels is not None and d.size > max_pixels:
        idx = np.random.default_rng(seed).choice(d.size, max_pixels, replace=False)
        d, row = d[idx], row[idx]
    return float(spearman(d, row))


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
