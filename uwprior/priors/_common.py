"""Input checks and small helpers shared by the classical priors (private)."""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..errors import InputError
from ..filters import check_patch  # the one patch check (uwprior.filters), also for the priors
from ..io import as_float_rgb, check_contrast


def prepare(image: np.ndarray, patch: int | None = None) -> np.ndarray:
    """float32 C-contiguous HxWx3 RGB in [0, 1], refusing images no prior can read.

    Raises :class:`InputError` for a patch that is not a positive odd integer, an image smaller
    than the patch, and a one-colour image (all black, saturated or uniform): with no contrast
    every prior is undefined.
    """
    fast = (isinstance(image, np.ndarray) and image.dtype == np.float32 and image.ndim == 3
            and image.shape[2] == 3 and image.shape[0] > 0 and image.shape[1] > 0)
    img = np.ascontiguousarray(image if fast else as_float_rgb(image))
    lo, hi = float(img.min()), float(img.max())  # NaN propagates into min/max
    if fast:  # the checks of as_float_rgb, with two SIMD reductions instead of four passes
        if not (np.isfinite(lo) and np.isfinite(hi)):
            raise InputError("image: image contains NaN or inf")
        if lo < -1e-3 or hi > 1.0 + 1e-3:
            raise InputError(f"image: float image must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")
        if lo < 0.0 or hi > 1.0:  # rounding just outside [0, 1]: clipped, as as_float_rgb does
            img = np.clip(img, 0.0, 1.0)
    if patch is not None:
        check_patch(img, patch)
    return check_contrast(img)


def neg_log(t: np.ndarray) -> np.ndarray:
    """-log(t) as float32 (t > 0); NumPy's SIMD log."""
    d = np.log(t)
    np.negative(d, out=d)
    return d


def exp_transmission(d: np.ndarray, beta) -> np.ndarray:
    """t_c = exp(-beta_c d) -> float32 HxWx3 (R, G, B), d a float32 HxW range."""
    e = _kernels.outer_scale(np.ascontiguousarray(d, np.float32),
                             (-np.asarray(beta, np.float64)).astype(np.float32))
    np.exp(e, out=e)
    return e


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    """``value`` as a float; InputError naming the option unless lo <= value <= hi."""
    value = float(value)
    if not (lo <= value <= hi):
        raise InputError(f"{name} must be in [{lo}, {hi}], got {value}")
    return value
