"""UDepth's RMI input space and its linear depth projection (Yu, Wu & Islam 2023).

RMI stacks R, M = max(G, B) and the intensity I. UDepth's "domain projection" is a linear
least-squares fit of depth on (R, M) whose value is HIGH for NEAR pixels (red survives only at short
range); here it is turned into relative depth, larger = farther, as ``depth = 1 - projection``.

Reference
---------
B. Yu, J. Wu, M. J. Islam, "UDepth: Fast Monocular Depth Estimation for Visually-guided Underwater
Robots", ICRA 2023 (the RMI input space; the domain projection
0.46353632 + 0.49598983 R - 0.38875134 M used as a prior at 240x320, refined by a guided filter).
"""

from __future__ import annotations

import numpy as np

from .. import _kernels
from ..colour import LUMA_BT601
from ..filters import smooth_alias, smooth_map
from ..result import PriorResult
from ._common import prepare

#: c_0, c_R, c_M of UDepth's projection p = c_0 + c_R R + c_M max(G, B); high p = near
RMI_COEF = (0.46353632, 0.49598983, -0.38875134)


def rmi_map(image: np.ndarray) -> np.ndarray:
    """The RMI space of an RGB image -> float32 HxWx3 [R, max(G, B), BT.601 intensity] in [0, 1]
    (UDepth computes it on 8-bit values; here in float, without the 1/255 quantisation)."""
    return _kernels.rmi_map(prepare(image), LUMA_BT601, np.asarray(RMI_COEF, np.float32))[0]


@smooth_alias
def rmi(image: np.ndarray, *, patch: int = 15, smooth: str | None = None) -> PriorResult:
    """UDepth's RMI projection as relative depth.

    Parameters
    ----------
    image : ndarray
        HxWx3 RGB, float32 in [0, 1] (uint8/uint16 converted).
    patch : int
        Not used (the projection is per pixel); accepted so that every prior takes the same
        options. Not checked against the image size; ``params["patch"]`` is None.
    smooth : {None, "none", "guided", "fast"}
        Refinement of the projection: None (default), "guided" (colour guided filter r=50,
        eps=1e-3) or "fast" (the same at 1/4 resolution). UDepth guided-filters its output.

    Returns
    -------
    PriorResult
        ``depth``: float32 HxW, 1 - p, relative depth, larger = farther (p is UDepth's projection,
        high = near). No transmission or background light. ``extras``: ``"rmi"`` (HxWx3, see
        :func:`rmi_map`) and ``"projection"`` (p, unrefined, high = near).
    """
    img = prepare(image)
    m, p = _kernels.rmi_map(img, LUMA_BT601, np.asarray(RMI_COEF, np.float32))
    q = smooth_map(img, p, smooth)
    depth = _kernels.affine_clip(np.ascontiguousarray(q, np.float32), np.float32(1.0),
                                 np.float32(-1.0), np.float32(-np.inf), np.float32(np.inf))
    return PriorResult("rmi", depth, extras={"rmi": m, "projection": p},
                       params={"patch": None, "smooth": smooth})  # per pixel: no patch was used
