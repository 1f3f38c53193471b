"""Colour constants and conversions shared by the priors, the renderer and the networks.

One home for the luma weights and the sRGB transfer function, so that a prior, its NumPy twin in
:mod:`uwprior.reference`, the synthetic renderer and the torch losses cannot drift apart.
"""

from __future__ import annotations

import numpy as np

#: ITU-R BT.601 luma weights (R, G, B), as OpenCV's RGB2GRAY.
LUMA_BT601 = np.array([0.299, 0.587, 0.114], np.float32)
#: The same weights rounded as MATLAB's ``rgb2gray``, which the released ULAD-Depth code uses for
#: its gray channel (``variant="released"``).
LUMA_BT601_MATLAB = np.array([0.2989, 0.5870, 0.1140], np.float32)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding of values in [0, 1] -> float32 linear values in [0, 1]."""
    x = np.asarray(x, np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB encoding of linear values (clipped to [0, 1]) -> float32 in [0, 1]."""
    x = np.clip(np.asarray(x, np.float32), 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055).astype(np.float32)


__all__ = ["LUMA_BT601", "LUMA_BT601_MATLAB", "srgb_to_linear", "linear_to_srgb"]
