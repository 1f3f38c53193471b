"""Background-light (veiling light, B or A) estimators.

The estimators return float32 (3,) RGB in [0, 1] and take float32 HxWx3 RGB in [0, 1]; the helpers
:func:`top_fraction` (flat indices) and :func:`dark_channel` (an HxW map) serve them and the priors.
"""

from __future__ import annotations

import numpy as np

from . import _kernels
from .colour import LUMA_BT601
from .errors import InputError
from .filters import min_filter


def _finite(a: np.ndarray, what: str, *, inf: bool = False) -> np.ndarray:
    """``a`` unchanged; InputError if it holds NaN (or, unless ``inf``, +-inf). Min and max
    propagate NaN: two fast reductions instead of an isfinite pass."""
    if a.size:
        lo, hi = float(a.min()), float(a.max())
        if lo != lo or hi != hi or (not inf and not np.isfinite(lo + hi)):
            raise InputError(f"{what} contains NaN" + ("" if inf else " or inf"))
    return a



def top_fraction(key: np.ndarray, fraction: float, *, largest: bool = True) -> np.ndarray:
    """Flat indices of the ``fraction`` (e.g. 0.001 = 0.1 %) largest/smallest pixels of ``key``.

    At least one pixel is taken; ties are broken by lower flat index, so the result is deterministic.
    A NaN key is refused; -inf (with ``largest``) or +inf (without) marks pixels never to take,
    as long as enough others remain.
    """
    if not 0.0 < fraction <= 1.0:
        raise InputError(f"fraction must be in (0, 1], got {fraction}")
    key = _finite(np.ascontiguousarray(key, dtype=np.float32).ravel(), "key", inf=True)
    k = max(1, int(round(fraction * key.size)))
    # NumPy's introselect finds the k-th value ~5x faster than the same call inside Numba; the
    # kernel then collects the indices exactly as _kernels.top_k_indices does.
    n = key.size
    thr = np.partition(key, n - k)[n - k] if largest else np.partition(key, k - 1)[k - 1]
    return _kernels.indices_by_threshold(key, np.float32(thr), k, largest)


