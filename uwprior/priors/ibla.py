"""Image blurriness and light absorption, IBLA (Peng & Cosman 2017).

Three depth cues, each stretched to [0, 1] and fused by how bright the background light and the red
channel are: the largest red value in a patch (d_R), the maximum intensity difference of MIP (d_D)
and the image blurriness (d_B).

Reference
---------
Y.-T. Peng, P. C. Cosman, "Underwater Image Restoration Based on Image Blurriness and Light
Absorption", IEEE TIP 26(4), 2017: the multi-scale blurriness map, the background light (three
candidates, sigmoid fusion), the depth fusion, d_0 and the metric-scaled depth, the transmissions
(with Zhao et al. 2015's scattering model for G and B). Equation numbers are not quoted: they were
not checked against the paper here; constants follow the project's notes (PEERS.md).
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import _kernels
from ..background import dark_channel, ibla_fusion, mean_of, quadtree, top_fraction
from ..colour import LUMA_BT601
from ..filters import max_filter, smooth_alias, smooth_map
from ..result import PriorResult
from ._common import check_range, exp_transmission, prepare
from .mip import _difference
from .ulap import nearest_point

#: n of the blurriness map: Gaussian blurs of size and sigma r_i = 2^i n + 1, i = 1..n (9..65)
N_SCALES = 4
#: D_inf in metres, the assumed distance of the farthest point
D_INF = 8.0
#: beta_R in 1/m of t_R = exp(-beta_R d_a) (1/7, within the paper's range [1/8, 1/5])
BETA_R = 1.0 / 7.0
#: Zhao et al. 2015 scattering model b(lambda) ~ m lambda + i, and the R, G, B wavelengths (nm)
ZHAO_M, ZHAO_I = -0.00113, 1.62517
WAVELENGTHS = (620.0, 540.0, 450.0)


def _sigmoid(a: float, v: float, s: float = 32.0) -> float:
    return float(1.0 / (1.0 + np.exp(-s * (a - v))))


def gaussian_kernel(size: int) -> np.ndarray:
    """1-D Gaussian of ``size`` taps and sigma = ``size`` (the paper's G^{r,r}), normalised."""
    r = (size - 1) // 2
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / size) ** 2)
    return (g / g.sum()).astype(np.float32)


def blurriness(image: np.ndarray, *, patch: int = 15, n: int = N_SCALES) -> np.ndarray:
    """Peng & Cosman 2017's blurriness: P_r = max_patch((1/n) sum_i |I_g - G^{r_i, r_i} * I_g|).

    I_g is the BT.601 gray image, r_i = 2^i n + 1. Despite the paper's name the map is large where
    the image is *sharp* (near) and small where it is blurred (far); d_B = 1 - Fs(P_r).
    Returns float32 HxW. The paper's hole filling by morphological reconstruction is not applied.
    """
    img = prepare(image, patch)
    return _blurriness(img, patch, n)


def _blurriness(img, patch, n):
    gray = _kernels.weighted_channels(img, LUMA_BT601)
    stack = np.empty((n,) + gray.shape, np.float32)
    for i in range(1, n + 1):
        k = gaussian_kernel(2 ** i * n + 1)
        cv2.sepFilter2D(gray, cv2.CV_32F, k, k, dst=stack[i - 1], borderType=cv2.BORDER_REFLECT_101)
    return max_filter(_kernels.mean_abs_diff(gray, stack), patch)


