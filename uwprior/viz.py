"""Colourising depth maps for PNG output, with the colour range written on the image.

Convention in every PNG the toolkit writes: **near = yellow, far = dark blue** (OpenCV's viridis,
reversed), invalid = black, and a colour bar on the right that states the range and the unit.
"""

from __future__ import annotations

import cv2
import numpy as np


def depth_range(depth: np.ndarray, *, valid: np.ndarray | None = None,
                percentiles: tuple = (2.0, 98.0)) -> tuple[float, float]:
    """A robust colour range: the given percentiles of the finite (and valid) values."""
    d = np.asarray(depth, dtype=np.float64)
    m = np.isfinite(d) if valid is None else (valid & np.isfinite(d))
    if not m.any():
        return 0.0, 1.0
    lo, hi = np.percentile(d[m], percentiles)
    if hi - lo <= 1e-12:
        hi = lo + 1e-6
    return float(lo), float(hi)


def colorize(depth: np.ndarray, vmin: float, vmax: float, *, valid: np.ndarray | None = None) -> np.ndarray:
    """Map depth to uint8 HxWx3 RGB: ``vmin`` (near) yellow ... ``vmax`` (far) dark blue."""
    d = np.asarray(depth, dtype=np.float32)
    x = np.clip((vmax - d) / max(vmax - vmin, 1e-12), 0.0, 1.0)  # 1 = near
    x = np.nan_to_num(x, nan=0.0)
    bgr = cv2.applyColorMap(np.round(x * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)  # the same channel swap as [..., ::-1], 10x faster
    bad = ~np.isfinite(d) if valid is None else (~valid | ~np.isfinite(d))
    rgb[bad] = 0
    return rgb


def _fmt(v: float) -> str:
    return f"{v:.3g}"


def with_colorbar(rgb: np.ndarray, vmin: float, vmax: float, label: str) -> np.ndarray:
    """Append a labelled vertical colour bar (near at the top, far at the bottom) to an image."""
    h = rgb.shape[0]
    bar_w, pad, text_w = max(12, h // 25), 6, 128
    ramp = np.linspace(vmin, vmax, h, dtype=np.float32)[:, None].repeat(bar_w, axis=1)
    bar = colorize(ramp, vmin, vmax)
    panel = np.full((h, pad + bar_w + text_w, 3), 255, np.uint8)
    panel[:, pad:pad + bar_w] = bar
    scale = max(0.35, min(0.6, h / 600))
    x = pad + bar_w + 4
    font = cv2.FONT_HERSHEY_SIMPLEX
    cv2.putText(panel, _fmt(vmin) + " near", (x, int(14 * scale / 0.4)), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(panel, _fmt(vmax) + " far", (x, h - 6), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    y = h // 2
    for i, word in enumerate(label.split("\n")):
        cv2.putText(panel, word, (x, y + int(i * 18 * scale / 0.4)), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([np.asarray(rgb, np.uint8), panel], axis=1)


def depth_png(depth: np.ndarray, *, vmin: float | None = None, vmax: float | None = None,
              valid: np.ndarray | None = None, label: str = "relative\ndepth") -> np.ndarray:
    """Colourised depth with colour bar, ready for :func:`uwprior.io.save_image`.

    The range is ``[vmin, vmax]`` when given (fixed: use it for videos and comparisons), else the
    2-98 percentiles of this map (stated on the bar).
    """
    if vmin is None or vmax is None:  # the percentiles cost ~10 ms per 480x640 map: only when needed
        lo, hi = depth_range(depth, valid=valid)
        vmin = lo if vmin is None else vmin
        vmax = hi if vmax is None else vmax
    vmin, vmax = float(vmin), float(vmax)
    return with_colorbar(colorize(depth, vmin, vmax, valid=valid), vmin, vmax, label)
