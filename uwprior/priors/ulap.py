"""Underwater light attenuation prior, ULAP (Song, Wang, Zhao & Liu 2018).

Scene depth is a linear function of the difference between the brightest of G, B and the red
channel, with coefficients fitted by the authors on 500 hand-labelled depth maps.

Reference
---------
W. Song, Y. Wang, D. Huang, D. Tjondronegoro, "A Rapid Scene Depth Estimation Model Based on
Underwater Light Attenuation Prior for Underwater Image Restoration", PCM 2018 (the linear model
and its fitted coefficients; stretching and guided-filter refinement; background light from the
farthest 0.1 %; the nearest point d_0, d_f = D_inf (d + d_0) and the transmissions from the
residual energy ratios). Section and equation numbers are not quoted: they were not checked
against the paper here.
"""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..background import top_fraction
from ..errors import InputError
from ..filters import smooth_alias, smooth_map
from ..result import PriorResult
from ._common import check_range, exp_transmission, prepare

#: mu_0, mu_1 (for max(G, B)), mu_2 (for R) on intensities in [0, 1], as in the widely copied public
#: Python implementation of ULAP; the values printed with the model (Song et al.) are
#: (0.53214829, 0.51309827, -0.91066194). After the 0.05 % stretch only mu_1 / |mu_2|
#: matters (0.558 here, 0.563 there): the stretched depth differs by at most 0.015 on
#: data_samples/underwater, and every measured table of the project uses these
ULAP_COEF = (0.51157954, 0.50516165, -0.90511117)
#: residual energy ratios Nrer of R, G, B per metre (Song et al. 2018; ocean water)
NRER = (0.83, 0.95, 0.97)
#: D_inf, the assumed distance in metres of the farthest scene point
D_INF = 8.0


def linear_depth(image: np.ndarray) -> np.ndarray:
    """ULAP's model d = mu_0 + mu_1 max(G, B) + mu_2 R -> float32 HxW, larger = farther, unscaled."""
    img = prepare(image)
    return _linear(img)


def _linear(img):
    coef = np.array([ULAP_COEF[0], ULAP_COEF[2], ULAP_COEF[1]], np.float32)  # c0, R, max(G,B)
    return _kernels.linear_red_maxgb(img, coef)


def _quantile_pair(x: np.ndarray, q: float) -> tuple[float, float]:
    """np.quantile(x, [q, 1 - q]) (linear interpolation) with two O(n) selections."""
    x = x.ravel()
    n = x.size
    out = []
    for p in (q, 1.0 - q):
        pos = p * (n - 1)
        k = int(np.floor(pos))
        frac = pos - k
        if k + 1 >= n:
            out.append(float(x.max()))
            continue
        part = np.partition(x, k)
        a = float(part[k])
        b = float(part[k + 1:].min())
        out.append(a + (b - a) * frac if frac < 0.5 else b - (b - a) * (1.0 - frac))
    return out[0], out[1]


def tail_stretch(m: np.ndarray, tail: float = 0.0005) -> np.ndarray:
    """Clip the lowest and highest ``tail`` (0.05 %) and stretch to [0, 1] (Song et al. 2018).
    A constant map gives zeros."""
    m = np.ascontiguousarray(m, dtype=np.float32)
    lo, hi = _quantile_pair(m, tail)
    if hi - lo <= 1e-12:
        return np.zeros_like(m)
    return _kernels.affine_clip(m, np.float32(-lo / (hi - lo)), np.float32(1.0 / (hi - lo)),
                                np.float32(0.0), np.float32(1.0))


def nearest_point(image: np.ndarray, B: np.ndarray) -> float:
    """d_0 = 1 - max over x, c of |B_c - I_c(x)| / max(B_c, 1 - B_c) (Song et al. 2018, after
    Peng & Cosman 2017): the relative distance of the nearest scene point, in [0, 1].
    The peer's bug (an image row used as a channel, d_0 = 0) is not reproduced."""
    img = np.ascontiguousarray(image, dtype=np.float32)
    B = np.asarray(B, np.float32)
    if img.ndim != 3 or img.shape[2] != 3 or B.shape != (3,):  # the kernel reads 3 channels, unchecked
        raise InputError(f"nearest_point needs an HxWx3 image and 3 values of B, got {img.shape}, {B.shape}")
    scale = (1.0 / np.maximum(np.maximum(B, 1.0 - B), 1e-6)).astype(np.float32)
    return float(1.0 - _kernels.max_abs_diff_scaled(img, B, scale).max())


@smooth_alias
def ulap(image: np.ndarray, *, patch: int = 15, fraction: float = 0.001, tail: float = 0.0005,
         d_inf: float = D_INF, smooth: str | None = None) -> PriorResult:
    """ULAP depth, background light and per-channel transmissions.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Unused by ULAP's per-pixel model itself; kept so that every prior takes the same options,
        and the image must still be at least this large.
    fraction : float
        B is chosen among the farthest ``fraction`` (0.1 %) of the unrefined linear depth: the
        pixel of largest RGB norm.
    tail : float
        Fraction clipped at each end before stretching to [0, 1] (0.05 %).
    d_inf : float
        D_inf in metres (8), the scale of ``extras["d_f"]`` and of the transmissions.
    smooth : {None, "none", "guided", "fast"}
        Refinement of the stretched depth: None (default), "guided" (colour guided filter r=50,
        eps=1e-3, as in the paper) or "fast" (the same at 1/4 resolution).

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW in [0, 1], the stretched (and refined) ULAP depth, relative, larger
        = farther. ``transmission``: float32 HxWx3 (R, G, B) = Nrer_c ** d_f, high = near.
        ``background``: B (3,). ``extras``: ``"linear_depth"`` (the linear model, unstretched), ``"d_f"``
        (D_inf (d + d_0), metres only if D_inf is right), ``"d_0"`` (scalar array).
    """
    img = prepare(image, patch)
    tail = check_range("tail", tail, 0.0, 0.49)
    d_inf = check_range("d_inf", d_inf, 1e-6, 1e6)
    d_lin = _linear(img)
    d = tail_stretch(d_lin, tail)
    if smooth not in (None, "none"):
        d = np.clip(smooth_map(img, d, smooth), 0.0, 1.0).astype(np.float32)
    idx = top_fraction(d_lin, fraction, largest=True)
    flat = img.reshape(-1, 3)
    B = flat[_kernels.argmax_power_at(flat, idx, 2)].copy()
    d0 = nearest_point(img, B)
    d_f = (np.float32(d_inf) * (d + np.float32(d0))).astype(np.float32)
    t = exp_transmission(d_f, -np.log(np.asarray(NRER, np.float64)))
    return PriorResult("ulap", d, transmission=t, background=B,
                       extras={"linear_depth": d_lin, "d_f": d_f, "d_0": np.float32(d0)},
                       params={"patch": patch, "fraction": fraction, "tail": tail,
                               "d_inf": d_inf, "smooth": smooth})
