"""Maximum intensity prior (Carlevaris-Bianco, Mohan & Eustice 2010).

Red light is absorbed much faster than green and blue, so the difference between the largest red
value in a patch and the largest green/blue value there shrinks with range.

Reference
---------
N. Carlevaris-Bianco, A. Mohan, R. M. Eustice, "Initial Results in Underwater Single Image
Dehazing", OCEANS 2010 (the maximum intensity difference D, the transmission t = D + 1 - max D,
the background light at the pixel of least transmission).
"""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..filters import max_filter, smooth_alias, smooth_map
from ..result import PriorResult
from ._common import check_range, neg_log, prepare


def mip_difference(image: np.ndarray, *, patch: int = 15) -> np.ndarray:
    """D = max over the patch of R - max over the patch of max(G, B) -> float32 HxW in
    [-1, 1]; large = red still present = near."""
    img = prepare(image, patch)
    return _difference(img, patch)[0]


def _difference(img, patch):
    both = max_filter(_kernels.red_and_max_gb(img), patch)  # HxWx2, one dilation for both
    red_max, diff = _kernels.split_difference(both)
    return diff, red_max


@smooth_alias
def mip(image: np.ndarray, *, patch: int = 15, t_min: float = 0.01,
        smooth: str | None = None) -> PriorResult:
    """Maximum intensity prior depth.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Window side (15).
    t_min : float
        t = D + (1 - max D) can reach 0 or below where D spans more than 1; it is clipped to
        [t_min, 1] so that ``-log t`` is finite (0.01: only clips what is already at the far end).
    smooth : {None, "none", "guided", "fast"}
        Refinement of t: None (default, unrefined, as the project's reference numbers),
        "guided" (colour guided filter r=50, eps=1e-3) or "fast" (the same at 1/4 resolution).

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW, -log t, relative depth (larger = farther). ``transmission``:
        float32 HxW in [t_min, 1], high = near. ``background``: the colour of the pixel of least
        (unrefined) transmission. ``extras``: ``"mip_difference"`` (D).
    """
    img = prepare(image, patch)
    t_min = check_range("t_min", t_min, 1e-6, 1.0 - 1e-6)
    diff, _ = _difference(img, patch)
    d_max = float(diff.max())
    # t = D + (1 - max D) is smallest where D is: the background light needs no t map.
    B = img.reshape(-1, 3)[int(np.argmin(diff))].copy()
    lo, hi = np.float32(t_min), np.float32(1.0)
    t = _kernels.affine_clip(diff, np.float32(1.0 - d_max), np.float32(1.0), lo, hi)
    if smooth not in (None, "none"):
        t = _kernels.affine_clip(np.ascontiguousarray(smooth_map(img, t, smooth), np.float32),
                                 np.float32(0.0), np.float32(1.0), lo, hi)
    depth = neg_log(t)
    return PriorResult("mip", depth, transmission=t, background=B,
                       extras={"mip_difference": diff},
                       params={"patch": patch, "t_min": t_min, "smooth": smooth})
