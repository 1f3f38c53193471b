"""Patch filters and transmission refinement shared by the priors.

Patch minima/maxima use OpenCV's erode/dilate (the fastest CPU implementation; at the border only
pixels inside the image count, which equals SciPy's ``mode="reflect"`` for min/max filters).
Refinement uses OpenCV-contrib's guided filter (He, Sun & Tang, "Guided Image Filtering", TPAMI
2013), optionally on a subsampled grid ("fast guided filter", He & Sun 2015, arXiv:1505.00996).
"""

from __future__ import annotations

import cv2
import numpy as np

from .errors import InputError


def odd_patch(patch) -> int:
    """``patch`` as an int; :class:`InputError` unless it is a positive odd integer (3.5 is refused,
    not truncated; NaN, inf, None and bools are not integers either)."""
    try:
        whole = not isinstance(patch, bool) and int(patch) == patch
    except (TypeError, ValueError, OverflowError):
        whole = False
    if not whole or patch < 1 or patch % 2 == 0:
        raise InputError(f"patch must be a positive odd integer, got {patch}")
    return int(patch)


def check_patch(image: np.ndarray, patch: int) -> int:
    """The patch as an int (:func:`odd_patch`); :class:`InputError` also unless it fits in the image."""
    patch = odd_patch(patch)
    h, w = image.shape[:2]
    if h < patch or w < patch:
        raise InputError(f"image {w}x{h} (width x height) is smaller than the {patch}x{patch} patch")
    return patch


def min_filter(image: np.ndarray, patch: int) -> np.ndarray:
    """Square ``patch``x``patch`` minimum filter of an HxW or HxWxC float32 array, per channel."""
    patch = check_patch(image, patch)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    return cv2.erode(np.ascontiguousarray(image, dtype=np.float32), k)


def max_filter(image: np.ndarray, patch: int) -> np.ndarray:
    """Square ``patch``x``patch`` maximum filter of an HxW or HxWxC float32 array, per channel."""
    patch = check_patch(image, patch)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    return cv2.dilate(np.ascontiguousarray(image, dtype=np.float32), k)


def guided_filter(guide: np.ndarray, src: np.ndarray, *, radius: int = 50, eps: float = 1e-3,
                  subsample: int = 1) -> np.ndarray:
    """Edge-preserving smoothing of ``src`` (HxW float32) guided by ``guide`` (HxW or HxWx3).

    Parameters
    ----------
    guide : ndarray
        float32 in [0, 1], gray HxW or colour HxWx3.
    src : ndarray
        float32 HxW map to smooth (a transmission or a depth).
    radius, eps : int, float
        Window radius in full-resolution pixels and the regulariser (He et al. 2013, Eq. 5-6).
    subsample : int
        Run the filter at 1/``subsample`` resolution and upsample the result bilinearly (the fast
        guided filter idea; 1 = exact). Used by the priors' ``smooth="fast"`` option.
    """
    guide = np.ascontiguousarray(guide, dtype=np.float32)
    src = np.ascontiguousarray(src, dtype=np.float32)
    if guide.shape[:2] != src.shape[:2]:
        raise ValueError(f"guide {guide.shape} and src {src.shape} differ in size")
    if subsample <= 1:
        return cv2.ximgproc.guidedFilter(guide, src, int(radius), float(eps))
    h, w = src.shape[:2]
    sh, sw = max(1, h // subsample), max(1, w // subsample)
    g = cv2.resize(guide, (sw, sh), interpolation=cv2.INTER_AREA)
    s = cv2.resize(src, (sw, sh), interpolation=cv2.INTER_AREA)
    r = cv2.ximgproc.guidedFilter(g, s, max(1, int(round(radius / subsample))), float(eps))
    return cv2.resize(r, (w, h), interpolation=cv2.INTER_LINEAR)


def smooth_map(image: np.ndarray, m: np.ndarray, smooth: str | None, *, radius: int = 50,
               eps: float = 1e-3) -> np.ndarray:
    """Apply the guided-filter smoothing named by a prior's ``smooth`` option to map ``m``.

    ``None``/``"none"``: unchanged; ``"guided"``: colour-guided filter at full resolution;
    ``"fast"``: the same at 1/4 resolution (default in the priors, ~10x cheaper, visually equal).
    """
    if smooth in (None, "none"):
        return m
    if smooth == "guided":
        return guided_filter(image, m, radius=radius, eps=eps)
    if smooth == "fast":
        return guided_filter(image, m, radius=radius, eps=eps, subsample=4)
    raise InputError(f"smooth must be 'none', 'guided' or 'fast', got {smooth!r}")


def stretch(m: np.ndarray, *, tail: float = 0.0) -> np.ndarray:
    """Min-max stretch to [0, 1]; with ``tail`` > 0 the lowest and highest ``tail`` fractions are
    clipped first (ULAP cuts 0.05 %). A constant map returns zeros."""
    m = np.asarray(m, dtype=np.float32)
    if tail > 0:
        lo, hi = np.quantile(m, [tail, 1.0 - tail])
    else:
        lo, hi = float(m.min()), float(m.max())
    if hi - lo <= 1e-12:
        return np.zeros_like(m)
    return np.clip((m - lo) / (hi - lo), 0.0, 1.0).astype(np.float32)


def smooth_alias(fn):
    """Let a prior still take ``refine=``, the old name of its ``smooth`` option (deprecated:
    "refine" now names only the ``uwdepth.refine`` package)."""
    import functools
    import warnings

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if "refine" in kwargs:
            if "smooth" in kwargs:
                raise InputError("give smooth= only (refine= is its deprecated old name)")
            warnings.warn(f"{fn.__name__}(refine=...) is deprecated; use smooth=... (guided-filter smoothing)",
                          DeprecationWarning, stacklevel=2)
            kwargs["smooth"] = kwargs.pop("refine")
        return fn(*args, **kwargs)
    return wrapper
