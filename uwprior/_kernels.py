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
    return indices_by_threshold(key, thr, k, largest)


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
    """ULAD-Depth Eq. (8) at pixels idx of an (N, 3) image: beta^{G,R}, beta^{B,R}.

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
# Conventions: images are C-contiguous float32 HxWx3 and are walked as one flat array with the
# three channels unrolled (4x faster than a nested loop over channels, which LLVM cannot
# vectorise); small per-channel parameters are float32 (3,) arrays, so the arithmetic stays in
# float32 and matches the NumPy twins in uwprior.reference bit for bit wherever a result feeds a
# discrete choice (top-k, argmin). Transcendentals (log, exp) and plain min/max/sum reductions
# are left to NumPy, whose SIMD versions are several times faster than Numba's scalar loops.
# Reductions inside kernels use _REDUCE fast-math flags (reassociation, no NaN/inf: the priors'
# inputs are checked finite); element-wise kernels use none, so no FMA contraction changes rounding.
_REDUCE = {"reassoc", "nnan", "ninf", "nsz"}


@nb.njit(cache=True, nogil=True)
def min_channels_affine(img, scale, offset):
    """min over c of img[..., c] * scale[c] + offset[c] -> HxW float32.

    A dark channel before the patch minimum: scale = 1/A and offset = 0 for the channels used,
    scale = 0 and offset = +inf for the others (He et al. 2009; Drews et al. 2013)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(h * w, np.float32)
    s0, s1, s2 = scale[0], scale[1], scale[2]
    o0, o1, o2 = offset[0], offset[1], offset[2]
    for p in range(h * w):
        out[p] = min(f[3 * p] * s0 + o0, min(f[3 * p + 1] * s1 + o1, f[3 * p + 2] * s2 + o2))
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def red_and_max_gb(img):
    """HxWx2 float32 [R, max(G, B)] of an HxWx3 RGB array (the two sides of the MIP difference)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(2 * h * w, np.float32)
    for p in range(h * w):
        out[2 * p] = f[3 * p]
        out[2 * p + 1] = max(f[3 * p + 1], f[3 * p + 2])
    return out.reshape(h, w, 2)


@nb.njit(cache=True, nogil=True)
def split_difference(both):
    """(both[..., 0], both[..., 0] - both[..., 1]) of an HxWx2 array -> two HxW float32."""
    h, w, _ = both.shape
    f = both.reshape(-1)
    first = np.empty(h * w, np.float32)
    diff = np.empty(h * w, np.float32)
    for p in range(h * w):
        first[p] = f[2 * p]
        diff[p] = f[2 * p] - f[2 * p + 1]
    return first.reshape(h, w), diff.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def linear_red_maxgb(img, coef):
    """coef[0] + coef[1] * R + coef[2] * max(G, B) per pixel -> HxW float32 (ULAP, UDepth)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(h * w, np.float32)
    c0, cr, cm = coef[0], coef[1], coef[2]
    for p in range(h * w):
        out[p] = c0 + cr * f[3 * p] + cm * max(f[3 * p + 1], f[3 * p + 2])
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def weighted_channels(img, weight):
    """sum_c weight[c] * img[..., c] -> HxW float32 (luma / gray)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(h * w, np.float32)
    w0, w1, w2 = weight[0], weight[1], weight[2]
    for p in range(h * w):
        out[p] = w0 * f[3 * p] + w1 * f[3 * p + 1] + w2 * f[3 * p + 2]
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def rmi_map(img, luma, coef):
    """UDepth's RMI input space HxWx3 float32 [R, M = max(G, B), luma . RGB] and, in the same
    pass, its projection coef[0] + coef[1] R + coef[2] M (HxW float32)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(3 * h * w, np.float32)
    proj = np.empty(h * w, np.float32)
    w0, w1, w2 = luma[0], luma[1], luma[2]
    c0, cr, cm = coef[0], coef[1], coef[2]
    for p in range(h * w):
        r, g, b = f[3 * p], f[3 * p + 1], f[3 * p + 2]
        m = max(g, b)
        out[3 * p] = r
        out[3 * p + 1] = m
        out[3 * p + 2] = w0 * r + w1 * g + w2 * b
        proj[p] = c0 + cr * r + cm * m
    return out.reshape(h, w, 3), proj.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def affine_clip(x, a, b, lo, hi):
    """clip(a + b * x, lo, hi) -> float32 of x's shape (a min-max stretch with a = -min/span,
    b = 1/span; a transmission 1 - omega * dark with a = 1, b = -omega)."""
    f = x.reshape(-1)
    out = np.empty(f.size, np.float32)
    for p in range(f.size):
        out[p] = min(max(a + b * f[p], lo), hi)
    return out.reshape(x.shape)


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
    return out[:m]  # fewer than k only for a NaN key or threshold (the callers refuse NaN)


