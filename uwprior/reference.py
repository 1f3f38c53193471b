"""Plain NumPy/SciPy twins of every Numba kernel and every prior, for tests and benchmarks.

Nothing here uses Numba or OpenCV, except the guided-filter refinement (the priors' ``smooth``
option: the same OpenCV call as the fast path). Patch minima/maxima are
``scipy.ndimage.minimum_filter`` / ``maximum_filter`` with ``mode="reflect"`` (identical to
OpenCV's erode/dilate at the border), Gaussian blurs ``gaussian_filter(mode="mirror")`` (OpenCV's
default BORDER_REFLECT_101), Sobel ``ndimage.sobel``, the median ``median_filter(mode="nearest")``,
CIE L* the sRGB formula.

The tests require ``uwprior.<prior>(img, smooth=None)`` == ``reference.<prior>(img, smooth=None)``
within float32 rounding, and every ``_kernels.f`` == ``reference.f``. ``bench/bench_priors.py``
times these functions as the "plain NumPy/SciPy" baseline. The flsea_dev reference numbers in the
data README (DCP, UDCP, MIP, ULAD with patch 15) are reproduced by these functions with
``smooth=None``.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

from .colour import LUMA_BT601, LUMA_BT601_MATLAB
from .filters import smooth_map
from .io import as_float_rgb
from .result import PriorResult

# the constants are shared with the public modules (only the code is twinned here)
LUMA = LUMA_BT601
LUMA_ULAD_RELEASED = LUMA_BT601_MATLAB


# ============================================================================ kernel twins
def channel_min_scaled(img, inv_a, use):
    return np.min(np.where(use[None, None, :], img * inv_a, np.float32(np.inf)), axis=2)


def attenuation_degree(img):
    r = img[..., 0]
    return np.sqrt((r - img[..., 1]) ** 2 + (r - img[..., 2]) ** 2).astype(np.float32)


def top_k_indices(key, k, largest):
    key = np.asarray(key).ravel()
    order = np.argsort(-key if largest else key, kind="stable")
    thr = key[order[k - 1]]
    beyond = np.flatnonzero(key > thr if largest else key < thr)
    ties = np.flatnonzero(key == thr)[: k - beyond.size]
    return np.concatenate([beyond, ties]).astype(np.int64)


def indices_by_threshold(key, thr, k, largest):
    beyond = np.flatnonzero(key > thr if largest else key < thr)
    ties = np.flatnonzero(key == thr)[: k - beyond.size]
    return np.concatenate([beyond, ties])[:k].astype(np.int64)


def mean_at(img_flat, idx):
    return img_flat[idx].astype(np.float64).mean(axis=0) if idx.size else np.zeros(img_flat.shape[1])


def beta_ratio_maps(img, idx, b, eps):
    px = img[idx]
    dr = px[:, :1] - b[0]
    dc = px[:, 1:] - b[1:]
    num = b[1:] * dr
    den = b[0] * dc
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = num / den
        out = np.where((np.abs(den) < eps) | ~(ratio > 0), np.nan, np.log(ratio))
    return out.astype(np.float32)


def min_channels_affine(img, scale, offset):
    return np.min(img * scale + offset, axis=2)


def red_and_max_gb(img):
    return np.stack([img[..., 0], np.maximum(img[..., 1], img[..., 2])], axis=2)


def linear_red_maxgb(img, coef):
    return (coef[0] + coef[1] * img[..., 0] + coef[2] * np.maximum(img[..., 1], img[..., 2])
            ).astype(np.float32)


def weighted_channels(img, weight):
    return (weight[0] * img[..., 0] + weight[1] * img[..., 1] + weight[2] * img[..., 2]
            ).astype(np.float32)


def rmi_map(img, luma, coef):
    m = np.stack([img[..., 0], np.maximum(img[..., 1], img[..., 2]),
                  weighted_channels(img, luma)], axis=2)
    return m, linear_red_maxgb(img, coef)


def affine_clip(x, a, b, lo, hi):
    return np.clip(a + b * x, lo, hi).astype(np.float32)


def argmax_power_at(img_flat, idx, power):
    v = np.abs(img_flat[idx].astype(np.float64)) ** power
    return int(idx[np.argmax(v.sum(axis=1))])


def max_abs_diff_scaled(img, ref, scale):
    return np.max(np.abs(img - ref) * scale, axis=2)


def outer_scale(d, coef):
    return (d[..., None] * coef).astype(np.float32)


def channel_stats(img, thr):
    flat = img.reshape(-1, img.shape[2]).astype(np.float64)
    return flat.mean(axis=0), (flat > thr).mean(axis=0)


def mean_abs_diff(gray, blurred):
    return (np.abs(gray[None] - blurred).sum(axis=0) * np.float32(1.0 / blurred.shape[0])
            ).astype(np.float32)


def ibla_depth(red_max, mip_diff, sharp, lo, scale, theta_a, theta_b):
    ta, tb = np.float32(theta_a), np.float32(theta_b)
    d_r, d_d, d_b = (1 - (m - lo[i]) * scale[i] for i, m in enumerate((red_max, mip_diff, sharp)))
    return (tb * (ta * d_d + (1 - ta) * d_r) + (1 - tb) * d_b).astype(np.float32)


def _stretch_params(*maps):
    lo = np.array([m.min() for m in maps], np.float32)
    span = np.array([m.max() for m in maps], np.float32) - lo
    scale = np.array([np.float32(1.0) / s if s > 1e-12 else 0.0 for s in span], np.float32)
    return lo, scale


def linear_fit_channels(x, img):
    a = np.stack([np.ones(x.size), x.ravel().astype(np.float64)], axis=1)
    y = img.reshape(-1, img.shape[2]).astype(np.float64)
    if np.var(x.astype(np.float64)) <= 1e-12:  # as the kernel: constant to rounding
        return np.stack([y.mean(axis=0), np.zeros(y.shape[1])], axis=1)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return coef.T


QUADTREE_TIE = 1e-9  # as _kernels.QUADTREE_TIE: quadrant scores this close are a tie


def quadtree_region(key, min_size, variance, largest):
    r0, r1, c0, c1 = 0, key.shape[0], 0, key.shape[1]
    while r1 - r0 >= 2 * min_size and c1 - c0 >= 2 * min_size:
        rm, cm = r0 + (r1 - r0) // 2, c0 + (c1 - c0) // 2
        quads = [(r0, rm, c0, cm), (r0, rm, cm, c1), (rm, r1, c0, cm), (rm, r1, cm, c1)]
        stats = [key[a:b, c:d].astype(np.float64) for a, b, c, d in quads]
        score = np.array([s.var() if variance else s.mean() for s in stats]) * (-1.0 if largest else 1.0)
        best = int(np.flatnonzero(score <= score.min() + QUADTREE_TIE)[0])  # ties: first
        r0, r1, c0, c1 = quads[best]
    return np.array([r0, r1, c0, c1], np.int64)


def quantize_u8(x):
    return np.rint(np.clip(x, 0, 1).astype(np.float32) * np.float32(255.0)).astype(np.uint8)


def median_u8(img, k):
    return ndi.median_filter(img, size=k, mode="nearest")


def min_abs_affine(img, ref, scale, offset):
    return np.min(np.abs(img - ref) * scale + offset, axis=2)


def split_difference(both):
    return both[..., 0].copy(), (both[..., 0] - both[..., 1]).astype(np.float32)


# ============================================================================ shared steps
def _img(image):
    return np.ascontiguousarray(as_float_rgb(image))


def min_filter(x, patch):
    size = (patch, patch) + (1,) * (x.ndim - 2)
    return ndi.minimum_filter(x, size=size, mode="reflect")


def max_filter(x, patch):
    size = (patch, patch) + (1,) * (x.ndim - 2)
    return ndi.maximum_filter(x, size=size, mode="reflect")


def top_fraction(key, fraction, largest=True):
    key = np.asarray(key, np.float32).ravel()
    return top_k_indices(key, max(1, int(round(fraction * key.size))), largest)


def dark_channel(img, patch, channels=(0, 1, 2), background=None):
    a = np.ones(3, np.float32) if background is None else np.maximum(background, 1e-3)
    ch = list(channels)
    return min_filter((img[..., ch] * (np.float32(1.0) / a[ch]).astype(np.float32)).min(axis=2),
                      patch)


def _mean_rgb(img, idx):
    return img.reshape(-1, 3)[idx].astype(np.float64).mean(axis=0).astype(np.float32)


def nearest_point(img, B):
    scale = (1.0 / np.maximum(np.maximum(B, 1.0 - B), 1e-6)).astype(np.float32)
    return float(1.0 - (np.abs(img - B) * scale).max())


def _smooth_t(img, t, smooth, lo, hi):
    if smooth not in (None, "none"):
        t = np.clip(smooth_map(img, t, smooth), lo, hi).astype(np.float32)
    return t, (-np.log(t)).astype(np.float32)


# ============================================================================ priors
def dcp(image, *, patch=15, omega=0.95, t0=0.1, fraction=0.001, select="mean", smooth=None):
    img = _img(image)
    dark = dark_channel(img, patch)
    idx = top_fraction(dark, fraction)
    px = img.reshape(-1, 3)[idx].astype(np.float64)
    A = (px.mean(axis=0) if select == "mean" else px[np.argmax(px.sum(axis=1))]).astype(np.float32)
    dark_ia = dark_channel(img, patch, background=A)
    t = np.clip(1 - np.float32(omega) * dark_ia, t0, 1.0).astype(np.float32)
    t, depth = _smooth_t(img, t, smooth, t0, 1.0)
    return PriorResult("dcp", depth, transmission=t, background=A,
                       extras={"dark_channel": dark, "dark_channel_normalised": dark_ia})


def udcp(image, *, patch=15, omega=0.95, t_range=(0.1, 1.0), fraction=0.001, smooth=None):
    img = _img(image)
    dark = dark_channel(img, patch, channels=(1, 2))
    B = _mean_rgb(img, top_fraction(dark, fraction))
    dark_ia = dark_channel(img, patch, channels=(1, 2), background=B)
    t = np.clip(1 - np.float32(omega) * dark_ia, *t_range).astype(np.float32)
    t, depth = _smooth_t(img, t, smooth, *t_range)
    return PriorResult("udcp", depth, transmission=t, background=B,
                       extras={"dark_channel": dark, "dark_channel_normalised": dark_ia})


def _mip_difference(img, patch):
    red_max = max_filter(img[..., 0], patch)
    return red_max - max_filter(img[..., 1:].max(axis=2), patch), red_max


def mip(image, *, patch=15, t_min=0.01, smooth=None):
    img = _img(image)
    diff, _ = _mip_difference(img, patch)
    t = diff + np.float32(1.0 - diff.max())
    B = img.reshape(-1, 3)[np.argmin(diff)].copy()  # = argmin t; no float32 rounding ties
    t = np.clip(t, t_min, 1.0).astype(np.float32)
    t, depth = _smooth_t(img, t, smooth, t_min, 1.0)
    return PriorResult("mip", depth, transmission=t, background=B, extras={"mip_difference": diff})


ULAP_COEF = (0.51157954, 0.50516165, -0.90511117)  # uwprior.priors.ulap.ULAP_COEF says where from
NRER = (0.83, 0.95, 0.97)


def ulap(image, *, patch=15, fraction=0.001, tail=0.0005, d_inf=8.0, smooth=None):
    img = _img(image)
    mu0, mu1, mu2 = (np.float32(c) for c in ULAP_COEF)
    d_lin = (mu0 + mu2 * img[..., 0] + mu1 * img[..., 1:].max(axis=2)).astype(np.float32)
    lo, hi = np.quantile(d_lin, [tail, 1.0 - tail])
    d = np.clip((d_lin - lo) / (hi - lo), 0, 1).astype(np.float32) if hi > lo else 0 * d_lin
    if smooth not in (None, "none"):
        d = np.clip(smooth_map(img, d, smooth), 0.0, 1.0).astype(np.float32)
    px = img.reshape(-1, 3)[top_fraction(d_lin, fraction)]
    B = px[np.argmax((px.astype(np.float64) ** 2).sum(axis=1))].copy()
    d_f = np.float32(d_inf) * (d + np.float32(nearest_point(img, B)))
    t = np.exp(np.log(np.asarray(NRER))[None, None, :] * d_f[..., None]).astype(np.float32)
    return PriorResult("ulap", d, transmission=t, background=B,
                       extras={"linear_depth": d_lin, "d_f": d_f})


def _sigmoid(a, v, s=32.0):
    return float(1.0 / (1.0 + np.exp(-s * (a - v))))


def _quadtree_mean(img, key, variance, largest, min_size):
    r0, r1, c0, c1 = quadtree_region(key, min_size, variance, largest)
    return img[r0:r1, c0:c1].reshape(-1, 3).astype(np.float64).mean(axis=0)


def ibla(image, *, patch=15, fraction=0.001, min_size=16, d_inf=8.0, beta_r=1.0 / 7.0,
         smooth=None):
    img = _img(image)
    n = 4
    gray = weighted_channels(img, LUMA)
    blurred = []
    for i in range(1, n + 1):
        r = 2 ** i * n + 1
        blurred.append(ndi.gaussian_filter(gray, sigma=r, truncate=((r - 1) // 2) / r,
                                           mode="mirror"))
    sharp = max_filter(mean_abs_diff(gray, np.stack(blurred)), patch)
    diff, red_max = _mip_difference(img, patch)
    cands = np.stack([
        _mean_rgb(img, top_fraction(dark_channel(img, patch), fraction)),
        _quadtree_mean(img, gray, True, False, min_size),
        _quadtree_mean(img, sharp, False, False, min_size),
    ]).astype(np.float64)
    above = (img.reshape(-1, 3) > np.float32(0.5)).mean(axis=0)
    alpha = np.array([_sigmoid(a, 0.2) for a in above])
    B = (alpha * cands.max(axis=0) + (1 - alpha) * cands.min(axis=0)).astype(np.float32)
    theta_a = _sigmoid(float(B.mean()), 0.5)
    theta_b = _sigmoid(float(img[..., 0].astype(np.float64).mean()), 0.1)
    lo, scale = _stretch_params(red_max, diff, sharp)
    d_n = ibla_depth(red_max, diff, sharp, lo, scale, theta_a, theta_b)
    if smooth not in (None, "none"):
        d_n = np.clip(smooth_map(img, d_n, smooth), 0.0, 1.0).astype(np.float32)
    d_a = np.float32(d_inf) * (d_n + np.float32(nearest_point(img, B)))
    lam = np.array([620.0, 540.0, 450.0])
    Bc = np.maximum(B.astype(np.float64), 1e-3)
    beta = beta_r * Bc[0] * (-0.00113 * lam + 1.62517) / (Bc * (-0.00113 * lam[0] + 1.62517))
    t = np.exp(-beta[None, None, :] * d_a[..., None]).astype(np.float32)
    return PriorResult("ibla", d_n, transmission=t, background=B,
                       extras={"blurriness": sharp, "red_max": red_max, "mip_difference": diff,
                               "bl_candidates": cands.astype(np.float32), "d_a": d_a})


def _stretch(x):
    lo, hi = float(x.min()), float(x.max())
    return ((x - lo) / (hi - lo)).astype(np.float32) if hi > lo else np.zeros_like(x)


def gdcp(image, *, patch=15, t0=0.2, fraction=0.001, trans_filter="median", smooth=None):
    img = _img(image)
    y = weighted_channels(img, LUMA)
    g = np.hypot(ndi.sobel(y, axis=1, mode="nearest"), ndi.sobel(y, axis=0, mode="nearest"))
    grad = _stretch(max_filter(g.astype(np.float32), patch))
    fit = linear_fit_channels(1 - grad, img)
    w = np.tanh(4 * np.abs(fit[:, 1])).astype(np.float32)
    s = (fit[:, 1] <= 0).astype(np.float32)
    D = np.min(w * min_filter(np.abs(s - img), patch) + (1 - w), axis=2)
    A = _mean_rgb(img, top_fraction(D, fraction))
    raw = np.max(np.abs(A - img) / np.maximum(np.maximum(A, 1 - A), 1e-6), axis=2)
    if trans_filter == "max":
        T = np.clip(max_filter(raw, patch), 0, 1)
    else:
        T = median_u8(quantize_u8(raw), patch).astype(np.float32) * np.float32(1 / 255)
    lo, hi = float(T.min()), float(T.max())
    r_lo, r_hi = (t0, hi) if hi > t0 else ((t0 * hi, hi) if hi > 0 else (t0, t0))
    t = (T - lo) / (hi - lo) * (r_hi - r_lo) + r_lo if hi > lo else np.full_like(T, r_hi)
    t = np.clip(t, r_lo, 1.0).astype(np.float32)
    t, depth = _smooth_t(img, t, smooth, r_lo, 1.0)
    return PriorResult("gdcp", depth, transmission=t, background=A,
                       extras={"generalized_dark_channel": D, "gradient": grad,
                               "fit": fit.astype(np.float32)})


RMI_COEF = (0.46353632, 0.49598983, -0.38875134)


def rmi(image, *, patch=15, smooth=None):
    img = _img(image)
    m, p = rmi_map(img, LUMA, np.asarray(RMI_COEF, np.float32))
    depth = (1.0 - smooth_map(img, p, smooth)).astype(np.float32)
    return PriorResult("rmi", depth, extras={"rmi": m, "projection": p})


# ---------------------------------------------------------------- ULAD / AIS (lead's ulad.py)
def ulad_attenuation_degree(image, *, patch=15, variant="paper"):
    img = _img(image)
    src = min_filter(img, patch) if variant == "paper" else img
    return attenuation_degree(src)


def sobel_magnitude(gray):
    g = gray.astype(np.float32)
    mag = np.hypot(ndi.sobel(g, axis=1, mode="constant"), ndi.sobel(g, axis=0, mode="constant"))
    return _stretch(mag.astype(np.float32))


def lab_lightness(img):
    """CIE L* / 100 of sRGB (D65), the formula OpenCV's RGB2Lab implements (OpenCV uses a
    tabulated gamma: results agree to ~2e-3)."""
    lin = np.where(img <= 0.04045, img / 12.92, ((img + 0.055) / 1.055) ** 2.4)
    y = lin @ np.array([0.212671, 0.715160, 0.072169])
    return (np.where(y > 0.008856, 116.0 * np.cbrt(y) - 16.0, 903.3 * y) / 100.0).astype(np.float32)


def ais(image, *, patch=15, variant="paper"):
    img = _img(image)
    if variant == "paper":
        lum = lab_lightness(img)
        return np.stack([ulad_attenuation_degree(img, patch=patch), lum, sobel_magnitude(lum)],
                        axis=2)
    gray = (img @ LUMA_ULAD_RELEASED).astype(np.float32)
    return np.stack([sobel_magnitude(gray), attenuation_degree(img), gray], axis=2)


def ulad(image, *, patch=15, variant="paper", smooth=None):
    img = _img(image)
    ad = ulad_attenuation_degree(img, patch=patch, variant=variant)
    return PriorResult("ulad", smooth_map(img, ad, smooth).astype(np.float32), extras={"ad": ad})


def ais_prior(image, *, patch=15, variant="paper"):
    m = ais(image, patch=patch, variant=variant)
    return PriorResult("ais", np.ascontiguousarray(m[..., 0 if variant == "paper" else 1]),
                       extras={"ais": m})


#: method name -> reference function, mirroring :data:`uwprior.METHODS`
PRIORS = {"dcp": dcp, "udcp": udcp, "mip": mip, "ulap": ulap, "ibla": ibla, "gdcp": gdcp,
          "rmi": rmi, "ulad": ulad, "ais": ais_prior}


def bilinear_clamped(img, map_x, map_y):
    from scipy.ndimage import map_coordinates

    h, w = img.shape
    return map_coordinates(img, [np.clip(map_y, 0, h - 1), np.clip(map_x, 0, w - 1)], order=1, mode="nearest")


def flow_consistency(fwd, bwd, fb_pixels):
    f = np.asarray(fwd, dtype=np.float64)
    h, w = f.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    map_x, map_y = u + f[..., 0], v + f[..., 1]
    b = np.asarray(bwd, dtype=np.float64)
    bx = bilinear_clamped(np.ascontiguousarray(b[..., 0]), map_x, map_y)
    by = bilinear_clamped(np.ascontiguousarray(b[..., 1]), map_x, map_y)
    err = np.hypot(f[..., 0] + bx, f[..., 1] + by)
    inside = (map_x >= 0) & (map_x <= w - 1) & (map_y >= 0) & (map_y <= h - 1)
    return map_x, map_y, inside & (err <= fb_pixels + 0.05 * np.hypot(f[..., 0], f[..., 1]))
