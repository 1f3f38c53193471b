"""The attenuation prior of ULAD-Depth, Eq. 6-8: one home for its pieces.

Under the simplified formation model (:mod:`uwprior.formation`) a pixel whose scene radiance is
J ~ 0 (a *dark pixel*) has I_c = B_c (1 - t_c), so per channel pair

    beta^{c,R} = ln( B^c (B^R - I^R) / (B^R (B^c - I^c)) ) = d (beta_c - beta_R)        (Eq. 8)

which is negative wherever red attenuates fastest. The pieces, each defined once:

* :data:`DARK_DISCARD`, :data:`DARK_FRACTION`, :data:`FAR_FRACTION`: the paper's 0.05 % / 0.1 % /
  0.1 % pixel fractions;
* :func:`dark_pixels`: M_dark of Eq. 7 (darkest pixels after discarding the very darkest);
* :func:`far_pixels`: the background light B of Eq. 8, the mean colour of the farthest 0.1 %;
* :func:`beta_ratio_maps`: the maps of Eq. 8 (NaN where the ratio is not positive);
* :func:`beta_check`: does an image obey the prior, and does a depth map agree with it?

The torch twins used by the training loss (:mod:`uwdepth.refine.losses`: ``dark_indices``,
``soft_far_background``, ``beta_maps``) are tested against these in ``tests/test_attenuation.py``.
They differ in one stated way: where a difference B - I is not positive (a pixel brighter than
the background), the NumPy maps give NaN (no J = 0 explanation) while the torch maps clamp each
difference at ``eps`` so that the loss stays finite and differentiable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels
from .background import mean_of, top_fraction
from .errors import InputError
from .io import as_float_rgb, check_contrast, check_depth

#: ULAD-Depth Eq. 7: the darkest 0.05 % of pixels are discarded (sensor noise, clipped shadows) ...
DARK_DISCARD = 0.0005
#: ... and the next 0.1 % are the dark pixels M_dark.
DARK_FRACTION = 0.001
#: ULAD-Depth Eq. 8: B is the mean colour of the farthest 0.1 % of pixels.
FAR_FRACTION = 0.001


def beta_ratio_maps(image: np.ndarray, background, *, index: np.ndarray | None = None,
                    eps: float = 1e-6) -> np.ndarray:
    """ULAD-Depth Eq. 8 at the pixels ``index`` (flat; default all): [beta^{G,R}, beta^{B,R}].

    Returns float32 (K, 2); NaN where a ratio is not positive or its denominator is below ``eps``
    (the pixel has no J = 0 explanation). InputError for a ``background`` that is not 3 finite
    values or an ``index`` outside the image (the kernel does not check bounds).
    """
    flat = np.ascontiguousarray(image, dtype=np.float32).reshape(-1, 3)
    B = np.asarray(background, np.float32)
    if B.shape != (3,) or not np.all(np.isfinite(B)):
        raise InputError(f"background must be 3 finite values (R, G, B), got {background!r}")
    if index is None:
        idx = np.arange(flat.shape[0], dtype=np.int64)
    else:
        idx = np.ascontiguousarray(index, dtype=np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= flat.shape[0]):
            raise InputError(f"pixel indices must lie in [0, {flat.shape[0]}), "
                             f"got [{idx.min()}, {idx.max()}]")
    return _kernels.beta_ratio_maps(flat, idx, B, np.float32(eps))


def far_pixels(image: np.ndarray, depth: np.ndarray, *, fraction: float = FAR_FRACTION,
               valid: np.ndarray | None = None) -> np.ndarray:
    """B as the mean colour of the farthest ``fraction`` of pixels under ``depth``.

    ULAD-Depth Eq. (8): B^c = (1/N2) sum I^c(x_i), x_i in the farthest 0.1 % of d.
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


@dataclass
class BetaCheck:
    """Result of :func:`beta_check`.

    Attributes
    ----------
    background : (3,) float32
        B estimated from the farthest ``far_fraction`` of the depth map (Eq. 8).
    dark_index : (K,) int64
        Flat indices of the dark pixels M_dark.
    beta_rg, beta_rb : HxW float32
        The maps beta^{G,R} = ln(t_R / t_G) and beta^{B,R} = ln(t_R / t_B) of Eq. (8), computed
        at every pixel under J = 0; NaN where the ratio is not positive. Only the dark pixels
        satisfy J ~ 0, so only they are counted. Negative = red attenuated more (the prior holds).
    violation_fraction : float
        Fraction of dark pixels where beta_rg >= 0 or beta_rb >= 0 (or undefined): the attenuation
        ordering beta_R > beta_G, beta_B is broken there (= 0: red attenuated like green or blue,
        e.g. a gray image, which carries no colour cue).
    undefined_fraction : float
        Fraction of dark pixels where a ratio is not positive (no J = 0 explanation at all).
    delta_beta : (2,) float
        Median over dark pixels of beta_map / d: estimates of beta_G - beta_R and beta_B - beta_R
        (1/depth unit; metres if ``depth`` is metric). Negative when the prior holds.
    depth_agreement : float
        Spearman rank correlation, over the dark pixels that obey the ordering, between the depth
        map and -beta_rg - beta_rb. Under the model -beta^{c,R} = (beta_R - beta_c) d grows with d,
        so a depth map that agrees with the image scores near +1. NaN when fewer than 3 dark
        pixels obey the ordering (then ``violation_fraction`` already says the depth disagrees).
    """

    background: np.ndarray
    dark_index: np.ndarray
    beta_rg: np.ndarray
    beta_rb: np.ndarray
    violation_fraction: float
    undefined_fraction: float
    delta_beta: np.ndarray
    depth_agreement: float

    @property
    def violation_map(self) -> np.ndarray:
        """bool HxW: dark pixels that violate the ordering (elsewhere False)."""
        m = np.zeros(self.beta_rg.size, bool)
        br = self.beta_rg.ravel()[self.dark_index]
        bb = self.beta_rb.ravel()[self.dark_index]
        m[self.dark_index] = ~((br < 0) & (bb < 0))  # NaN (undefined) compares False: a violation
        return m.reshape(self.beta_rg.shape)


