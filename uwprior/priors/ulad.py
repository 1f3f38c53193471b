"""ULAD attenuation degree (AD) and the Attenuation Information Space (AIS).

Reference: ULAD-Depth, "Fast Monocular Depth Estimation for Underwater Robotics Leveraging
Attenuation Differences as Supplementary Information" (ULAD-Depth), Sec. III-A, Eq. (3).
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import _kernels
from ..errors import InputError
from ..filters import min_filter, smooth_alias, smooth_map, stretch
from ..colour import LUMA_BT601_MATLAB
from ..io import as_float_rgb
from ..result import PriorResult
from ._common import prepare

AD_VARIANTS = ("paper", "released")
AIS_VARIANTS = ("paper", "released")


def attenuation_degree(image: np.ndarray, *, patch: int = 15, variant: str = "paper") -> np.ndarray:
    """Attenuation degree AD (ULAD-Depth, Eq. 3).

    ``variant="paper"``: AD = sqrt((I^r_O - I^g_O)^2 + (I^r_O - I^b_O)^2) on patch minima
    I^c_O = min over a ``patch``x``patch`` window of channel c. ``variant="released"``: the same
    on raw pixels (no patch minima), as in the authors' released code.

    Returns float32 HxW in [0, sqrt(2)]; larger = stronger colour shift = farther (relative).
    """
    image = as_float_rgb(image)
    if variant == "paper":
        src = min_filter(image, patch)
    elif variant == "released":
        src = image
    else:
        raise InputError(f"AD variant must be one of {AD_VARIANTS}, got {variant!r}")
    return _kernels.attenuation_degree(np.ascontiguousarray(src))


def sobel_magnitude(gray: np.ndarray) -> np.ndarray:
    """3x3 Sobel gradient magnitude with zero padding, min-max normalised to [0, 1]."""
    g = np.ascontiguousarray(gray, dtype=np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_CONSTANT)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_CONSTANT)
    return stretch(cv2.magnitude(gx, gy))


def ais(image: np.ndarray, *, patch: int = 15, variant: str = "paper") -> np.ndarray:
    """Attenuation Information Space map (ULAD-Depth, Sec. III-A) -> float32 HxWx3.

    ``variant="paper"`` (default): channels [AD (Eq. 3, patch minima), L of CIE-LAB / 100,
    normalised Sobel magnitude of L]. ``variant="released"``: the authors' released code,
    [normalised Sobel magnitude of BT.601 gray, per-pixel AD, gray]. All channels in [0, ~1.42].
    """
    image = as_float_rgb(image)
    if variant == "paper":
        out = np.empty(image.shape, np.float32)
        out[..., 0] = _kernels.attenuation_degree(min_filter(image, patch))
        out[..., 1] = cv2.cvtColor(image, cv2.COLOR_RGB2Lab)[..., 0]
        out[..., 1] *= np.float32(0.01)
        out[..., 2] = sobel_magnitude(out[..., 1])
    elif variant == "released":
        gray = image @ LUMA_BT601_MATLAB
        ad = _kernels.attenuation_degree(image)
        out = np.stack([sobel_magnitude(gray), ad, gray], axis=2)
    else:
        raise InputError(f"AIS variant must be one of {AIS_VARIANTS}, got {variant!r}")
    return out


@smooth_alias
def ulad(image: np.ndarray, *, patch: int = 15, variant: str = "paper",
         smooth: str | None = None) -> PriorResult:
    """Relative depth from the attenuation degree (ULAD-Depth, Eq. 3; Fig. 2).

    Returns a :class:`PriorResult` whose ``depth`` is AD itself (float32 HxW, larger = farther,
    arbitrary scale) and ``extras["ad"]`` the unrefined AD. The paper's own analysis (Fig. 2)
    shows where this fails: near range, and white, black or vividly coloured objects.
    """
    image = prepare(image, patch)
    ad = attenuation_degree(image, patch=patch, variant=variant)
    depth = smooth_map(image, ad, smooth)
    return PriorResult("ulad", depth.astype(np.float32), extras={"ad": ad},
                       params={"patch": patch, "variant": variant, "smooth": smooth})


def ais_prior(image: np.ndarray, *, patch: int = 15, variant: str = "paper") -> PriorResult:
    """The AIS map as a prior result: ``extras["ais"]`` is the HxWx3 map of :func:`ais`, and
    ``depth`` its attenuation channel (relative, larger = farther), so it can be evaluated too."""
    m = ais(prepare(image, patch), patch=patch, variant=variant)
    ad_channel = 0 if variant == "paper" else 1
    return PriorResult("ais", np.ascontiguousarray(m[..., ad_channel]), extras={"ais": m},
                       params={"patch": patch, "variant": variant})