@nb.njit(cache=True, nogil=True)
def argmax_power_at(img_flat, idx, power):
    """The index in idx whose row of an (N, C) array has the largest sum of |value|^power
    (power 1: intensity R+G+B; power 2: squared RGB norm), in float64; the first one on ties."""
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
    filtering; with scale = 1 / max(B, 1 - B) also the nearest point d_0 of ULAP and IBLA)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(h * w, np.float32)
    r0, r1, r2 = ref[0], ref[1], ref[2]
    s0, s1, s2 = scale[0], scale[1], scale[2]
    for p in range(h * w):
        out[p] = max(abs(f[3 * p] - r0) * s0,
                     max(abs(f[3 * p + 1] - r1) * s1, abs(f[3 * p + 2] - r2) * s2))
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def outer_scale(d, coef):
    """coef[c] * d per channel -> HxWx3 float32 (the exponent -beta_c d of a transmission)."""
    h, w = d.shape
    f = d.reshape(-1)
    out = np.empty(3 * h * w, np.float32)
    c0, c1, c2 = coef[0], coef[1], coef[2]
    for p in range(h * w):
        v = f[p]
        out[3 * p] = c0 * v
        out[3 * p + 1] = c1 * v
        out[3 * p + 2] = c2 * v
    return out.reshape(h, w, 3)


@nb.njit(cache=True, nogil=True, fastmath=_REDUCE)
def channel_stats(img, thr):
    """Per-channel mean and fraction of pixels above ``thr`` of an HxWx3 array -> (3,), (3,)."""
    f = img.reshape(-1)
    n = f.size // 3
    s0 = s1 = s2 = 0.0
    a0 = a1 = a2 = 0
    for p in range(n):
        v0, v1, v2 = f[3 * p], f[3 * p + 1], f[3 * p + 2]
        s0 += v0
        s1 += v1
        s2 += v2
        a0 += v0 > thr
        a1 += v1 > thr
        a2 += v2 > thr
    m = max(n, 1)
    return (np.array([s0, s1, s2]) / m, np.array([a0, a1, a2], np.float64) / m)


@nb.njit(cache=True, nogil=True)
def mean_abs_diff(gray, blurred):
    """(1/n) sum_i |gray - blurred[i]| over the n maps of an (n, H, W) stack -> HxW float32
    (Peng & Cosman 2017's initial blurriness map); summed in order i = 0..n-1."""
    n, h, w = blurred.shape
    g = gray.reshape(-1)
    b = blurred.reshape(-1)
    m = h * w
    out = np.empty(m, np.float32)
    inv = np.float32(1.0 / n)
    for p in range(m):
        s = np.float32(0.0)
        for k in range(n):
            s += abs(g[p] - b[k * m + p])
        out[p] = s * inv
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True)
def ibla_depth(red_max, mip_diff, sharp, lo, scale, theta_a, theta_b):
    """Peng & Cosman 2017's depth fusion: d_n = theta_b (theta_a d_D + (1 - theta_a) d_R) +
    (1 - theta_b) d_B with d_R = 1 - Fs(red_max), d_D = 1 - Fs(mip_diff), d_B = 1 - Fs(sharp).

    Fs(x) = (x - lo) * scale is the min-max stretch; ``lo``/``scale`` are float32 (3,) for the
    three maps in this order (scale 0 for a constant map) -> HxW float32 in [0, 1]."""
    fr = red_max.reshape(-1)
    fd = mip_diff.reshape(-1)
    fb = sharp.reshape(-1)
    lr, ld, lb = lo[0], lo[1], lo[2]
    sr, sd, sb = scale[0], scale[1], scale[2]
    one = np.float32(1.0)
    ta = np.float32(theta_a)
    tb = np.float32(theta_b)
    out = np.empty(fr.size, np.float32)
    for p in range(fr.size):
        d_r = one - (fr[p] - lr) * sr
        d_d = one - (fd[p] - ld) * sd
        d_b = one - (fb[p] - lb) * sb
        out[p] = tb * (ta * d_d + (one - ta) * d_r) + (one - tb) * d_b
    return out.reshape(red_max.shape)


