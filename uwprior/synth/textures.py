"""Tileable procedural textures of the seabed materials (linear RGB albedo in [0, 1]), the fixed
texture bank, and textures cropped from in-air frames."""

from __future__ import annotations

import numpy as np

from ..colour import srgb_to_linear
from .meshes import MATERIALS
from .raycast import mip_atlas

TEX_SIZE = 256


def _noise(rng: np.random.Generator, s: int, power: float, *, aniso: float = 1.0) -> np.ndarray:
    """Tileable power-law noise (spectrum ~ 1/f^power), zero mean, unit std, s x s."""
    fy = np.fft.fftfreq(s)[:, None]
    fx = np.fft.rfftfreq(s)[None, :]
    f = np.sqrt((fx * aniso) ** 2 + fy ** 2)
    f[0, 0] = 1.0
    spec = np.fft.rfft2(rng.normal(size=(s, s))) / f ** power
    spec[0, 0] = 0
    n = np.fft.irfft2(spec, s=(s, s))
    return (n - n.mean()) / (n.std() + 1e-12)


def _colour(base, jitter, rng) -> np.ndarray:
    return np.clip(np.asarray(base) * (1 + jitter * rng.normal(size=3)), 0.02, 1.0)


def procedural_textures(rng: np.random.Generator, size: int = TEX_SIZE) -> np.ndarray:
    """Tileable linear-RGB albedo textures (len(MATERIALS), size, size, 3) for sand, rock, weed,
    encrusting life and a second rock (used when no in-air crop is given)."""
    s = size
    out = np.empty((len(MATERIALS), s, s, 3), np.float32)
    yy, xx = np.mgrid[0:s, 0:s] / s
    # sand: pale, fine grain, ripples along a random direction
    a = rng.uniform(0, 2 * np.pi)
    k = int(rng.integers(3, 9))
    ripple = np.sin(2 * np.pi * (k * (np.round(np.cos(a) * 2) * xx + np.round(np.sin(a) * 2 + 1) * yy))
                    + 1.5 * _noise(rng, s, 2.0))
    v = 1 + 0.12 * _noise(rng, s, 1.0) + 0.08 * rng.normal(size=(s, s)) + rng.uniform(0, 0.12) * ripple
    out[0] = v[..., None] * _colour((0.55, 0.48, 0.36), 0.12, rng)
    # rock: rough multi-scale grey-brown with dark cracks and lighter mineral speckle
    n = _noise(rng, s, 1.3)
    cracks = np.clip(1 - np.abs(_noise(rng, s, 1.6)) * 4, 0, 1) ** 3
    v = np.clip(1 + 0.3 * n - 0.5 * cracks + 0.05 * rng.normal(size=(s, s)), 0.2, 2)
    c1, c2 = _colour((0.30, 0.27, 0.23), 0.2, rng), _colour((0.45, 0.40, 0.33), 0.2, rng)
    m = np.clip(_noise(rng, s, 2.0) * 0.5 + 0.5, 0, 1)[..., None]
    out[1] = v[..., None] * (c1 * (1 - m) + c2 * m)
    # weed: streaky green-brown blades
    n = _noise(rng, s, 1.2, aniso=4.0)
    v = np.clip(1 + 0.45 * n + 0.1 * rng.normal(size=(s, s)), 0.2, 2)
    c1, c2 = _colour((0.10, 0.16, 0.05), 0.25, rng), _colour((0.25, 0.30, 0.10), 0.25, rng)
    m = np.clip(n * 0.5 + 0.5, 0, 1)[..., None]
    out[2] = v[..., None] * (c1 * (1 - m) + c2 * m)
    # encrusting life: blobs of two or three vivid colours
    # mostly muted encrusting algae and sponges (olive, brown, ochre), sometimes a vivid one
    palette = np.array([(0.35, 0.30, 0.15), (0.40, 0.28, 0.18), (0.55, 0.42, 0.20), (0.30, 0.32, 0.22),
                        (0.60, 0.30, 0.32), (0.45, 0.28, 0.45), (0.70, 0.62, 0.48)])
    palette = palette[np.concatenate([rng.permutation(4)[:2], rng.permutation(3)[:1] + 4])]
    n1, n2 = _noise(rng, s, 1.8), _noise(rng, s, 1.8)
    idx = (n1 > 0).astype(int) + (n2 > 0.5).astype(int)
    v = np.clip(1 + 0.25 * _noise(rng, s, 0.8), 0.3, 2)
    out[3] = v[..., None] * palette[idx]
    # second rock: darker, bluish-grey basalt
    n = _noise(rng, s, 1.1)
    v = np.clip(1 + 0.35 * n + 0.08 * rng.normal(size=(s, s)), 0.2, 2)
    out[4] = v[..., None] * _colour((0.18, 0.18, 0.19), 0.15, rng)
    return np.clip(out, 0.0, 1.0)


_BANK: dict = {}
BANK_SEED = 20261212  # fixed: the texture bank is part of the generator, not of a sample
BANK_VARIANTS = 16


def texture_bank(size: int = TEX_SIZE) -> tuple[np.ndarray, tuple]:
    """A fixed bank of :data:`BANK_VARIANTS` procedural texture sets, built once per process
    from :data:`BANK_SEED`: (textures (V, M, S, S, 3), [mip atlas of each set])."""
    if size not in _BANK:
        rng = np.random.default_rng(BANK_SEED)
        sets = np.stack([procedural_textures(rng, size) for _ in range(BANK_VARIANTS)])
        _BANK[size] = (sets, [mip_atlas(t) for t in sets])
    return _BANK[size]


def texture_set(rng: np.random.Generator, *, crops: list | None = None,
                size: int = TEX_SIZE) -> tuple[np.ndarray, tuple]:
    """Textures for one scene: per material a random bank variant with a random colour
    multiplier (+-15 % per channel), and the "crop" material from an in-air image if given.
    Returns (textures (M, S, S, 3), a view of level 0 of the atlas; mip atlas)."""
    sets, atlases = texture_bank(size)
    pick = rng.integers(len(sets), size=len(MATERIALS))
    gain = np.clip(1 + 0.15 * rng.normal(size=(len(MATERIALS), 3)), 0.6, 1.4).astype(np.float32)
    atlas = np.empty(atlases[0][0].shape, np.float32)
    for m, v in enumerate(pick):
        np.multiply(atlases[v][0][m], gain[m], out=atlas[m])
    offs, nlev = atlases[0][1], atlases[0][2]
    if crops:
        crop = crop_texture(rng, crops[int(rng.integers(len(crops)))], size)
        atlas[4] = mip_atlas(crop[None])[0][0]
    return atlas[:, :size, :size], (atlas, offs, nlev)  # level 0 is the atlas's top-left block


def crop_texture(rng: np.random.Generator, image: np.ndarray, size: int = TEX_SIZE) -> np.ndarray:
    """A tileable texture from a random square crop of an in-air sRGB image (HxWx3 in [0, 1]):
    the crop is resized to size/2, mirrored into a size x size tile and decoded to linear."""
    import cv2

    h, w = image.shape[:2]
    c = int(min(h, w) * rng.uniform(0.3, 0.8))
    i, j = int(rng.integers(0, h - c + 1)), int(rng.integers(0, w - c + 1))
    half = cv2.resize(np.ascontiguousarray(image[i:i + c, j:j + c], np.float32), (size // 2, size // 2),
                      interpolation=cv2.INTER_AREA)
    tile = np.concatenate([np.concatenate([half, half[:, ::-1]], 1),
                           np.concatenate([half[::-1], half[::-1, ::-1]], 1)], 0)
    return srgb_to_linear(tile)
