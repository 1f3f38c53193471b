"""Dark channel priors: DCP (He et al. 2009) and the underwater DCP (Drews et al. 2013).

Both estimate one transmission map t (high = near) from the dark channel of I / A and return
``depth = -log(t)``: with t = exp(-beta d) that is beta * d, relative depth, larger = farther.

References
----------
K. He, J. Sun, X. Tang, "Single Image Haze Removal Using Dark Channel Prior", CVPR 2009 / TPAMI
2011 (CVPR Eq. 5 the dark channel, Eq. 12 the transmission with omega; the atmospheric light from
the brightest 0.1 % of the dark channel; the lower bound t0 of the scene-radiance recovery).
P. Drews Jr, E. do Nascimento, F. Moraes, S. Botelho, M. Campos, "Transmission Estimation in
Underwater Single Images", ICCV Workshops 2013 (the dark channel over G and B only).
"""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..background import dark_channel, dark_channel_top
from ..errors import InputError
from ..filters import smooth_alias, smooth_map
from ..result import PriorResult
from ._common import check_range, neg_log, prepare


def _transmission(image, dark_ia, *, omega, t_range, smooth):
    lo, hi = np.float32(t_range[0]), np.float32(t_range[1])
    t = _kernels.affine_clip(dark_ia, np.float32(1.0), np.float32(-omega), lo, hi)
    if smooth not in (None, "none"):
        t = _kernels.affine_clip(np.ascontiguousarray(smooth_map(image, t, smooth), np.float32),
                                 np.float32(0.0), np.float32(1.0), lo, hi)
    return t, neg_log(t)


def _check_t_range(t_range) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in t_range)
    except (TypeError, ValueError):
        raise InputError(f"t_range must be two numbers (lo, hi), got {t_range!r}") from None
    if not 0.0 < lo < hi <= 1.0:
        raise InputError(f"t_range must satisfy 0 < lo < hi <= 1, got {t_range!r}")
    return lo, hi


@smooth_alias
def dcp(image: np.ndarray, *, patch: int = 15, omega: float = 0.95, t0: float = 0.1,
        fraction: float = 0.001, select: str = "mean", smooth: str | None = None) -> PriorResult:
    """Dark channel prior (He et al. 2009), per-channel atmospheric light.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Side of the square window Omega (15, as in the paper).
    omega : float
        Fraction of haze removed (He's Eq. 12; 0.95).
    t0 : float
        Lower bound of t (0.1, He's t0 of the radiance recovery); keeps ``-log t`` finite.
    fraction : float
        A (one value per channel) is taken from the brightest ``fraction`` (0.1 %) of the dark
        channel of I (He et al.'s atmospheric light).
    select : {"mean", "brightest"}
        ``"mean"`` (default): A = mean colour of those pixels, as UDCP and as the project's
        reference numbers (data README); ``"brightest"``: the one of largest R+G+B, He's choice,
        which a single white object can capture.
    smooth : {None, "none", "guided", "fast"}
        Refinement of t: None (default, unrefined, as the project's reference numbers),
        "guided" (colour guided filter r=50, eps=1e-3) or "fast" (the same at 1/4 resolution).
        The paper used soft matting, later the guided filter.

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW, -log t, relative depth (larger = farther, units of 1/beta).
        ``transmission``: float32 HxW in [t0, 1], high = near. ``background``: A (3,).
        ``extras``: ``"dark_channel"`` (of I, used for A) and ``"dark_channel_normalised"``
        (of I / A), both unrefined.

    Notes
    -----
    Peers' bug avoided: A is a colour (one value per channel), and t comes from the dark channel of
    I / A, not of I.
    """
    img = prepare(image, patch)
    omega = check_range("omega", omega, 0.0, 1.0)
    t0 = check_range("t0", t0, 1e-6, 1.0 - 1e-6)
    dark_i = dark_channel(img, patch=patch)
    A = dark_channel_top(img, patch=patch, fraction=fraction, select=select, dark=dark_i)
    dark_ia = dark_channel(img, patch=patch, background=A)
    t, depth = _transmission(img, dark_ia, omega=omega, t_range=(t0, 1.0), smooth=smooth)
    return PriorResult("dcp", depth, transmission=t, background=A,
                       extras={"dark_channel": dark_i, "dark_channel_normalised": dark_ia},
                       params={"patch": patch, "omega": omega, "t0": t0, "fraction": fraction,
                               "select": select, "smooth": smooth})


@smooth_alias
def udcp(image: np.ndarray, *, patch: int = 15, omega: float = 0.95,
         t_range: tuple = (0.1, 1.0), fraction: float = 0.001,
         smooth: str | None = None) -> PriorResult:
    """Underwater dark channel prior (Drews et al. 2013): the dark channel of G and B only.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Window side (15, as in the paper; a popular peer uses 9).
    omega : float
        Fraction of haze removed (0.95).
    t_range : (float, float)
        t is clipped to [lo, hi]. Default (0.1, 1.0); Drews et al. clip to (0.1, 0.9), which ties
        all near pixels at 0.9 (worse depth ranking), so it is an option here.
    fraction : float
        A (the veiling light B) is the mean colour of the brightest ``fraction`` (0.1 %) of the
        G-B dark channel of I.
    smooth : {None, "none", "guided", "fast"}
        Refinement of t: None (default, unrefined, as the project's reference numbers),
        "guided" (colour guided filter r=50, eps=1e-3) or "fast" (the same at 1/4 resolution).

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW, -log t, relative depth (larger = farther). ``transmission``:
        float32 HxW in t_range, high = near. ``background``: B (3,). ``extras``:
        ``"dark_channel"`` (G-B dark channel of I) and ``"dark_channel_normalised"`` (of I / B).
    """
    img = prepare(image, patch)
    omega = check_range("omega", omega, 0.0, 1.0)
    t_range = _check_t_range(t_range)
    dark_i = dark_channel(img, patch=patch, channels=(1, 2))
    B = dark_channel_top(img, patch=patch, fraction=fraction, channels=(1, 2), select="mean",
                         dark=dark_i)
    dark_ia = dark_channel(img, patch=patch, channels=(1, 2), background=B)
    t, depth = _transmission(img, dark_ia, omega=omega, t_range=t_range, smooth=smooth)
    return PriorResult("udcp", depth, transmission=t, background=B,
                       extras={"dark_channel": dark_i, "dark_channel_normalised": dark_ia},
                       params={"patch": patch, "omega": omega, "t_range": t_range,
                               "fraction": fraction, "smooth": smooth})
