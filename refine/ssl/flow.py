"""Dense optical flow from OpenCV, the stand-in for Yang et al. 2022's pre-trained FlowNet2 (not available offline).

Flow convention: ``flow[i, j] = (du, dv)`` in pixels such that ``image2[i + dv, j + du] ~ image1[i, j]``
(OpenCV's convention; ``du`` along columns).
"""

from __future__ import annotations

import cv2
import numpy as np

FLOW_METHODS = ("dis", "farneback")


def _to_gray_u8(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.float32), cv2.COLOR_RGB2GRAY)
    elif image.ndim != 2:
        raise ValueError(f"optical_flow: expected HxW or HxWx3 image, got shape {image.shape}")
    if image.dtype != np.uint8:
        image = np.clip(np.round(np.asarray(image, dtype=np.float32) * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(image)


def optical_flow(image1: np.ndarray, image2: np.ndarray, *, method: str = "dis") -> np.ndarray:
    """Dense flow from ``image1`` to ``image2``.

    Parameters
    ----------
    image1, image2 : ndarray
        HxWx3 RGB float in [0, 1] (or uint8), or HxW gray; same shape.
    method : {"dis", "farneback"}
        DIS (Kroeger et al. 2016, OpenCV "medium" preset) or Farneback (2003).

    Returns
    -------
    ndarray float32 HxWx2
        ``(du, dv)`` in pixels, image1 -> image2.
    """
    if np.shape(image1) != np.shape(image2):
        raise ValueError(f"optical_flow: shapes differ, {np.shape(image1)} vs {np.shape(image2)}")
    g1, g2 = _to_gray_u8(image1), _to_gray_u8(image2)
    if method == "dis":
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        flow = dis.calc(g1, g2, None)
    elif method == "farneback":
        flow = cv2.calcOpticalFlowFarneback(g1, g2, None, pyr_scale=0.5, levels=4, winsize=15,
                                            iterations=3, poly_n=5, poly_sigma=1.1, flags=0)
    else:
        raise ValueError(f"optical_flow: unknown method {method!r}; choose from {', '.join(FLOW_METHODS)}")
    return np.ascontiguousarray(flow, dtype=np.float32)


def flow_pair(image1: np.ndarray, image2: np.ndarray, *, method: str = "dis") -> tuple[np.ndarray, np.ndarray]:
    """Forward (1 -> 2) and backward (2 -> 1) flow, as needed by the occlusion mask of Yang et al. 2022, Eq. 3."""
    return optical_flow(image1, image2, method=method), optical_flow(image2, image1, method=method)
