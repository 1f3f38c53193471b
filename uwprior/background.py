"""Background-light (veiling light, B or A) estimators.

All return float32 (3,) RGB in [0, 1] and take float32 HxWx3 RGB in [0, 1].
"""

from __future__ import annotations

import numpy as np

from . import _kernels
from .errors import InputError
from .filters import min_filter


def top_fraction(key: np.ndarray, fraction: float, *, largest: bool = True) -> np.ndarray:
    """Flat indices of the ``fraction`` (e.g. 0.001 = 0.1 %) largest/smallest pixels of ``key``.

    At least one pixel is taken; ties are broken by lower flat index, so the result is deterministic.
    """
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"fraction must be in (0, 1], got {fraction}")
    key = np.ascontiguousarray(key, dtype=np.float32).ravel()
    k = max(1, int(round(fraction * key.size)))
    return _kernels.top_k_indices(key, k, largest)


def mean_of(image: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Mean RGB of the pixels at flat indices ``idx`` -> float32 (3,)."""
    flat = np.ascontiguousarray(image, dtype=np.float32).reshape(-1, image.shape[-1])
    return _kernels.mean_at(flat, idx).astype(np.float32)


def far_pixels(image: np.ndarray, depth: np.ndarray, *, fraction: float = 0.001,
               valid: np.ndarray | None = None) -> np.ndarray:
    """B as the mean colour of the farthest ``fraction`` of pixels under ``depth``.

    ULAD-Depth (seed 000) Eq. (8): B^c = (1/N2) sum I^c(x_i), x_i in the farthest 0.1 % of d.
    ``depth`` may be relative (larger = farther); only the order matters. Pixels outside ``valid``
    are never chosen.
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.shape != image.shape[:2]:
        raise InputError(f"depth shape {depth.shape} != image shape {image.shape[:2]}")
    if not np.all(np.isfinite(depth)):
        raise InputError("depth contains NaN or inf")
    if valid is not None:
        if not valid.any():
            raise InputError("no valid depth pixels to take the background light from")
        depth = np.where(valid, depth, -np.inf).astype(np.float32)
        fraction = fraction * valid.mean()
    return mean_of(image, top_fraction(depth, fraction, largest=True))


def dark_channel_top(image: np.ndarray, *, patch: int = 15, fraction: float = 0.001,
                     channels: tuple = (0, 1, 2), select: str = "mean") -> np.ndarray:
    """B from the brightest ``fraction`` of the dark channel (He et al. 2009, Sec. 4.4).

    ``channels`` picks the channels of the dark channel: (0, 1, 2) for DCP, (1, 2) for UDCP
    (Drews et al. 2013). ``select="mean"`` averages those pixels' colours (UDCP paper);
    ``"brightest"`` takes the one with the largest intensity among them (He's choice).
    """
    use = np.zeros(3, np.bool_)
    use[list(channels)] = True
    img = np.ascontiguousarray(image, dtype=np.float32)
    dark = min_filter(_kernels.channel_min_scaled(img, np.ones(3, np.float32), use), patch)
    idx = top_fraction(dark, fraction, largest=True)
    if select == "mean":
        return mean_of(img, idx)
    if select == "brightest":
        flat = img.reshape(-1, 3)
        return flat[idx[np.argmax(flat[idx].sum(axis=1))]].astype(np.float32)
    raise InputError(f"select must be 'mean' or 'brightest', got {select!r}")


def brightest_pixel(image: np.ndarray) -> np.ndarray:
    """B as the colour of the pixel with the largest R+G+B (the simplest estimator)."""
    flat = np.asarray(image, dtype=np.float32).reshape(-1, 3)
    return flat[int(np.argmax(flat.sum(axis=1)))].copy()