def dark_pixels(image: np.ndarray, *, discard: float = DARK_DISCARD,
                fraction: float = DARK_FRACTION) -> np.ndarray:
    """M_dark of ULAD-Depth Eq. (7): discard the darkest ``discard`` (0.05 %) of pixels by intensity
    (mean of R, G, B; these are sensor noise and clipped shadows), take the next ``fraction``
    (0.1 %). Returns flat indices. Pixels whose intensity is not finite (how :func:`beta_check`
    marks invalid ones) are never taken: where fewer finite pixels remain than the two fractions
    of the image ask for, both are taken of the finite pixels instead."""
    gray = np.ascontiguousarray(image, dtype=np.float32).mean(axis=2)
    n = gray.size
    finite = int(np.isfinite(gray).sum())
    if finite == 0:
        raise InputError("no valid pixel to take dark pixels from")
    k_skip = int(round(discard * n))
    k_take = max(1, int(round(fraction * n)))
    if k_skip + k_take > finite:
        k_skip = int(round(discard * finite))
        k_take = max(1, min(int(round(fraction * finite)), finite - k_skip))
    idx = top_fraction(gray, min(1.0, (k_skip + k_take) / n), largest=False)
    order = np.argsort(gray.ravel()[idx], kind="stable")
    return idx[order][k_skip:k_skip + k_take]


def beta_check(image: np.ndarray, depth: np.ndarray, *, discard: float = DARK_DISCARD,
               dark_fraction: float = DARK_FRACTION, far_fraction: float = FAR_FRACTION,
               valid: np.ndarray | None = None, eps: float = 1e-6) -> BetaCheck:
    """Does this image obey the attenuation prior, and does this depth map agree with it?

    ULAD-Depth Eq. (6)-(8): dark pixels (J ~ 0) after discarding the darkest 0.05 %,
    B from the farthest 0.1 % of ``depth``, then beta^{G,R} and beta^{B,R} per pixel.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB in [0, 1].
    depth : ndarray
        HxW depth, metric or relative, larger = farther (only its order picks B; ``delta_beta``
        is per unit of it). NaN/inf are refused; mark invalid pixels with ``valid``.
    valid : ndarray of bool, optional
        Pixels with a depth; others are never used as far or dark pixels.
    """
    image = as_float_rgb(image)
    depth = check_depth(depth)
    if depth.shape != image.shape[:2]:
        raise InputError(f"depth shape {depth.shape} != image shape {image.shape[:2]}")
    check_contrast(image)
    B = far_pixels(image, depth, fraction=far_fraction, valid=valid)
    img_for_dark = image if valid is None else np.where(valid[..., None], image, np.inf)
    dark = dark_pixels(img_for_dark, discard=discard, fraction=dark_fraction)
    maps = beta_ratio_maps(image, B, eps=eps)
    beta_rg = maps[:, 0].reshape(depth.shape)
    beta_rb = maps[:, 1].reshape(depth.shape)
    br, bb = maps[dark, 0], maps[dark, 1]
    ok = np.isfinite(br) & np.isfinite(bb)
    holds = ok & (br < 0) & (bb < 0)  # 0 = R attenuated like G or B: no colour cue, not the prior holding
    d = depth.ravel()[dark]
    with np.errstate(divide="ignore", invalid="ignore"):
        pos = ok & (d > 0)
        delta = np.array([np.median(br[pos] / d[pos]) if pos.any() else np.nan,
                          np.median(bb[pos] / d[pos]) if pos.any() else np.nan])
    agreement = np.nan
    if holds.sum() >= 3:
        from scipy.stats import spearmanr

        s = -(br[holds] + bb[holds])
        if np.ptp(s) > 0 and np.ptp(d[holds]) > 0:
            agreement = float(spearmanr(d[holds], s).statistic)
    return BetaCheck(background=B, dark_index=dark, beta_rg=beta_rg, beta_rb=beta_rb,
                     violation_fraction=float(1.0 - holds.mean()),
                     undefined_fraction=float(1.0 - ok.mean()),
                     delta_beta=delta, depth_agreement=agreement)
