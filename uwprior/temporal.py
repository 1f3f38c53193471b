"""Temporally consistent depth for video: one scale and offset for the whole video, optional
flow-guided smoothing, and the per-video consistency record (NumPy/SciPy/OpenCV, no torch).

A per-frame network gives **relative** depth with its own scale and offset in every frame, so a
video of it flickers. :class:`VideoDepth` is fed the frames in order and returns depth in the
**first frame's** relative scale:

1. Correspondence to the previous frame by OpenCV DIS optical flow, frame k -> k-1, kept where
   forward-backward consistent (:func:`uwprior.metrics.flow_correspondence`).
2. Frame k's raw depth is aligned to the previous *output* warped into frame k by a robust scale
   and shift (:func:`robust_affine`: medians and interquartile ranges matched), so the alignment
   is chained frame to frame back to frame 0 -- one scale and offset for the whole video -- with a
   small pull (:data:`LEAK`) back to the network's own level so that the chain cannot drift.
3. Optionally (``smooth > 0``) an exponential moving average with the warped previous output on
   the consistent pixels whose two values agree within :data:`SMOOTH_AGREE` (so a moving object or
   a missed occlusion is not smeared): ``out = smooth * warped_prev + (1 - smooth) * aligned``.

Without poses a true change of the whole scene's depth (the camera moving forward) cannot be told
from a change of the network's scale; the chained alignment keeps the scale of frame 0 and
attributes such a change to the network. ``bench/bench_flicker.py`` measures what this does.
"""

from __future__ import annotations

import numpy as np

from .metrics import _remap, flow_correspondence, pair_flicker

#: Fewest flow-consistent pixels (fraction of the frame) to refit the scale and shift; with
#: fewer (a cut, a flash) the previous frame's fit is kept.
MIN_CONSISTENT = 0.05
#: Smoothing blends only pixels where the warped previous output and the aligned new depth agree
#: within this relative difference (larger: a moving object or an occlusion the check missed).
SMOOTH_AGREE = 0.15
#: Each frame's chained scale and shift are pulled this fraction of the way back to the network's
#: own (1, 0). Without it the chain also cancels the true depth change between frames (the camera
#: moving forward makes the scene nearer) and drifts; with it the video keeps the network's level
#: over ~1 / LEAK frames while frame-to-frame jitter is removed (bench/bench_flicker.py).
LEAK = 0.1
#: The same pull for the shift, stronger: a camera moving forward changes every depth by about the
#: same amount (a shift, not a scale), which a flow-only chain cannot tell from the network's offset.
LEAK_SHIFT = 0.3
#: Smallest output depth (the relative-depth floor of ``uwdepth predict``'s outputs).
MIN_RELATIVE = 1e-4


