"""Synthetic underwater scenes with known depth, background light and attenuation, for the prior
tests (helper module, no tests here).

Images are rendered with the simplified formation model (:func:`uwprior.formation.render`,
I = J t + B (1 - t), t_c = exp(-beta_c d)). Depth is a ramp from 0.5 m (bottom row) to 10 m (top row)
plus a smooth random bump, so rank order is known everywhere; beta is ocean-like (red attenuated
most) and strong enough that the farthest pixels show the background light almost pure.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi
from scipy.stats import spearmanr

from uwprior.formation import render

SHAPE = (64, 96)
#: attenuation (R, G, B) in 1/m: red first, as in open ocean water (Jerlov type I-II, scaled up)
BETA = (0.9, 0.45, 0.35)
#: background light (R, G, B): bright blue-green water, about as bright as the scene in G and B
B_WATER = (0.05, 0.70, 0.80)


def smooth_field(shape, rng, sigma: float = 6.0) -> np.ndarray:
    """Random field in [0, 1], Gaussian-smoothed with ``sigma`` pixels."""
    f = ndi.gaussian_filter(rng.random(shape), sigma, mode="reflect")
    return ((f - f.min()) / (f.max() - f.min())).astype(np.float32)


def depth_map(shape=SHAPE, seed: int = 0, near: float = 0.5, far: float = 10.0) -> np.ndarray:
    """Metric depth in [near, far] m: farther towards the top of the frame, with a smooth bump."""
    rng = np.random.default_rng(seed)
    ramp = np.linspace(1.0, 0.0, shape[0], dtype=np.float32)[:, None] * np.ones(shape[1], np.float32)
    d = 0.8 * ramp + 0.2 * smooth_field(shape, rng)
    d = (d - d.min()) / (d.max() - d.min())
    return (near + (far - near) * d).astype(np.float32)


def radiance(kind: str, shape=SHAPE, seed: int = 1, B=B_WATER) -> np.ndarray:
    """Scene radiance J (HxWx3 in [0, 1]) of a given kind.

    ``"dark"``: textured colours in [0.2, 0.9] with black pixels on a 4-pixel grid, so every
    patch holds a pixel with J = 0 in every channel (the dark channel assumption).
    ``"grey"``: textured grey (R = G = B) in [0.3, 1]: red is present, the MIP/ULAP assumption.
    ``"bright"``: bright colours in [0.75, 1], no dark pixel: the dark channel assumption fails.
    ``"no_red"``: like ``"grey"`` but with R = 0: no red to lose, the red-attenuation priors fail.
    ``"like_water"``: the water's own colour ``B`` +- 0.05 of texture: nothing distinguishes an
    object from the veiling light, so no prior has a cue.
    """
    rng = np.random.default_rng(seed)
    tex = np.stack([smooth_field(shape, rng, 2.0) for _ in range(3)], axis=2)
    noise = rng.random(shape + (3,)).astype(np.float32)
    if kind == "dark":
        J = 0.2 + 0.7 * (0.6 * tex + 0.4 * noise)
        J[::4, ::4] = 0.0
    elif kind == "grey":
        g = 0.3 + 0.7 * (0.6 * tex[..., :1] + 0.4 * noise[..., :1])
        J = np.repeat(g, 3, axis=2)
    elif kind == "bright":
        J = 0.75 + 0.25 * (0.6 * tex + 0.4 * noise)
    elif kind == "no_red":
        g = 0.3 + 0.7 * (0.6 * tex[..., :1] + 0.4 * noise[..., :1])
        J = np.repeat(g, 3, axis=2)
        J[..., 0] = 0.0
    elif kind == "like_water":
        J = np.asarray(B, np.float32) + 0.1 * (0.6 * tex + 0.4 * noise - 0.5)
    else:
        raise ValueError(kind)
    return np.clip(J, 0.0, 1.0).astype(np.float32)


def scene(kind: str, *, shape=SHAPE, seed: int = 0, beta=BETA, B=B_WATER, noise: float = 0.002):
    """(image, depth_m, B) for a radiance ``kind``; a little sensor noise breaks exact ties."""
    d = depth_map(shape, seed)
    img = render(radiance(kind, shape, seed + 1, B), d, beta, B)
    rng = np.random.default_rng(seed + 2)
    img = np.clip(img + noise * rng.standard_normal(img.shape), 0.0, 1.0).astype(np.float32)
    return img, d, np.asarray(B, np.float32)


def spearman(a, b) -> float:
    """Spearman rank correlation of two maps."""
    return float(spearmanr(np.ravel(a), np.ravel(b)).statistic)