@nb.njit(cache=True, nogil=True, fastmath=_REDUCE)
def linear_fit_channels(x, img):
    """Least-squares line img[..., c] ~ a_c + b_c x for each channel -> (3, 2) float64 [a, b]
    (GDCP's intensity-vs-rough-depth fit); b = 0 where x is constant (variance <= 1e-12)."""
    fx = x.reshape(-1)
    f = img.reshape(-1)
    n = fx.size
    sx = sxx = 0.0
    sy0 = sy1 = sy2 = 0.0
    sxy0 = sxy1 = sxy2 = 0.0
    for p in range(n):
        v = np.float64(fx[p])
        y0, y1, y2 = np.float64(f[3 * p]), np.float64(f[3 * p + 1]), np.float64(f[3 * p + 2])
        sx += v
        sxx += v * v
        sy0 += y0
        sy1 += y1
        sy2 += y2
        sxy0 += v * y0
        sxy1 += v * y1
        sxy2 += v * y2
    mx = sx / n
    var = sxx / n - mx * mx
    out = np.zeros((3, 2), np.float64)
    sy = (sy0, sy1, sy2)
    sxy = (sxy0, sxy1, sxy2)
    for c in range(3):
        my = sy[c] / n
        b = (sxy[c] / n - mx * my) / var if var > 1e-12 else 0.0
        out[c, 0] = my - b * mx
        out[c, 1] = b
    return out


#: Quadrant scores (mean or variance of a key in [0, 1]) closer than this are a tie.
QUADTREE_TIE = 1e-9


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
    """Quadtree search (Peng & Cosman 2017's background light): split the region into four quadrants and
    keep the one with the smallest (or largest) mean (or variance) of ``key``, while the region is
    at least 2 * min_size pixels in both directions. Returns [r0, r1, c0, c1] (half-open); on ties
    (scores within :data:`QUADTREE_TIE` of the smallest of the four, so that rounding cannot decide
    between equally flat regions) the first quadrant in the order top-left, top-right, bottom-left,
    bottom-right. (Within QUADTREE_TIE of the best *so far* differed from the reference when three
    scores chained within the tolerance.)"""
    r0, r1, c0, c1 = 0, key.shape[0], 0, key.shape[1]
    scores = np.empty(4, np.float64)
    while (r1 - r0) >= 2 * min_size and (c1 - c0) >= 2 * min_size:
        rm = r0 + (r1 - r0) // 2
        cm = c0 + (c1 - c0) // 2
        for q in range(4):
            a0, a1 = (r0, rm) if q < 2 else (rm, r1)
            b0, b1 = (c0, cm) if q % 2 == 0 else (cm, c1)
            v = _region_stat(key, a0, a1, b0, b1, variance)
            scores[q] = -v if largest else v
        lowest = scores.min()
        best = 0
        for q in range(4):
            if scores[q] <= lowest + QUADTREE_TIE:
                best = q
                break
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
def quantize_u8(x):
    """round(clip(x, 0, 1) * 255) -> uint8 of x's shape (ties to even, as np.rint)."""
    f = x.reshape(-1)
    out = np.empty(f.size, np.uint8)
    for p in range(f.size):
        v = min(max(f[p], np.float32(0.0)), np.float32(1.0))
        out[p] = np.uint8(np.rint(v * np.float32(255.0)))
    return out.reshape(x.shape)


@nb.njit(cache=True, nogil=True)
def median_u8(img, k):
    """k x k median (k odd) of a uint8 HxW image, replicated border (= scipy.ndimage.median_filter with
    mode="nearest" and OpenCV's medianBlur), by Huang's sliding histogram: per step the window
    loses one column and gains one, and the median moves from its last value. About 2x faster
    than OpenCV's k = 15 path on smooth maps such as GDCP's transmission."""
    h, w = img.shape
    r = k // 2
    half = (k * k) // 2
    out = np.empty((h, w), np.uint8)
    hist = np.zeros(256, np.int32)
    rows = np.empty(k, np.int64)
    for i in range(h):
        hist[:] = 0
        for dy in range(k):
            rows[dy] = min(max(i + dy - r, 0), h - 1)
        for dy in range(k):
            for dx in range(-r, r + 1):
                hist[img[rows[dy], min(max(dx, 0), w - 1)]] += 1
        m = 0
        below = 0  # number of window values < m
        while below + hist[m] <= half:
            below += hist[m]
            m += 1
        out[i, 0] = m
        for j in range(1, w):
            cs = max(j - r - 1, 0)
            ca = min(j + r, w - 1)
            if cs != ca:
                for dy in range(k):
                    y = rows[dy]
                    vo = img[y, cs]
                    vn = img[y, ca]
                    hist[vo] -= 1
                    hist[vn] += 1
                    below += (vn < m) - (vo < m)
            while below > half:
                m -= 1
                below -= hist[m]
            while below + hist[m] <= half:
                below += hist[m]
                m += 1
            out[i, j] = m
    return out