def mean_of(image: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Mean RGB of the pixels at flat indices ``idx`` -> float32 (3,)."""
    flat = np.ascontiguousarray(image, dtype=np.float32).reshape(-1, image.shape[-1])
    idx = np.ascontiguousarray(idx, dtype=np.int64).ravel()
    if idx.size and (idx.min() < 0 or idx.max() >= flat.shape[0]):
        raise InputError(f"pixel indices must lie in [0, {flat.shape[0]}), got [{idx.min()}, {idx.max()}]")
    return _kernels.mean_at(flat, idx).astype(np.float32)


def dark_channel(image: np.ndarray, *, patch: int = 15, channels: tuple = (0, 1, 2),
                 background=None) -> np.ndarray:
    """Dark channel min over a ``patch``x``patch`` window of min over ``channels`` of I_c / A_c.

    He et al. 2009 (CVPR Eq. 5; ``background=None``: A = 1) and of I / A as in their transmission;
    ``channels=(1, 2)`` gives Drews et al. 2013's underwater dark channel (G, B only).
    ``background`` A is clipped to >= 1e-3 so that a channel without light gives no inf/NaN.

    Returns
    -------
    ndarray
        float32 HxW; high = hazy (far) where the prior holds.
    """
    img = _finite(np.ascontiguousarray(image, dtype=np.float32), "image")
    scale, offset = _dark_weights(channels, background)
    return min_filter(_kernels.min_channels_affine(img, scale, offset), patch)


def _dark_weights(channels: tuple, background) -> tuple[np.ndarray, np.ndarray]:
    use = np.zeros(3, bool)
    try:
        use[list(channels)] = True
    except (IndexError, TypeError):
        raise InputError(f"channels must be indices in 0..2, got {channels!r}") from None
    if not use.any():
        raise InputError("channels must name at least one of R=0, G=1, B=2")
    a = np.ones(3, np.float32) if background is None else np.asarray(background, np.float32)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"background must be 3 finite values (R, G, B), got {background!r}")
    inv = (np.float32(1.0) / np.maximum(a, np.float32(1e-3))).astype(np.float32)
    scale = np.where(use, inv, np.float32(0.0)).astype(np.float32)
    offset = np.where(use, np.float32(0.0), np.float32(np.inf)).astype(np.float32)
    return scale, offset


def dark_channel_top(image: np.ndarray, *, patch: int = 15, fraction: float = 0.001,
                     channels: tuple = (0, 1, 2), select: str = "mean",
                     dark: np.ndarray | None = None) -> np.ndarray:
    """B from the brightest ``fraction`` of the dark channel (He et al. 2009, Sec. 4.4).

    ``channels`` picks the channels of the dark channel: (0, 1, 2) for DCP, (1, 2) for UDCP
    (Drews et al. 2013). ``select="mean"`` averages those pixels' colours (UDCP paper);
    ``"brightest"`` takes the one with the largest intensity R+G+B among them (He's choice).
    ``dark``: the dark channel of ``image`` with these ``patch`` and ``channels`` when the caller
    has it already (it is not recomputed).
    """
    img = _finite(np.ascontiguousarray(image, dtype=np.float32), "image")
    if dark is None:
        dark = dark_channel(img, patch=patch, channels=channels)
    elif dark.shape != img.shape[:2]:
        raise InputError(f"dark channel shape {dark.shape} != image shape {img.shape[:2]}")
    idx = top_fraction(dark, fraction, largest=True)
    if select == "mean":
        return mean_of(img, idx)
    if select == "brightest":
        flat = img.reshape(-1, 3)
        return flat[_kernels.argmax_power_at(flat, idx, 1)].astype(np.float32)
    raise InputError(f"select must be 'mean' or 'brightest', got {select!r}")


def brightest_pixel(image: np.ndarray) -> np.ndarray:
    """B as the colour of the pixel with the largest R+G+B (the simplest estimator)."""
    flat = _finite(np.asarray(image, dtype=np.float32).reshape(-1, 3), "image")
    return flat[int(np.argmax(flat.sum(axis=1)))].copy()


def quadtree(image: np.ndarray, key: np.ndarray | None = None, *, statistic: str = "variance",
             select: str = "min", min_size: int = 16) -> np.ndarray:
    """B as the mean colour of the region found by a quadtree search.

    Peng & Cosman 2017 (IBLA), background light: the region is split into four equal quadrants and the
    quadrant with the lowest variance (or the lowest mean of the blurriness map) is kept, repeatedly, until it is
    smaller than ``2 * min_size`` pixels in height or width.

    Parameters
    ----------
    image : ndarray
        float32 HxWx3 RGB in [0, 1].
    key : ndarray, optional
        HxW map the quadrants are scored on; default the BT.601 luma of ``image``.
    statistic : {"variance", "mean"}
        Score of a quadrant: variance or mean of ``key`` over it.
    select : {"min", "max"}
        Keep the quadrant with the smallest or largest score. IBLA uses ("variance", "min") on the
        luma and ("mean", "min") on its blurriness map P_r (the mean |I - blurred I|, which is
        small where the image is blurry, i.e. far).
    min_size : int
        Stop when the region is smaller than 2 * ``min_size`` in either direction.

    Returns
    -------
    ndarray
        float32 (3,) RGB.
    """
    img = _finite(np.ascontiguousarray(image, dtype=np.float32), "image")
    if key is None:
        key = _kernels.weighted_channels(img, LUMA_BT601)
    key = _finite(np.ascontiguousarray(key, dtype=np.float32), "key")
    if key.shape != img.shape[:2]:
        raise InputError(f"key shape {key.shape} != image shape {img.shape[:2]}")
    if statistic not in ("variance", "mean") or select not in ("min", "max"):
        raise InputError(f"statistic must be 'variance'/'mean' and select 'min'/'max', "
                         f"got {statistic!r}, {select!r}")
    if int(min_size) < 1:
        raise InputError(f"min_size must be >= 1, got {min_size}")
    r0, r1, c0, c1 = _kernels.quadtree_region(key, int(min_size), statistic == "variance",
                                              select == "max")
    region = np.ascontiguousarray(img[r0:r1, c0:c1]).reshape(-1, 3)
    return _kernels.mean_at(region, np.arange(region.shape[0], dtype=np.int64)).astype(np.float32)


def _sigmoid(a: float, v: float, slope: float = 32.0) -> float:
    # Peng & Cosman 2017: S(a, v) = 1 / (1 + exp(-s (a - v))), s = 32
    return float(1.0 / (1.0 + np.exp(-slope * (a - v))))


def ibla_fusion(image: np.ndarray, candidates: np.ndarray, *, threshold: float = 0.5,
                pivot: float = 0.2, slope: float = 32.0) -> np.ndarray:
    """Fuse background-light candidates per channel (Peng & Cosman 2017, background light).

    B^k = alpha_k max_i(B_i^k) + (1 - alpha_k) min_i(B_i^k), alpha_k = S(f_k, ``pivot``), where f_k
    is the fraction of pixels with I^k > ``threshold`` (0.5) and S(a, v) = 1 / (1 + exp(-s (a - v)))
    with s = ``slope`` (32). A bright channel takes the brightest candidate, a dark one the darkest.

    Parameters
    ----------
    image : ndarray
        float32 HxWx3 RGB in [0, 1].
    candidates : ndarray
        (n, 3) candidate colours (IBLA uses three: dark-channel pixels, lowest-variance region,
        blurriest region).

    Returns
    -------
    ndarray
        float32 (3,) RGB.
    """
    cand = np.asarray(candidates, dtype=np.float64)
    if cand.ndim != 2 or cand.shape[1] != 3 or cand.shape[0] < 1:
        raise InputError(f"candidates must be (n, 3), got shape {cand.shape}")
    _, above = _kernels.channel_stats(np.ascontiguousarray(image, dtype=np.float32),
                                      np.float32(threshold))
    alpha = np.array([_sigmoid(a, pivot, slope) for a in above])
    return (alpha * cand.max(axis=0) + (1.0 - alpha) * cand.min(axis=0)).astype(np.float32)
