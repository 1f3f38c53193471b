"""The underwater image formation model: render, restore, and the beta-ratio check.

Simplified model (ULAD-Depth, Eq. 1-2)::

    I_c = J_c t_c + B_c (1 - t_c),   t_c = exp(-beta_c d)

Revised model (Akkaynak & Treibitz, "A Revised Underwater Image Formation Model", CVPR 2018,
Eq. 3): the direct signal and the backscatter have their own coefficients::

    I_c = J_c exp(-beta^D_c d) + B^inf_c (1 - exp(-beta^B_c d))

Units: ``d`` in metres (range along the line of sight), ``beta`` in 1/m, images linear in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _kernels
from .background import far_pixels, top_fraction
from .errors import InputError
from .io import as_float_rgb, check_depth


def _vec3(x, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float32).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be a finite scalar or 3 values (R, G, B), got {x!r}")
    return v


def transmission(depth: np.ndarray, beta) -> np.ndarray:
    """Per-channel transmission t_c = exp(-beta_c d) (Eq. 2) -> float32 HxWx3 in (0, 1]."""
    depth = check_depth(depth)
    if (depth < 0).any():
        raise InputError("depth must be >= 0 metres")
    beta = _vec3(beta, "beta")
    return np.exp(-depth[..., None] * beta[None, None, :]).astype(np.float32)


def render(J: np.ndarray, depth: np.ndarray, beta, B) -> np.ndarray:
    """Render an underwater image with the simplified model (ULAD-Depth, Eq. 1-2).

    Parameters
    ----------
    J : ndarray
        Scene radiance, HxWx3 RGB in [0, 1] (uint8/uint16 accepted).
    depth : ndarray
        HxW range in metres (>= 0).
    beta : float or (3,)
        Attenuation coefficients (R, G, B) in 1/m.
    B : float or (3,)
        Background (veiling) light in [0, 1].

    Returns
    -------
    ndarray
        float32 HxWx3 in [0, 1].
    """
    J = as_float_rgb(J, name="J")
    t = transmission(depth, beta)
    if t.shape[:2] != J.shape[:2]:
        raise InputError(f"depth {t.shape[:2]} and image {J.shape[:2]} differ in size")
    B = _vec3(B, "B")
    return (J * t + B * (1.0 - t)).astype(np.float32)


def render_revised(J: np.ndarray, depth: np.ndarray, beta_d, beta_b, B_inf) -> np.ndarray:
    """Render with the revised model: direct signal attenuated by ``beta_d``, backscatter
    saturating with ``beta_b`` (Akkaynak & Treibitz 2018, Eq. 3). Same units as :func:`render`."""
    J = as_float_rgb(J, name="J")
    t_d = transmission(depth, beta_d)
    t_b = transmission(depth, beta_b)
    B_inf = _vec3(B_inf, "B_inf")
    return (J * t_d + B_inf * (1.0 - t_b)).astype(np.float32)


def restore(I: np.ndarray, t: np.ndarray, B, *, t_min: float = 0.1) -> np.ndarray:
    """Invert Eq. 1: J = (I - B) / max(t, t_min) + B, clipped to [0, 1].

    ``t`` is HxW (shared) or HxWx3 (per channel); ``t_min`` (He et al. 2009's t0) keeps the
    division stable where almost nothing of the scene reaches the camera.
    """
    I = as_float_rgb(I, name="I")
    t = np.asarray(t, dtype=np.float32)
    if t.ndim == 2:
        t = t[..., None]
    if t.shape[:2] != I.shape[:2]:
        raise InputError(f"transmission {t.shape[:2]} and image {I.shape[:2]} differ in size")
    B = _vec3(B, "B")
    J = (I - B) / np.maximum(t, t_min) + B
    return np.clip(J, 0.0, 1.0).astype(np.float32)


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
        Fraction of dark pixels where beta_rg > 0 or beta_rb > 0 (or undefined): the attenuation
        ordering beta_R > beta_G, beta_B is broken there.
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
        m[self.dark_index] = ~((br <= 0) & (bb <= 0))
        return m.reshape(self.beta_rg.shape)


def dark_pixels(image: np.ndarray, *, discard: float = 0.0005, fraction: float = 0.001) -> np.ndarray:
    """M_dark of ULAD-Depth Eq. (7): discard the darkest ``discard`` (0.05 %) of pixels by intensity
    (mean of R, G, B; these are sensor noise and clipped shadows), take the next ``fraction``
    (0.1 %). Returns flat indices."""
    gray = np.ascontiguousarray(image, dtype=np.float32).mean(axis=2)
    n = gray.size
    k_skip = int(round(discard * n))
    k_take = max(1, int(round(fraction * n)))
    idx = top_fraction(gray, min(1.0, (k_skip + k_take) / n), largest=False)
    order = np.argsort(gray.ravel()[idx], kind="stable")
    return idx[order][k_skip:k_skip + k_take]


def beta_check(image: np.ndarray, depth: np.ndarray, *, discard: float = 0.0005,
               dark_fraction: float = 0.001, far_fraction: float = 0.001,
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
    if image.max() - image.min() < 1e-6:
        raise InputError("image is constant (all black or saturated): nothing to check")
    B = far_pixels(image, depth, fraction=far_fraction, valid=valid)
    img_for_dark = image if valid is None else np.where(valid[..., None], image, np.inf)
    dark = dark_pixels(img_for_dark, discard=discard, fraction=dark_fraction)
    flat = image.reshape(-1, 3)
    all_idx = np.arange(flat.shape[0], dtype=np.int64)
    maps = _kernels.beta_ratio_maps(flat, all_idx, B.astype(np.float32), np.float32(eps))
    beta_rg = maps[:, 0].reshape(depth.shape)
    beta_rb = maps[:, 1].reshape(depth.shape)
    br, bb = maps[dark, 0], maps[dark, 1]
    ok = np.isfinite(br) & np.isfinite(bb)
    holds = ok & (br <= 0) & (bb <= 0)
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
