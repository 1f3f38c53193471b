"""Fractal value noise for terrain and textures (Numba), in metres of world space.

Its plain NumPy twin is :func:`uwprior.synth.reference.fbm_reference`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..errors import InputError


@nb.njit(cache=True, nogil=True, inline="always")
def _hash2(ix, iy, seed):
    h = (ix * 374761393 + iy * 668265263 + seed * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777215.0 * 2.0 - 1.0


@nb.njit(cache=True, nogil=True)
def _fbm(x, y, seed, octaves, base_m, gain, min_wl, out):
    for k in range(x.size):
        amp = 1.0
        freq = 1.0 / base_m
        acc = 0.0
        for o in range(octaves):
            if o > 0 and freq * min_wl[k] > 1.0:  # wavelength 1/freq below this point's limit
                break
            px = x[k] * freq
            py = y[k] * freq
            ix = int(np.floor(px))
            iy = int(np.floor(py))
            fx = px - ix
            fy = py - iy
            sx = fx * fx * (3 - 2 * fx)
            sy = fy * fy * (3 - 2 * fy)
            s = seed + 7919 * o
            a = _hash2(ix, iy, s)
            b = _hash2(ix + 1, iy, s)
            c = _hash2(ix, iy + 1, s)
            d = _hash2(ix + 1, iy + 1, s)
            acc += amp * ((a * (1 - sx) + b * sx) * (1 - sy) + (c * (1 - sx) + d * sx) * sy)
            amp *= gain
            freq *= 2.0
        out[k] = acc


def fbm(x, y, *, seed: int, octaves: int = 6, base_m: float = 8.0, gain: float = 0.5,
        min_wavelength_m=None) -> np.ndarray:
    """Fractal value noise at world points (x, y) (m): ``octaves`` octaves of smoothly
    interpolated lattice noise in [-1, 1], the first with wavelength ``base_m``, each next one
    at half the wavelength and ``gain`` times the amplitude. ``min_wavelength_m`` (scalar or
    per point) drops the octaves shorter than it (the first octave is always kept): a mesh
    vertex of a coarse cell then gets the smooth, not the aliased, height. Returns float64 of
    x's shape."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"x {x.shape} and y {y.shape} differ")
    if octaves < 1 or base_m <= 0:
        raise InputError(f"need octaves >= 1 and base_m > 0, got {octaves}, {base_m}")
    mw = np.zeros(x.shape) if min_wavelength_m is None else np.broadcast_to(
        np.asarray(min_wavelength_m, np.float64), x.shape)
    out = np.empty(x.size, np.float64)
    _fbm(np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel(), int(seed) & 0xFFFF,
         int(octaves), float(base_m), float(gain), np.ascontiguousarray(mw).ravel(), out)
    return out.reshape(x.shape)
