"""The underwater image formation model: render and restore.

The beta-ratio check of ULAD-Depth Eq. 6-8 lives in :mod:`uwprior.attenuation` (re-exported
here as ``beta_check``, ``dark_pixels`` and ``BetaCheck``).

Simplified model (ULAD-Depth, Eq. 1-2)::

    I_c = J_c t_c + B_c (1 - t_c),   t_c = exp(-beta_c d)

Revised model (Akkaynak & Treibitz, "A Revised Underwater Image Formation Model", CVPR 2018,
Eq. 3): the direct signal and the backscatter have their own coefficients::

    I_c = J_c exp(-beta^D_c d) + B^inf_c (1 - exp(-beta^B_c d))

Units: ``d`` in metres (range along the line of sight), ``beta`` in 1/m, images linear in [0, 1].
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .io import as_float_rgb, check_depth


def _vec3(x, name: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float32).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be a finite scalar or 3 values (R, G, B), got {x!r}")
    return v


def transmission(depth: np.ndarray, beta) -> np.ndarray:
    """Per-channel transmission t_c = exp(-beta_c d) (Eq. 2) -> float32 HxWx3 in (0, 1]."""
    depth = check_depth(depth)
    if (depth < 0).any():
        raise InputError("depth must be >= 0 metres")
    beta = _vec3(beta, "beta")
    return np.exp(-depth[..., None] * beta[None, None, :]).astype(np.float32)


def render(J: np.ndarray, depth: np.ndarray, beta, B) -> np.ndarray:
    """Render an underwater image with the simplified model (ULAD-Depth, Eq. 1-2).

    Parameters
    ----------
    J : ndarray
        Scene radiance, HxWx3 RGB in [0, 1] (uint8/uint16 accepted).
    depth : ndarray
        HxW range in metres (>= 0).
    beta : float or (3,)
        Attenuation coefficients (R, G, B) in 1/m.
    B : float or (3,)
        Background (veiling) light in [0, 1].

    Returns
    -------
    ndarray
        float32 HxWx3 in [0, 1].
    """
    J = as_float_rgb(J, name="J")
    t = transmission(depth, beta)
    if t.shape[:2] != J.shape[:2]:
        raise InputError(f"depth {t.shape[:2]} and image {J.shape[:2]} differ in size")
    B = _vec3(B, "B")
    return (J * t + B * (1.0 - t)).astype(np.float32)


def render_revised(J: np.ndarray, depth: np.ndarray, beta_d, beta_b, B_inf) -> np.ndarray:
    """Render with the revised model: direct signal attenuated by ``beta_d``, backscatter
    saturating with ``beta_b`` (Akkaynak & Treibitz 2018, Eq. 3). Same units as :func:`render`."""
    J = as_float_rgb(J, name="J")
    t_d = transmission(depth, beta_d)
    if t_d.shape[:2] != J.shape[:2]:
        raise InputError(f"depth {t_d.shape[:2]} and image {J.shape[:2]} differ in size")
    t_b = transmission(depth, beta_b)
    B_inf = _vec3(B_inf, "B_inf")
    return (J * t_d + B_inf * (1.0 - t_b)).astype(np.float32)


def restore(I: np.ndarray, t: np.ndarray, B, *, t_min: float = 0.1) -> np.ndarray:
    """Invert Eq. 1: J = (I - B) / max(t, t_min) + B, clipped to [0, 1].

    ``t`` is HxW (shared) or HxWx3 (per channel); ``t_min`` (He et al. 2009's t0) keeps the
    division stable where almost nothing of the scene reaches the camera.
    """
    I = as_float_rgb(I, name="I")
    t = np.asarray(t, dtype=np.float32)
    if t.ndim == 2:
        t = t[..., None]
    if t.shape[:2] != I.shape[:2]:
        raise InputError(f"transmission {t.shape[:2]} and image {I.shape[:2]} differ in size")
    B = _vec3(B, "B")
    J = (I - B) / np.maximum(t, t_min) + B
    return np.clip(J, 0.0, 1.0).astype(np.float32)


# the beta-ratio check has its own module; these names stay importable from here
from .attenuation import BetaCheck, beta_check, dark_pixels  # noqa: E402