@smooth_alias
def ibla(image: np.ndarray, *, patch: int = 15, fraction: float = 0.001, min_size: int = 16,
         d_inf: float = D_INF, beta_r: float = BETA_R,
         smooth: str | None = None) -> PriorResult:
    """IBLA depth, background light and per-channel transmissions.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Window of the patch maxima (red, MIP, blurriness) and of the dark channel (15).
    fraction : float
        First BL candidate: mean colour of the brightest ``fraction`` (0.1 %) of the RGB dark
        channel.
    min_size : int
        Quadtree stop size (pixels) of the second (lowest luma variance) and third (blurriest)
        candidates, see :func:`uwprior.background.quadtree`.
    d_inf, beta_r : float
        D_inf (8 m) and beta_R (1/7 per m) that turn d_n into a range and t_R.
    smooth : {None, "none", "guided", "fast"}
        Refinement of the fused depth d_n: None (default), "guided" (colour guided filter r=50,
        eps=1e-3) or "fast" (the same at 1/4 resolution). The paper refines the transmission, a
        monotone function of d_n.

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW in [0, 1], the fused d_n, relative, larger = farther.
        ``transmission``: float32 HxWx3 (R, G, B), high = near. ``background``: fused B (3,).
        ``extras``: ``"blurriness"`` (P_r), ``"red_max"``, ``"mip_difference"``,
        ``"bl_candidates"`` (3, 3), ``"theta"`` (theta_a, theta_b), ``"d_a"`` (D_inf (d_n + d_0),
        metres only if D_inf is right).
    """
    img = prepare(image, patch)
    d_inf = check_range("d_inf", d_inf, 1e-6, 1e6)
    beta_r = check_range("beta_r", beta_r, 1e-6, 1e3)
    sharp = _blurriness(img, patch, N_SCALES)
    diff, red_max = _difference(img, patch)
    cands = np.stack([
        mean_of(img, top_fraction(dark_channel(img, patch=patch), fraction, largest=True)),
        quadtree(img, statistic="variance", select="min", min_size=min_size),
        quadtree(img, sharp, statistic="mean", select="min", min_size=min_size),
    ])
    B = ibla_fusion(img, cands)
    means, _ = _kernels.channel_stats(img, np.float32(0.5))
    theta_a = _sigmoid(float(B.mean()), 0.5)
    theta_b = _sigmoid(float(means[0]), 0.1)
    lo, scale = stretch_params(red_max, diff, sharp)
    d_n = _kernels.ibla_depth(red_max, diff, sharp, lo, scale, theta_a, theta_b)
    if smooth not in (None, "none"):
        d_n = np.clip(smooth_map(img, d_n, smooth), 0.0, 1.0).astype(np.float32)
    d0 = nearest_point(img, B)
    d_a = (np.float32(d_inf) * (d_n + np.float32(d0))).astype(np.float32)
    t = exp_transmission(d_a, transmission_coefficients(B, beta_r))
    return PriorResult("ibla", d_n, transmission=t, background=B,
                       extras={"blurriness": sharp, "red_max": red_max, "mip_difference": diff,
                               "bl_candidates": cands.astype(np.float32),
                               "theta": np.array([theta_a, theta_b], np.float32), "d_a": d_a},
                       params={"patch": patch, "fraction": fraction, "min_size": min_size,
                               "d_inf": d_inf, "beta_r": beta_r, "smooth": smooth})


def stretch_params(*maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, scale) float32 arrays of the min-max stretch Fs(x) = (x - lo) * scale of each map;
    scale 0 for a constant map (it stretches to 0)."""
    lo = np.array([m.min() for m in maps], np.float32)
    span = np.array([m.max() for m in maps], np.float32) - lo
    scale = np.where(span > 1e-12, np.float32(1.0) / np.maximum(span, np.float32(1e-30)),
                     np.float32(0.0)).astype(np.float32)
    return lo, scale


def transmission_coefficients(B: np.ndarray, beta_r: float = BETA_R) -> np.ndarray:
    """beta_k = beta_R * B_R (m lambda_k + i) / (B_k (m lambda_R + i)) (Peng & Cosman 2017 after
    Zhao et al. 2015) -> float32 (3,) for R, G, B; B is clipped to >= 1e-3."""
    B = np.maximum(np.asarray(B, np.float64), 1e-3)
    lam = np.asarray(WAVELENGTHS)
    ratio = B[0] * (ZHAO_M * lam + ZHAO_I) / (B * (ZHAO_M * lam[0] + ZHAO_I))
    return (beta_r * ratio).astype(np.float32)
