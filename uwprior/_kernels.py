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
