"""Generalized dark channel prior, GDCP (Peng, Cao & Cosman 2018).

A rough depth from image gradients tells, per channel, whether intensity rises or falls with
range; the dark channel is generalised accordingly and gives the ambient light; the transmission is
how far each pixel is from the ambient light, normalised per channel.

Reference
---------
Y.-T. Peng, K. Cao, P. C. Cosman, "Generalization of the Dark Channel Prior for Single Image
Restoration", IEEE TIP 27(6), 2018 (ambient light from the depth-dependent colour change; the
transmission), and the authors' released MATLAB code, whose constants (window 15,
t0 = 0.2) and median filter of the transmission are followed here.
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import _kernels
from ..background import mean_of, top_fraction
from ..colour import LUMA_BT601
from ..errors import InputError
from ..filters import max_filter, min_filter, odd_patch, smooth_alias, smooth_map
from ..result import PriorResult
from ._common import check_range, neg_log, prepare


def gradient_map(image: np.ndarray, *, patch: int = 15) -> np.ndarray:
    """Fs(max_patch |Sobel(Y)|): the stretched, dilated gradient magnitude of the BT.601 luma ->
    float32 HxW in [0, 1]; 1 - it is GDCP's rough depth (textured = near). The released code's
    hole filling (imfill) of the dilated map is not applied."""
    img = prepare(image, patch)
    return _gradient(img, patch)


def _gradient(img, patch):
    y = _kernels.weighted_channels(img, LUMA_BT601)
    gx = cv2.Sobel(y, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(y, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    g = max_filter(cv2.magnitude(gx, gy), patch)
    lo, hi = float(g.min()), float(g.max())
    if hi - lo <= 1e-12:
        return np.zeros_like(g)
    return _kernels.affine_clip(g, np.float32(-lo / (hi - lo)), np.float32(1.0 / (hi - lo)),
                                np.float32(0.0), np.float32(1.0))


@smooth_alias
def gdcp(image: np.ndarray, *, patch: int = 15, t0: float = 0.2, fraction: float = 0.001,
         trans_filter: str = "median", smooth: str | None = None) -> PriorResult:
    """GDCP depth, ambient light and transmission.

    Steps (Peng et al. 2018 and the released code):

    1. rough depth d_r = 1 - :func:`gradient_map`;
    2. per channel c, least squares I_c ~ a_c + b_c d_r; w_c = tanh(4 |b_c|), s_c = [b_c <= 0];
    3. generalised dark channel D = min_c( w_c min_patch |s_c - I_c| + 1 - w_c ) (large = far);
    4. ambient light A = mean colour of the largest ``fraction`` (0.1 %) of D;
    5. T = filter_patch( max_c |A_c - I_c| / max(A_c, 1 - A_c) );
    6. t = (T - min T) / (max T - min T) (max T - t0) + t0, i.e. T stretched to [t0, max T]
       (see :func:`rescale_range` for max T <= t0, where the released code inverts the map).

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Window of the dilation, the patch minimum and the transmission filter (15).
    t0 : float
        Smallest transmission after rescaling (0.2).
    trans_filter : {"median", "max"}
        Filter of step 5: ``"median"`` as in the released code (on the map quantised to 8 bits,
        which is what makes it fast; ~2/3 of GDCP's time), ``"max"`` as written in the paper
        (about 3x faster overall).
    smooth : {None, "none", "guided", "fast"}
        Refinement of t: None (default, unrefined, as the project's reference numbers),
        "guided" (colour guided filter r=50, eps=1e-3) or "fast" (the same at 1/4 resolution).

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW, -log t, relative depth (larger = farther). ``transmission``:
        float32 HxW in [t0, 1] (lower only if max T <= t0), high = near. ``background``: A (3,).
        ``extras``:
        ``"generalized_dark_channel"`` (D), ``"gradient"`` (step 1), ``"fit"`` ((3, 2) [a, b]).
    """
    img = prepare(image, patch)
    t0 = check_range("t0", t0, 1e-6, 1.0 - 1e-6)
    if trans_filter not in ("median", "max"):
        raise InputError(f"trans_filter must be 'median' or 'max', got {trans_filter!r}")
    grad = _gradient(img, patch)
    rough = (np.float32(1.0) - grad).astype(np.float32)
    fit = _kernels.linear_fit_channels(rough, img)
    w = np.tanh(4.0 * np.abs(fit[:, 1])).astype(np.float32)
    s = (fit[:, 1] <= 0).astype(np.float32)
    # w_c x + 1 - w_c is non-decreasing in x (w_c >= 0), so one patch minimum after the channel
    # minimum gives exactly min_c (w_c min_patch |s_c - I_c| + 1 - w_c)
    D = min_filter(_kernels.min_abs_affine(img, s, w, (np.float32(1.0) - w).astype(np.float32)),
                   patch)
    A = mean_of(img, top_fraction(D, fraction, largest=True))
    scale = (1.0 / np.maximum(np.maximum(A, 1.0 - A), 1e-6)).astype(np.float32)
    raw = _kernels.max_abs_diff_scaled(img, A, scale)
    T = transmission_filter(raw, patch, trans_filter)
    lo, hi = rescale_range(T, t0)
    t_lo, t_hi = float(T.min()), float(T.max())
    b = (hi - lo) / (t_hi - t_lo) if t_hi - t_lo > 1e-12 else 0.0
    a = lo - t_lo * b if b > 0 else hi
    t = _kernels.affine_clip(T, np.float32(a), np.float32(b), np.float32(lo), np.float32(1.0))
    if smooth not in (None, "none"):
        t = _kernels.affine_clip(np.ascontiguousarray(smooth_map(img, t, smooth), np.float32),
                                 np.float32(0.0), np.float32(1.0), np.float32(lo), np.float32(1.0))
    depth = neg_log(t)
    return PriorResult("gdcp", depth, transmission=t, background=A,
                       extras={"generalized_dark_channel": D, "gradient": grad,
                               "fit": fit.astype(np.float32)},
                       params={"patch": patch, "t0": t0, "fraction": fraction,
                               "trans_filter": trans_filter, "smooth": smooth})


def rescale_range(T: np.ndarray, t0: float) -> tuple[float, float]:
    """The range [lo, hi] GDCP's step 6 stretches T to: [t0, max T]; where max T <= t0 (a scene
    close to the ambient light everywhere) [t0 max T, max T] instead, which keeps the order of T
    (the released code would invert it) and t > 0; [t0, t0] for T = 0 everywhere."""
    t_hi = float(T.max())
    if t_hi > t0:
        return float(t0), t_hi
    if t_hi > 0:
        return float(t0) * t_hi, t_hi
    return float(t0), float(t0)


def transmission_filter(raw: np.ndarray, patch: int, kind: str = "median") -> np.ndarray:
    """GDCP step 5 filter of the raw map (clipped to [0, 1]) -> float32 HxW.

    ``"median"``: ``patch`` x ``patch`` median of the map rounded to 8 bits (a sliding-histogram
    median, exact, replicated border; equal to OpenCV's medianBlur), back in [0, 1].
    ``"max"``: patch maximum (the transmission as written in the paper)."""
    if kind == "max":
        return np.clip(max_filter(raw, patch), 0.0, 1.0).astype(np.float32)
    q = _kernels.median_u8(_kernels.quantize_u8(np.ascontiguousarray(raw, np.float32)), odd_patch(patch))
    return q.astype(np.float32) * np.float32(1.0 / 255.0)
