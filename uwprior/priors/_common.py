"""Input checks and small helpers shared by the classical priors (private)."""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..errors import InputError
from ..io import as_float_rgb

def prepare(image: np.ndarray, patch: int | None = None) -> np.ndarray:
    """float32 C-contiguous HxWx3 RGB in [0, 1], refusing images no prior can read.

    Raises :class:`InputError` for a patch that is not a positive odd integer, an image smaller
    than the patch, and a one-colour image (all black, saturated or uniform): with no contrast
    every prior is undefined.
    """
    img = np.ascontiguousarray(as_float_rgb(image))
    if patch is not None:
        check_patch(img, patch)
    if _kernels.channel_range(img) < 1e-6:
        v = float(img[0, 0].max())
        if v <= 1e-6:
            raise InputError("image is all black: no light reaches the camera, no depth cue")
        if float(img[0, 0].min()) >= 1.0 - 1e-6:
            raise InputError("image is saturated (all white): no depth cue")
        raise InputError("image is one colour everywhere: no contrast, no depth cue")
    return img


def check_patch(image: np.ndarray, patch: int) -> int:
    if isinstance(patch, bool) or int(patch) != patch or patch < 1 or patch % 2 == 0:
        raise InputError(f"patch must be a positive odd integer, got {patch}")
    h, w = image.shape[:2]
    if h < patch or w < patch:
        raise InputError(f"image {h}x{w} is smaller than the {patch}x{patch} patch")
    return int(patch)


def check_range(name: str, value: float, lo: float, hi: float) -> float:
    value = float(value)
    if not (lo <= value <= hi):
        raise InputError(f"{name} must be in [{lo}, {hi}], got {value}")
    return value


def as_vec3(x, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float32).reshape(-1)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be 3 finite values (R, G, B), got {x!r}")
    return v