def robust_affine(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Scale and shift with ``s x + t ~ y`` matching the medians and the interquartile ranges.

    Symmetric in x and y, so noise in x does not shrink the scale towards 0 the way a least-squares
    slope does (regression dilution; chained frame to frame it would flatten the video's depth
    range step by step), and robust to a minority of outliers. Scale 0 for a constant x."""
    qx = np.percentile(x, [25, 50, 75])
    qy = np.percentile(y, [25, 50, 75])
    iqr = qx[2] - qx[0]
    s = float((qy[2] - qy[0]) / iqr) if iqr > 0 else 0.0
    return s, float(qy[1] - s * qx[1])


class VideoDepth:
    """Feed frames in order; returns each frame's depth in the first frame's relative scale.

    Parameters
    ----------
    align : bool
        Chain a robust scale + shift to the previous output (one scale for the whole video).
    smooth : float
        EMA weight of the warped previous output, in [0, 1) (0 = no smoothing).

    Attributes
    ----------
    records : list of dict
        Per frame: ``median_raw``, ``median_out`` (median depth of the raw and of the output map),
        ``scale``, ``shift`` (the chained fit applied to the raw depth), ``consistent`` (fraction
        of flow-consistent pixels), ``flicker_raw``, ``flicker_out`` (:func:`uwprior.metrics.
        pair_flicker` of this frame against the previous one through the flow, NaN for frame 0).
    """

    def __init__(self, *, align: bool = True, smooth: float = 0.0, leak: float = LEAK,
                 leak_shift: float = LEAK_SHIFT):
        if not 0.0 <= smooth < 1.0:
            raise ValueError(f"smooth must be in [0, 1), got {smooth}")
        if not 0.0 <= leak <= 1.0:
            raise ValueError(f"leak must be in [0, 1], got {leak}")
        if not 0.0 <= leak_shift <= 1.0:
            raise ValueError(f"leak_shift must be in [0, 1], got {leak_shift}")
        self.align, self.smooth, self.leak, self.leak_shift = bool(align), float(smooth), float(leak), float(leak_shift)
        self.records: list = []
        self._prev = None  # (rgb, raw depth, output depth)
        self._fit = (1.0, 0.0)

    def __call__(self, rgb, depth) -> np.ndarray:
        """Depth of the next frame (``rgb`` HxWx3 in [0, 1] or uint8, ``depth`` HxW relative,
        larger = farther) -> float32 HxW consistent relative depth (>= 1e-4)."""
        d = np.asarray(depth, dtype=np.float64)
        if d.ndim != 2 or np.asarray(rgb).shape[:2] != d.shape:
            raise ValueError(f"depth must be HxW matching the image, got {d.shape} and {np.asarray(rgb).shape}")
        rec = {"median_raw": float(np.median(d)), "consistent": float("nan"),
               "flicker_raw": float("nan"), "flicker_out": float("nan")}
        if self._prev is None:
            out = d.copy()
        else:
            prgb, praw, pout = self._prev
            mx, my, valid = flow_correspondence(rgb, prgb)
            rec["consistent"] = float(valid.mean())
            warped = _remap(pout, mx, my)
            if self.align and valid.mean() >= MIN_CONSISTENT:
                s, t = robust_affine(d[valid], warped[valid])
                if s > 0:
                    self._fit = ((1 - self.leak) * float(s) + self.leak, (1 - self.leak_shift) * float(t))
            s, t = self._fit if self.align else (1.0, 0.0)
            out = np.maximum(s * d + t, MIN_RELATIVE)
            if self.smooth > 0:
                agree = valid & (np.abs(warped - out) <= SMOOTH_AGREE * out)
                out = np.where(agree, self.smooth * warped + (1.0 - self.smooth) * out, out)
            rec["flicker_raw"] = pair_flicker(d, praw, mx, my, valid)
            rec["flicker_out"] = pair_flicker(out, pout, mx, my, valid)
        out = np.maximum(out, MIN_RELATIVE)
        rec.update(median_out=float(np.median(out)), scale=self._fit[0] if self.align else 1.0,
                   shift=self._fit[1] if self.align else 0.0)
        self.records.append(rec)
        self._prev = (rgb, d, out)
        return out.astype(np.float32)

    def summary(self) -> dict:
        """Mean flow flicker of the raw and of the output sequence, and the settings (JSON-able)."""
        def mean(key):
            v = np.array([r[key] for r in self.records[1:]], dtype=np.float64)
            return float(np.nanmean(v)) if np.isfinite(v).any() else None

        return {"temporal_align": self.align, "temporal_smooth": self.smooth, "frames": len(self.records),
                "flicker_raw": mean("flicker_raw"), "flicker_out": mean("flicker_out"),
                "flicker_note": "mean over consecutive frames of |D_{k-1}(flow(p)) - D_k(p)| / D_k(p) on "
                                "forward-backward consistent DIS-flow pixels (relative depth; the true "
                                "depth change between frames also counts)"}


def consistency_figure(records: list, path, *, title: str = "", overwrite: bool = False):
    """Per-frame median depth and flicker of the raw and of the consistent depth, as PNG.

    ``records``: :attr:`VideoDepth.records`. Returns the path written (atomically).
    """
    from .figures import _pyplot, _save

    _, plt = _pyplot()
    k = np.arange(len(records))
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    a.plot(k, [r["median_raw"] for r in records], label="per-frame network depth", color="tab:gray")
    a.plot(k, [r["median_out"] for r in records], label="written (consistent)", color="tab:blue")
    a.set_ylabel("median relative depth")
    a.legend(loc="best", fontsize=8)
    b.plot(k, [r["flicker_raw"] for r in records], color="tab:gray", label="per-frame")
    b.plot(k, [r["flicker_out"] for r in records], color="tab:blue", label="written")
    b.set_ylabel("flicker vs previous frame")
    b.set_xlabel("frame")
    b.legend(loc="best", fontsize=8)
    a.set_title(title or "temporal consistency", fontsize=10)
    fig.tight_layout()
    return _save(fig, path, plt, dpi=100, overwrite=overwrite)


__all__ = ["VideoDepth", "consistency_figure"]
