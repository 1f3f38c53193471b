"""Fractal seabed terrain: a height field on a grid that is fine near the focus and coarse far away."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .meshes import MATERIALS, Mesh, grid_faces
from .noise import fbm

HALF_EXTENT_M = 80.0  # terrain reaches this far from the focus; beyond it rays miss (open water)
DETAIL_FADE_M = 8.0   # fine relief fades out this far outside the focus box


def _axis(centre: float, lo_fine: float, hi_fine: float, step: float, growth: float,
          half_extent: float) -> np.ndarray:
    """1-D grid: uniform ``step`` over [lo_fine, hi_fine], then spacing growing by ``growth``
    per cell out to centre +- half_extent (fine near the camera, coarse far away)."""
    fine = np.arange(lo_fine, hi_fine + step / 2, step)
    out = [fine]
    for sign, start in ((-1, fine[0]), (1, fine[-1])):
        pts, x, s = [], start, step
        while abs(x - centre) < half_extent:
            s *= growth
            x += sign * s
            pts.append(x)
        out.append(np.array(pts[::-1] if sign < 0 else pts))
    return np.concatenate([out[1], out[0], out[2]])


def _smooth_field(X: np.ndarray, Y: np.ndarray, *, step: int = 4, **noise) -> np.ndarray:
    """Low-frequency :func:`fbm` on a grid, evaluated at every ``step``-th grid point and
    resized (bilinearly, in grid-index space) to the full grid: masks and tints need no more."""
    import cv2

    sub = fbm(X[::step, ::step], Y[::step, ::step], **noise).astype(np.float32)
    return cv2.resize(sub, (X.shape[1], X.shape[0]), interpolation=cv2.INTER_LINEAR).astype(np.float64)


@dataclass
class Terrain:
    """Height field z = height(x, y) (m): fractal noise plus an optional canyon."""

    seed: int
    amp: float
    base_m: float
    slope: tuple
    canyon: dict | None = None
    terraces: dict | None = None
    detail_box: tuple | None = None

    def height(self, x, y, *, min_wavelength_m=None) -> np.ndarray:
        """Height (m) at (x, y); ``min_wavelength_m`` (per point) leaves out relief finer than
        it (a mesh vertex of a coarse cell gets the smooth height, not an aliased one)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = self.amp * fbm(x, y, seed=self.seed, octaves=7, base_m=self.base_m, min_wavelength_m=min_wavelength_m)
        h += 0.04 * self.amp * self._detail(x, y)
        h += self.slope[0] * x + self.slope[1] * y
        if self.terraces:
            t = self.terraces
            q = t["step"] * (fbm(x, y, seed=self.seed + 9, octaves=3, base_m=t["scale"]) + 1) * t["levels"] / 2
            k = np.floor(q / t["step"])
            frac = q / t["step"] - k
            h += t["step"] * (k + np.clip((frac - 0.85) / 0.15, 0, 1))  # flat benches, steep risers
        if self.canyon:
            h += self.canyon_height(x, y)
        return h

    def _detail(self, x, y) -> np.ndarray:
        """Fine relief (wavelengths 0.15-0.6 m), only within ``detail_box`` (fading out over
        ``DETAIL_FADE_M``): far away it is below a pixel and not worth evaluating."""
        if self.detail_box is None:
            return fbm(x, y, seed=self.seed + 5, octaves=3, base_m=0.6)
        (x0, y0), (x1, y1) = self.detail_box
        dist = np.maximum(np.maximum(x0 - x, x - x1), np.maximum(y0 - y, y - y1))
        w = np.clip(1.0 - dist / DETAIL_FADE_M, 0.0, 1.0)
        out = np.zeros(np.shape(x))
        m = w > 0
        if m.any():
            out[m] = w[m] * fbm(x[m], y[m], seed=self.seed + 5, octaves=3, base_m=0.6)
        return out

    def canyon_height(self, x, y) -> np.ndarray:
        c = self.canyon
        x = x - c["centre"][0]
        y = y - c["centre"][1]
        along = x * np.cos(c["angle"]) + y * np.sin(c["angle"])
        across = -x * np.sin(c["angle"]) + y * np.cos(c["angle"])
        zero = np.zeros(1)
        m0 = fbm(zero, zero, seed=self.seed + 7, octaves=3, base_m=25.0)[0]
        s = across - c["meander"] * (fbm(along, np.zeros_like(along), seed=self.seed + 7, octaves=3,
                                         base_m=25.0) - m0)
        wob = 1.0 + 0.3 * fbm(x, y, seed=self.seed + 8, octaves=5, base_m=4.0)
        e = np.clip((np.abs(s) - c["width"] / 2) / c["edge"], 0, 1)
        return c["height"] * wob * e * e * (3 - 2 * e)

    def mesh(self, rng: np.random.Generator, focus_lo, focus_hi, *, step: float = 0.08,
             growth: float = 1.06, half_extent: float = HALF_EXTENT_M) -> Mesh:
        """Mesh of the height field, fine (``step``) over the focus box, coarser outside."""
        cx, cy = (focus_lo[0] + focus_hi[0]) / 2, (focus_lo[1] + focus_hi[1]) / 2
        xs = _axis(cx, focus_lo[0], focus_hi[0], step, growth, half_extent)
        ys = _axis(cy, focus_lo[1], focus_hi[1], step, growth, half_extent)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        cell = np.maximum(np.gradient(xs)[:, None], np.gradient(ys)[None, :])
        Z = self.height(X, Y, min_wavelength_m=2.0 * cell)  # Nyquist: two cells per wavelength
        p = np.stack([X, Y, Z], -1).reshape(-1, 3)
        # materials: sand on the flat, rock on steep ground and where a patch mask says so
        gx, gy = np.gradient(Z, xs, ys)
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], -1).reshape(-1, 3)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        slope = np.sqrt(gx ** 2 + gy ** 2).ravel()
        rockmask = _smooth_field(X, Y, seed=self.seed + 11, octaves=3, base_m=6.0).ravel()
        weedmask = _smooth_field(X, Y, seed=self.seed + 12, octaves=3, base_m=3.0).ravel()
        lifemask = _smooth_field(X, Y, seed=self.seed + 13, octaves=3, base_m=2.0).ravel()
        rock_frac = rng.uniform(-0.3, 0.4)
        mat = np.zeros((len(p), len(MATERIALS)), np.float32)
        mat[:, 1] = np.clip((slope - 0.6) * 2.0, 0, 1) + np.clip((rockmask + rock_frac) * 3, 0, 1)
        mat[:, 2] = np.clip((weedmask - rng.uniform(0.0, 0.5)) * 3, 0, 1)
        mat[:, 3] = np.clip((lifemask - rng.uniform(0.3, 0.8)) * 3, 0, 1) * (mat[:, 1] > 0.3)
        mat[:, 0] = np.clip(1.0 - mat[:, 1:].sum(1), 0, 1)
        mat /= mat.sum(1, keepdims=True) + np.float32(1e-12)
        tint = 1.0 + 0.3 * _smooth_field(X, Y, seed=self.seed + 14, octaves=2, base_m=12.0).ravel()
        tint = (tint[:, None] * (1.0 + 0.08 * rng.normal(size=3))[None]).astype(np.float32)
        return Mesh(p, grid_faces(len(xs), len(ys)), mat, tint, nrm.astype(np.float32))
