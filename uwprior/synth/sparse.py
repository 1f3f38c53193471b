"""Simulated sparse ranges that look like what a robot gets (for training and validating completion).

A camera robot's metric points come from keypoints that a visual-odometry or SLAM front end
tracked (so they sit on texture, corners and edges, not on a uniform grid), a few per frame to a
few hundred, with range noise of a few percent and the occasional wrong match. :func:`simulate_sparse`
draws such points from a rendered frame with exact depth.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Keypoint detectors (OpenCV): Shi-Tomasi "good features to track", FAST corners, ORB.
DETECTORS = ("gftt", "fast", "orb")


def _keypoints(gray8: np.ndarray, detector: str, n: int) -> np.ndarray:
    """(K, 2) row, col of up to a few times ``n`` keypoints, strongest first."""
    if detector == "gftt":
        c = cv2.goodFeaturesToTrack(gray8, maxCorners=max(4 * n, 50), qualityLevel=0.001, minDistance=3)
        return np.zeros((0, 2)) if c is None else c.reshape(-1, 2)[:, ::-1].astype(np.float64)
    if detector == "fast":
        kps = cv2.FastFeatureDetector_create(threshold=5).detect(gray8)
    elif detector == "orb":
        kps = cv2.ORB_create(nfeatures=max(4 * n, 50), edgeThreshold=8, fastThreshold=5).detect(gray8)
    else:
        raise ValueError(f"detector must be one of {DETECTORS}, got {detector!r}")
    kps = sorted(kps, key=lambda k: -k.response)
    return np.array([(k.pt[1], k.pt[0]) for k in kps], dtype=np.float64).reshape(-1, 2)


def simulate_sparse(rgb: np.ndarray, depth: np.ndarray, rng: np.random.Generator, *,
                    n: int | tuple = (10, 500), noise: float | tuple = (0.0, 0.05),
                    outliers: float | tuple = (0.0, 0.03), detector: str | None = None) -> np.ndarray:
    """Sparse ``row, col, depth_m`` points on keypoints of a rendered frame.

    Parameters
    ----------
    rgb : ndarray
        HxWx3 float RGB in [0, 1] (the rendered, underwater image).
    depth : ndarray
        HxW true metric depth in metres; 0, NaN and inf are invalid and never sampled.
    rng : numpy.random.Generator
    n : int or (lo, hi)
        Points per frame (drawn log-uniformly in [lo, hi] when a range). Fewer are returned when
        the frame has fewer valid keypoints; random valid pixels top them up to at least 3.
    noise : float or (lo, hi)
        Multiplicative range noise: depth * (1 + sigma * N(0, 1)), sigma drawn uniformly.
    outliers : float or (lo, hi)
        Fraction of points replaced by a gross error (depth times a factor in [0.3, 0.7] or
        [1.5, 3], as a wrong stereo or tracking match gives).
    detector : {"gftt", "fast", "orb"}, optional
        Keypoint detector; default drawn at random.

    Returns
    -------
    ndarray
        float64 (N, 3): row, col (integer pixel centres, full resolution), depth in metres > 0.
    """
    h, w = depth.shape
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        return np.zeros((0, 3))
    k = int(round(np.exp(rng.uniform(np.log(n[0]), np.log(n[1]))))) if isinstance(n, tuple) else int(n)
    k = max(k, 3)
    det = detector or DETECTORS[rng.integers(len(DETECTORS))]
    gray = cv2.cvtColor((np.clip(rgb, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    kp = np.rint(_keypoints(gray, det, k)).astype(np.intp)
    kp = kp[(kp[:, 0] >= 0) & (kp[:, 0] < h) & (kp[:, 1] >= 0) & (kp[:, 1] < w)]
    kp = kp[valid[kp[:, 0], kp[:, 1]]] if len(kp) else kp.reshape(0, 2)
    kp = np.unique(kp, axis=0) if len(kp) else kp
    if len(kp) > k:
        kp = kp[rng.choice(len(kp), k, replace=False)]
    if len(kp) < 3:
        extra = np.argwhere(valid)
        extra = extra[rng.choice(len(extra), min(3, len(extra)), replace=False)]
        kp = np.unique(np.concatenate([kp.reshape(-1, 2), extra]), axis=0)
    d = depth[kp[:, 0], kp[:, 1]].astype(np.float64)
    sigma = rng.uniform(*noise) if isinstance(noise, tuple) else float(noise)
    d = d * np.maximum(1.0 + sigma * rng.standard_normal(len(d)), 0.05)
    frac = rng.uniform(*outliers) if isinstance(outliers, tuple) else float(outliers)
    m = rng.random(len(d)) < frac
    factor = np.where(rng.random(len(d)) < 0.5, rng.uniform(0.3, 0.7, len(d)), rng.uniform(1.5, 3.0, len(d)))
    d[m] *= factor[m]
    return np.column_stack([kp.astype(np.float64), d])


__all__ = ["simulate_sparse", "DETECTORS"]