@nb.njit(cache=True, nogil=True)
def min_abs_affine(img, ref, scale, offset):
    """min over c of |img[..., c] - ref[c]| * scale[c] + offset[c] -> HxW float32 (GDCP's
    generalised dark channel before the patch minimum; scale >= 0 makes the patch minimum of
    this map equal to the per-channel patch minima combined, bit for bit)."""
    h, w, _ = img.shape
    f = img.reshape(-1)
    out = np.empty(h * w, np.float32)
    r0, r1, r2 = ref[0], ref[1], ref[2]
    s0, s1, s2 = scale[0], scale[1], scale[2]
    o0, o1, o2 = offset[0], offset[1], offset[2]
    for p in range(h * w):
        out[p] = min(abs(f[3 * p] - r0) * s0 + o0,
                     min(abs(f[3 * p + 1] - r1) * s1 + o1, abs(f[3 * p + 2] - r2) * s2 + o2))
    return out.reshape(h, w)


@nb.njit(cache=True, nogil=True, inline="always")
def _bilinear_cell(x, y, h, w):
    """The bilinear cell of (column, row) = (x, y) clamped to an h x w image: x0, x1, y0, y1 and
    the fractions ax, ay (x = x0 + ax). A NaN coordinate gives cell 0 with a NaN fraction (so a
    NaN sample, as SciPy's reference gives), never an integer cast of NaN (an index out of the
    image)."""
    xc = min(max(x, 0.0), w - 1.0) if x == x else 0.0
    yc = min(max(y, 0.0), h - 1.0) if y == y else 0.0
    x0 = min(int(xc), w - 2) if w > 1 else 0
    y0 = min(int(yc), h - 2) if h > 1 else 0
    ax = xc - x0 if x == x else np.nan
    ay = yc - y0 if y == y else np.nan
    return x0, min(x0 + 1, w - 1), y0, min(y0 + 1, h - 1), ax, ay


@nb.njit(cache=True, nogil=True)
def bilinear_clamped(img, map_x, map_y):
    """Bilinear sample of HxW float64 ``img`` at (column, row) = (map_x, map_y), HxW float64,
    coordinates clamped to the image (flow warping; SciPy's ``map_coordinates(order=1,
    mode="nearest")`` of the clamped coordinates)."""
    h, w = img.shape
    out = np.empty(map_x.shape, np.float64)
    for i in range(map_x.shape[0]):
        for j in range(map_x.shape[1]):
            x0, x1, y0, y1, ax, ay = _bilinear_cell(map_x[i, j], map_y[i, j], h, w)
            out[i, j] = ((img[y0, x0] * (1.0 - ax) + img[y0, x1] * ax) * (1.0 - ay)
                         + (img[y1, x0] * (1.0 - ax) + img[y1, x1] * ax) * ay)
    return out


@nb.njit(cache=True, nogil=True)
def flow_consistency(fwd, bwd, fb_pixels):
    """Forward-backward check of HxWx2 flows ``fwd`` (a -> b) and ``bwd`` (b -> a), float32:
    map_x, map_y (HxW float64, where each pixel of a lands in b) and valid (HxW bool: inside b
    and ``|f(p) + b(p + f(p))| <= fb_pixels + 0.05 |f(p)|``, b sampled bilinearly, clamped)."""
    h, w = fwd.shape[:2]
    map_x = np.empty((h, w), np.float64)
    map_y = np.empty((h, w), np.float64)
    valid = np.empty((h, w), np.bool_)
    for i in range(h):
        for j in range(w):
            fx, fy = np.float64(fwd[i, j, 0]), np.float64(fwd[i, j, 1])
            mx, my = j + fx, i + fy
            map_x[i, j], map_y[i, j] = mx, my
            x0, x1, y0, y1, ax, ay = _bilinear_cell(mx, my, h, w)
            bx = ((bwd[y0, x0, 0] * (1.0 - ax) + bwd[y0, x1, 0] * ax) * (1.0 - ay)
                  + (bwd[y1, x0, 0] * (1.0 - ax) + bwd[y1, x1, 0] * ax) * ay)
            by = ((bwd[y0, x0, 1] * (1.0 - ax) + bwd[y0, x1, 1] * ax) * (1.0 - ay)
                  + (bwd[y1, x0, 1] * (1.0 - ax) + bwd[y1, x1, 1] * ax) * ay)
            err = np.hypot(fx + bx, fy + by)
            inside = mx >= 0.0 and mx <= w - 1.0 and my >= 0.0 and my <= h - 1.0
            valid[i, j] = inside and err <= fb_pixels + 0.05 * np.hypot(fx, fy)
    return map_x, map_y, valid
