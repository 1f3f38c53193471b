"""Private Numba kernels. Each has a plain NumPy twin in :mod:`uwprior.reference` and a test.

Kernels take contiguous float32 arrays, preallocated by the public wrapper, and do one thing.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def channel_min_scaled(img, inv_a, use):
    """min over channels c with use[c] of img[..., c] * inv_a[c] -> HxW float32."""
    h, w, nc = img.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            m = np.float32(np.inf)
            for c in range(nc):
                if use[c]:
                    v = img[i, j, c] * inv_a[c]
                    if v < m:
                        m = v
            out[i, j] = m
    return out


@nb.njit(cache=True, nogil=True)
def attenuation_degree(img):
    """AD = sqrt((R-G)^2 + (R-B)^2) per pixel of an HxWx3 array (ULAD-Depth Eq. 3)."""
    h, w, _ = img.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            r = img[i, j, 0]
            dg = r - img[i, j, 1]
            db = r - img[i, j, 2]
            out[i, j] = np.sqrt(dg * dg + db * db)
    return out


@nb.njit(cache=True, nogil=True)
def top_k_indices(key, k, largest):
    """Flat indices of the k largest (or smallest) values of a 1-D key; ties by lower index."""
    n = key.size
    if largest:
        thr = np.partition(key, n - k)[n - k]
    else:
        thr = np.partition(key, k - 1)[k - 1]
    out = np.empty(k, np.int64)
    m = 0
    for i in range(n):  # strictly beyond the threshold first
        v = key[i]
        if (largest and v > thr) or ((not largest) and v < thr):
            out[m] = i
            m += 1
    for i in range(n):  # then ties, in index order, until k
        if m >= k:
            break
        if key[i] == thr:
            out[m] = i
            m += 1
    return out


@nb.njit(cache=True, nogil=True)
def mean_at(img_flat, idx):
    """Mean over rows idx of an (N, C) array -> (C,) float64."""
    c = img_flat.shape[1]
    acc = np.zeros(c, np.float64)
    for t in range(idx.size):
        for ch in range(c):
            acc[ch] += img_flat[idx[t], ch]
    return acc / max(idx.size, 1)


@nb.njit(cache=True, nogil=True)
def beta_ratio_maps(img, idx, b, eps):
    """ULAD-Depth Eq. (8) at pixels idx of an (N, 3) image: beta^{R,G}, beta^{R,B}.

    beta^{c1,R} = ln( B^{c1} (I^R - B^R) / (B^R (I^{c1} - B^{c1})) ); NaN where a ratio is not
    positive (the pixel cannot be explained by the model with J = 0).
    """
    n = idx.size
    out = np.empty((n, 2), np.float32)
    for t in range(n):
        p = idx[t]
        dr = img[p, 0] - b[0]
        for k in range(2):
            c = k + 1
            dc = img[p, c] - b[c]
            num = b[c] * dr
            den = b[0] * dc
            if abs(den) < eps or num / den <= 0.0:
                out[t, k] = np.nan
            else:
                out[t, k] = np.log(num / den)
    return out


# ------------------------------------------------------------------ kernels of the classical priors
# All take C-contiguous float32 arrays; small per-channel parameters are float32 (3,) arrays so
# that the arithmetic stays in float32 and matches the NumPy twins in uwprior.reference bit for bit
# wherever a result feeds a discrete choice (top-k, argmin).


@nb.njit(cache=True, nogil=True)
def min_channels_affine(img, scale, offset):
    """min over c of img[..., c] * scale[c] + offset[c] -> HxW float32.

    A dark channel before the patch minimum: scale = 1/A and offset = 0 for the channels used,
    scale = 0 and offset = +inf for the others (He et al. 2009 Eq. 9; Drews et al. 2013)."""
    h, w, nc = img.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            m = img[i, j, 0] * scale[0] + offset[0]
            for c in range(1, nc):
                v = img[i, j, c] * scale[c] + offset[c]
                m = min(m, v)
            out[i, j] = m
    return out


@nb.njit(cache=True, nogil=True)
def red_and_max_gb(img):
    """HxWx2 float32 [R, max(G, B)] of an HxWx3 RGB array (the two sides of the MIP difference)."""
    h, w, _ = img.shape
    out = np.empty((h, w, 2), np.float32)
    for i in range(h):
        for j in range(w):
            out[i, j, 0] = img[i, j, 0]
            out[i, j, 1] = max(img[i, j, 1], img[i, j, 2])
    return out


@nb.njit(cache=True, nogil=True)
def linear_red_maxgb(img, coef):
    """coef[0] + coef[1] * R + coef[2] * max(G, B) per pixel -> HxW float32 (ULAP, UDepth)."""
    h, w, _ = img.shape
    out = np.empty((h, w), np.float32)
    c0, cr, cm = coef[0], coef[1], coef[2]
    for i in range(h):
        for j in range(w):
            out[i, j] = c0 + cr * img[i, j, 0] + cm * max(img[i, j, 1], img[i, j, 2])
    return out


@nb.njit(cache=True, nogil=True)
def weighted_channels(img, weight):
    """sum_c weight[c] * img[..., c] -> HxW float32 (luma / gray)."""
    h, w, _ = img.shape
    out = np.empty((h, w), np.float32)
    w0, w1, w2 = weight[0], weight[1], weight[2]
    for i in range(h):
        for j in range(w):
            out[i, j] = w0 * img[i, j, 0] + w1 * img[i, j, 1] + w2 * img[i, j, 2]
    return out


@nb.njit(cache=True, nogil=True)
def rmi_map(img, luma):
    """UDepth RMI input space: HxWx3 float32 [R, max(G, B), luma . RGB]."""
    h, w, _ = img.shape
    out = np.empty((h, w, 3), np.float32)
    w0, w1, w2 = luma[0], luma[1], luma[2]
    for i in range(h):
        for j in range(w):
            r, g, b = img[i, j, 0], img[i, j, 1], img[i, j, 2]
            out[i, j, 0] = r
            out[i, j, 1] = max(g, b)
            out[i, j, 2] = w0 * r + w1 * g + w2 * b
    return out


@nb.njit(cache=True, nogil=True)
def affine_clip_neglog(x, a, b, lo, hi):
    """t = clip(a + b * x, lo, hi) and -log(t) -> two HxW float32 maps (lo > 0)."""
    h, w = x.shape
    t = np.empty((h, w), np.float32)
    d = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            v = min(max(a + b * x[i, j], lo), hi)
            t[i, j] = v
            d[i, j] = -np.log(v)
    return t, d


@nb.njit(cache=True, nogil=True)
def indices_by_threshold(key, thr, k, largest):
    """Flat indices of the k values of a 1-D key beyond ``thr`` (the k-th largest/smallest value),
    strictly beyond it first, then ties in index order: the same result as :func:`top_k_indices`."""
    n = key.size
    out = np.empty(k, np.int64)
    m = 0
    for i in range(n):
        v = key[i]
        if (largest and v > thr) or ((not largest) and v < thr):
            out[m] = i
            m += 1
    for i in range(n):
        if m >= k:
            break
        if key[i] == thr:
            out[m] = i
            m += 1
    return out


@nb.njit(cache=True, nogil=True)
def argmax_power_at(img_flat, idx, power):
    """The index in idx whose row of an (N, C) array has the largest sum of |value|^power
    (power 1: intensity R+G+B; power 2: squared RGB norm); the first one on ties."""
    best = idx[0]
    best_v = -1.0
    for t in range(idx.size):
        p = idx[t]
        s = 0.0
        for c in range(img_flat.shape[1]):
            v = abs(np.float64(img_flat[p, c]))
            s += v if power == 1 else v ** power
        if s > best_v:
            best_v = s
            best = p
    return best


@nb.njit(cache=True, nogil=True)
def max_abs_diff_scaled(img, ref, scale):
    """max over c of |img[..., c] - ref[c]| * scale[c] -> HxW float32 (GDCP's transmission before
    filtering; with scale = 1 / max(B, 1 - B) also Song 2018 / Peng 2017's nearest-point d_0)."""
    h, w, nc = img.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            m = abs(img[i, j, 0] - ref[0]) * scale[0]
            for c in range(1, nc):
                m = max(m, abs(img[i, j, c] - ref[c]) * scale[c])
            out[i, j] = m
    return out


@nb.njit(cache=True, nogil=True)
def abs_diff_channels(img, ref):
    """|img[..., c] - ref[c]| per channel -> HxWxC float32."""
    h, w, nc = img.shape
    out = np.empty((h, w, nc), np.float32)
    for i in range(h):
        for j in range(w):
            for c in range(nc):
                out[i, j, c] = abs(img[i, j, c] - ref[c])
    return out


@nb.njit(cache=True, nogil=True)
def exp_transmission(d, beta):
    """t_c = exp(-beta[c] * d) -> HxWx3 float32 (per-channel transmission from a depth map)."""
    h, w = d.shape
    nc = beta.size
    out = np.empty((h, w, nc), np.float32)
    for i in range(h):
        for j in range(w):
            for c in range(nc):
                out[i, j, c] = np.exp(-beta[c] * d[i, j])
    return out


@nb.njit(cache=True, nogil=True)
def channel_stats(img, thr):
    """Per-channel mean and fraction of pixels above ``thr`` of an HxWxC array -> two (C,) float64."""
    h, w, nc = img.shape
    s = np.zeros(nc, np.float64)
    above = np.zeros(nc, np.float64)
    for i in range(h):
        for j in range(w):
            for c in range(nc):
                v = img[i, j, c]
                s[c] += v
                if v > thr:
                    above[c] += 1.0
    n = max(h * w, 1)
    return s / n, above / n


@nb.njit(cache=True, nogil=True)
def mean_abs_diff(gray, blurred):
    """(1/n) sum_i |gray - blurred[i]| over the n maps of an (n, H, W) stack -> HxW float32
    (Peng & Cosman 2017 Eq. 7, the initial blurriness map)."""
    n, h, w = blurred.shape
    out = np.empty((h, w), np.float32)
    inv = np.float32(1.0 / n)
    for i in range(h):
        for j in range(w):
            s = np.float32(0.0)
            g = gray[i, j]
            for k in range(n):
                s += abs(g - blurred[k, i, j])
            out[i, j] = s * inv
    return out


@nb.njit(cache=True, nogil=True)
def _minmax_scale(x):
    lo = x[0, 0]
    hi = x[0, 0]
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            v = x[i, j]
            lo = min(lo, v)
            hi = max(hi, v)
    span = hi - lo
    return lo, (np.float32(1.0) / span) if span > 1e-12 else np.float32(0.0)


@nb.njit(cache=True, nogil=True)
def ibla_depth(red_max, mip_diff, sharp, theta_a, theta_b):
    """Peng & Cosman 2017 Eq. 18-21: d_n = theta_b (theta_a d_D + (1 - theta_a) d_R) +
    (1 - theta_b) d_B with d_R = 1 - Fs(red_max), d_D = 1 - Fs(mip_diff), d_B = 1 - Fs(sharp),
    Fs a min-max stretch (a constant map stretches to 0) -> HxW float32 in [0, 1]."""
    h, w = red_max.shape
    lr, sr = _minmax_scale(red_max)
    ld, sd = _minmax_scale(mip_diff)
    lb, sb = _minmax_scale(sharp)
    one = np.float32(1.0)
    ta = np.float32(theta_a)
    tb = np.float32(theta_b)
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            d_r = one - (red_max[i, j] - lr) * sr
            d_d = one - (mip_diff[i, j] - ld) * sd
            d_b = one - (sharp[i, j] - lb) * sb
            out[i, j] = tb * (ta * d_d + (one - ta) * d_r) + (one - tb) * d_b
    return out


@nb.njit(cache=True, nogil=True)
def linear_fit_channels(x, img):
    """Least-squares line img[..., c] ~ a_c + b_c x for each channel -> (C, 2) float64 [a, b]
    (GDCP's intensity-vs-rough-depth fit); b = 0 where x is constant."""
    h, w, nc = img.shape
    n = h * w
    sx = 0.0
    sxx = 0.0
    sy = np.zeros(nc, np.float64)
    sxy = np.zeros(nc, np.float64)
    for i in range(h):
        for j in range(w):
            v = np.float64(x[i, j])
            sx += v
            sxx += v * v
            for c in range(nc):
                y = np.float64(img[i, j, c])
                sy[c] += y
                sxy[c] += v * y
    out = np.zeros((nc, 2), np.float64)
    mx = sx / n
    var = sxx / n - mx * mx
    for c in range(nc):
        my = sy[c] / n
        b = (sxy[c] / n - mx * my) / var if var > 1e-12 else 0.0
        out[c, 0] = my - b * mx
        out[c, 1] = b
    return out


@nb.njit(cache=True, nogil=True)
def _region_stat(key, r0, r1, c0, c1, variance):
    s = 0.0
    ss = 0.0
    for i in range(r0, r1):
        for j in range(c0, c1):
            v = np.float64(key[i, j])
            s += v
            ss += v * v
    n = (r1 - r0) * (c1 - c0)
    m = s / n
    return ss / n - m * m if variance else m


@nb.njit(cache=True, nogil=True)
def quadtree_region(key, min_size, variance, largest):
    """Quadtree search (Peng & Cosman 2017, Sec. III-A): split the region into four quadrants and
    keep the one with the smallest (or largest) mean (or variance) of ``key``, while the region is
    at least 2 * min_size pixels in both directions. Returns [r0, r1, c0, c1] (half-open); on ties
    the first quadrant in the order top-left, top-right, bottom-left, bottom-right."""
    r0, r1, c0, c1 = 0, key.shape[0], 0, key.shape[1]
    while (r1 - r0) >= 2 * min_size and (c1 - c0) >= 2 * min_size:
        rm = r0 + (r1 - r0) // 2
        cm = c0 + (c1 - c0) // 2
        best = 0
        best_v = 0.0
        for q in range(4):
            a0, a1 = (r0, rm) if q < 2 else (rm, r1)
            b0, b1 = (c0, cm) if q % 2 == 0 else (cm, c1)
            v = _region_stat(key, a0, a1, b0, b1, variance)
            if largest:
                v = -v
            if q == 0 or v < best_v:
                best = q
                best_v = v
        if best < 2:
            r1 = rm
        else:
            r0 = rm
        if best % 2 == 0:
            c1 = cm
        else:
            c0 = cm
    out = np.empty(4, np.int64)
    out[0], out[1], out[2], out[3] = r0, r1, c0, c1
    return out


@nb.njit(cache=True, nogil=True)
def channel_range(img):
    """max over channels c of (max - min of img[..., c]) -> float; 0 for a one-colour image."""
    h, w, nc = img.shape
    lo = np.empty(nc, np.float32)
    hi = np.empty(nc, np.float32)
    for c in range(nc):
        lo[c] = img[0, 0, c]
        hi[c] = img[0, 0, c]
    for i in range(h):
        for j in range(w):
            for c in range(nc):
                v = img[i, j, c]
                lo[c] = min(lo[c], v)
                hi[c] = max(hi[c], v)
    r = 0.0
    for c in range(nc):
        r = max(r, np.float64(hi[c] - lo[c]))
    return r


@nb.njit(cache=True, nogil=True)
def affine_clip(x, a, b, lo, hi):
    """clip(a + b * x, lo, hi) -> HxW float32 (a min-max stretch when a = -min/span, b = 1/span)."""
    h, w = x.shape
    out = np.empty((h, w), np.float32)
    for i in range(h):
        for j in range(w):
            out[i, j] = min(max(a + b * x[i, j], lo), hi)
    return out
