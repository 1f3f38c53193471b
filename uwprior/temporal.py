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
4. :class:`TemporalWindow` (``predict VIDEO``'s default, radius 2): each output frame is the mean
   of its own depth and its neighbours' (k-2..k+2) warped into it through DIS flow (the chain's
   flows for k-1 and k+1), on forward-backward consistent pixels that agree within
   :data:`WINDOW_AGREE`. Symmetric in time, so a steady approach of the camera (frame k-1 farther,
   k+1 nearer) cancels to first order, which a causal EMA cannot do; the output lags the input by
   ``radius`` frames.

With a camera ``K`` (``predict``'s default: ``--intrinsics``, the sequence's ``dataset.json``, or a
60 degree field of view), every flow-warped depth -- the chain's alignment target, the EMA's and
the window's neighbours -- is also moved by the camera's motion between the two frames, found by
PnP from the flow and the warped frame's own depth (:func:`relative_pose`,
:func:`transfer_depth`): frame k-1's depth moved to frame k's time, so that a camera moving
forward is not taken for the network changing its scale. Without a camera (``K=None``,
``--temporal-motion flow``) the flow alone warps the depth; a true change of the whole scene's
depth then cannot be told from a change of the network's scale, and the chained alignment
attributes such a change to the network. ``bench/bench_flicker.py`` measures what each does.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from .metrics import _gray8, _remap, dis_flow, flow_correspondence, pair_flicker

#: Fewest flow-consistent pixels (fraction of the frame) to refit the scale and shift; with
#: fewer (a cut, a flash) the previous frame's fit is kept.
MIN_CONSISTENT = 0.05
#: Smoothing blends only pixels where the warped previous output and the aligned new depth agree
#: within this relative difference (larger: a moving object or an occlusion the check missed).
SMOOTH_AGREE = 0.15
#: Each frame's chained scale and shift are pulled this fraction of the way back to the network's
#: own (1, 0), so the chain cannot drift: the video keeps the network's level over ~1 / LEAK
#: frames while frame-to-frame jitter is removed. Flow-only warps (no camera): without the pull
#: the chain also cancels the true depth change between frames (the camera moving forward makes
#: the scene nearer) and drifts (bench/bench_flicker.py).
LEAK = 0.1
#: The same pull for the shift, stronger: a camera moving forward changes every depth by about the
#: same amount (a shift, not a scale), which a flow-only chain cannot tell from the network's offset.
LEAK_SHIFT = 0.3
#: :data:`LEAK` and :data:`LEAK_SHIFT` when the camera's motion is modelled (``K`` given): the warped
#: depth then already holds the true depth change, so a weaker pull suffices; 0.03 / 0.1 flickered
#: least on the seed-600 tuning sequences (0.1 / 0.3 more, 0.01 / 0.03 drifts).
LEAK_CAMERA = 0.03
LEAK_SHIFT_CAMERA = 0.1
#: :class:`TemporalWindow`: a neighbour's warped depth joins a pixel's mean only where it is within
#: this relative difference of the pixel's own (a moving object or a missed occlusion). Chosen with
#: the radius on sequences of seed 600 (``bench/bench_flicker.py``), not on the reported ones.
WINDOW_AGREE = 0.5
#: :class:`TemporalWindow` radius used by ``uwdepth predict`` for videos (frames on each side).
#: Chosen on the seed-600 tuning sequences with the shipped ``fused`` and the camera's motion
#: (flicker 0.0334 / 0.0297 / 0.0289 for radius 1 / 2 / 3, README "Video"): 2, since 3 gains little
#: for two more optical flows per frame.
WINDOW_RADIUS = 2
#: Smallest output depth (the relative-depth floor of ``uwdepth predict``'s outputs).
MIN_RELATIVE = 1e-4


#: :func:`relative_pose`: at most this many flow-consistent pixels (evenly spaced) go into PnP
POSE_POINTS = 2000
#: :func:`relative_pose`: fewest of them (and fewest RANSAC inliers) for a pose; with fewer the
#: depth is moved by the flow alone
MIN_POSE_POINTS = 60
#: :func:`relative_pose`: RANSAC reprojection threshold in pixels (DIS flow is good to ~1 px)
POSE_REPROJ = 2.0


def default_camera(height: int, width: int, fov_deg: float = 60.0) -> np.ndarray:
    """Pinhole K (3x3, pixels) with a ``fov_deg`` horizontal field of view, principal point at the
    image centre (pixel (row i, column j) centre at (u, v) = (j, i))."""
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def _rays(map_x: np.ndarray, map_y: np.ndarray, K: np.ndarray):
    return (map_x - K[0, 2]) / K[0, 0], (map_y - K[1, 2]) / K[1, 1]


def relative_pose(depth_j, map_x, map_y, valid, K, *, points: int = POSE_POINTS,
                  reproj: float = POSE_REPROJ, min_points: int = MIN_POSE_POINTS):
    """Camera motion from frame j to frame k from frame j's depth and optical-flow correspondences.

    Frame k's pixel p = (u, v) (column, row) was seen at q = (map_x(p), map_y(p)) in frame j
    (:func:`uwprior.metrics.flow_correspondence` of k against j). Its 3-D point in camera j is
    ``X_j = D_j(q) K^-1 (q, 1)`` (D_j: z-depth, any consistent unit -- relative depth too); the
    rotation R and translation t with ``K (R X_j + t) ~ p`` are found by PnP (OpenCV EPnP inside
    RANSAC, then Levenberg-Marquardt on the inliers), from at most ``points`` evenly spaced valid
    pixels. t is in the unit of D_j. Deterministic (OpenCV's RNG is seeded per call).

    Returns
    -------
    (R, t, inlier_fraction) with R 3x3 and t (3,), or None when fewer than ``min_points`` pixels
    (or inliers) are usable or PnP fails.
    """
    d = np.asarray(depth_j, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    mx, my, ok = (np.asarray(a) for a in (map_x, map_y, valid))
    z = _remap(d, mx, my)
    ok = ok & np.isfinite(z) & (z > MIN_RELATIVE)
    idx = _spread(ok, points)
    if idx.size < min_points:
        return None
    v, u = np.divmod(idx, d.shape[1])
    zq = z.ravel()[idx]
    rx, ry = _rays(mx.ravel()[idx], my.ravel()[idx], K)
    obj = np.stack([rx * zq, ry * zq, zq], axis=1)
    img = np.stack([u, v], axis=1).astype(np.float64)
    return _pnp(obj, img, K, reproj=reproj, min_points=min_points)


def forward_pose(depth_j, pos_x, pos_y, valid, K, *, points: int = POSE_POINTS,
                 reproj: float = POSE_REPROJ, min_points: int = MIN_POSE_POINTS):
    """Camera motion from frame j to frame k from frame j's depth and where its pixels land in k.

    The forward twin of :func:`relative_pose`: frame j's pixel p = (u, v) is seen at
    (pos_x(p), pos_y(p)) in frame k (p plus the optical flow j -> k); its 3-D point in camera j is
    ``X_j = D_j(p) K^-1 (p, 1)`` and PnP finds R, t with ``K (R X_j + t) ~ pos(p)``. t is in the
    unit of D_j (relative depth too). Same solver, sampling and return value as
    :func:`relative_pose`: (R, t, inlier_fraction) or None.
    """
    d = np.asarray(depth_j, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    px, py, ok = (np.asarray(a) for a in (pos_x, pos_y, valid))
    ok = ok & np.isfinite(d) & (d > MIN_RELATIVE) & np.isfinite(px) & np.isfinite(py)
    idx = _spread(ok, points)
    if idx.size < min_points:
        return None
    v, u = np.divmod(idx, d.shape[1])
    zq = d.ravel()[idx]
    rx, ry = _rays(u.astype(np.float64), v.astype(np.float64), K)
    obj = np.stack([rx * zq, ry * zq, zq], axis=1)
    img = np.stack([px.ravel()[idx], py.ravel()[idx]], axis=1).astype(np.float64)
    return _pnp(obj, img, K, reproj=reproj, min_points=min_points)


def _spread(ok: np.ndarray, points: int) -> np.ndarray:
    """Flat indices of the ``ok`` pixels, at most ``points`` of them evenly spaced."""
    idx = np.flatnonzero(ok)
    if idx.size > points:
        idx = idx[np.linspace(0, idx.size - 1, points).round().astype(np.int64)]
    return idx


def _pnp(obj, img, K, *, reproj: float, min_points: int):
    """EPnP in RANSAC, then Levenberg-Marquardt on the inliers: (R, t, inlier fraction) or None."""
    import cv2

    cv2.setRNGSeed(0)
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            obj, img, K, None, reprojectionError=float(reproj), iterationsCount=100, confidence=0.99,
            flags=cv2.SOLVEPNP_EPNP)
        if not found or inliers is None or len(inliers) < min_points:
            return None
        inl = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], K, None, rvec, tvec)
    except cv2.error:  # degenerate points (all on a line, ...)
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        return None
    R, _ = cv2.Rodrigues(rvec)
    return R, tvec.ravel(), float(len(inl) / len(obj))


def transfer_depth(depth_j, map_x, map_y, R, t, K) -> np.ndarray:
    """Frame j's depth moved into frame k: for each pixel p of frame k, the z-depth in camera k of
    the 3-D point that frame j shows at (map_x(p), map_y(p)), ``z_k = (R X_j + t)_z`` with
    ``X_j = D_j(q) K^-1 (q, 1)`` (:func:`relative_pose` gives R, t). A flow-only warp,
    ``D_j(q)``, keeps the depth the point had in frame j: a camera moving forward makes it too far.
    float64 HxW (>= the relative-depth floor)."""
    mx, my = np.asarray(map_x, dtype=np.float64), np.asarray(map_y, dtype=np.float64)
    z = _remap(np.asarray(depth_j, dtype=np.float64), mx, my)
    rx, ry = _rays(mx, my, np.asarray(K, dtype=np.float64))
    zk = z * (R[2, 0] * rx + R[2, 1] * ry + R[2, 2]) + t[2]
    return np.maximum(zk, MIN_RELATIVE)


def warp_depth(depth_j, map_x, map_y, valid, K=None):
    """Frame j's depth in frame k: :func:`transfer_depth` with :func:`relative_pose` when a camera
    ``K`` is given and a pose is found, else the flow-only warp ``D_j(map(p))``.
    Returns (HxW float64, pose or None)."""
    pose = relative_pose(depth_j, map_x, map_y, valid, K) if K is not None else None
    if pose is None:
        return _remap(np.asarray(depth_j, dtype=np.float64), map_x, map_y), None
    return transfer_depth(depth_j, map_x, map_y, pose[0], pose[1], K), pose


#: :func:`two_view_depth`: at most this many flow-consistent pixels (evenly spaced) estimate the
#: essential matrix; all of them are then triangulated
GEOMETRY_POINTS = 3000
#: :func:`two_view_depth`: RANSAC threshold of the essential matrix, pixels
GEOMETRY_RANSAC = 0.5
#: :func:`two_view_depth`: a pixel's depth is kept only where its two rays meet at this angle or
#: more (degrees): with less parallax the triangulated depth is mostly flow noise
MIN_PARALLAX_DEG = 0.5
#: :func:`two_view_depth`: and only where the triangulated point reprojects within this many pixels
#: into both frames. 0.5 on 18 tuning sequences (seeds 600-602, 610-621; triangulated_depth against
#: frames t -+ 2, mean per sequence): Pearson / Spearman / log-Pearson against the rendered depth
#: 0.874 / 0.939 / 0.919 on 62 % of the frame, against 0.856 / 0.923 / 0.902 on 64 % with 1 px
#: (with 1 px, a parallax of at least 1 or 2 degrees instead of 0.5: 0.868 / 0.929 / 0.904 and
#: 0.858 / 0.935 / 0.876)
MAX_REPROJ = 0.5


class TwoView(NamedTuple):
    """What :func:`two_view_depth` determines from one pair of frames."""

    #: HxW z-depth of frame j in units of the baseline (NaN where not determined)
    depth: np.ndarray
    #: rotation of camera j into camera k (3x3)
    R: np.ndarray
    #: unit translation of camera j into camera k (3,)
    t: np.ndarray
    #: HxW angle in degrees at which the two rays meet (NaN where depth is): the relative depth
    #: error of a triangulated point grows as 1 / parallax
    parallax: np.ndarray


def two_view_depth(pos_x, pos_y, valid, K, *, points: int = GEOMETRY_POINTS,
                   ransac_px: float = GEOMETRY_RANSAC, min_parallax_deg: float = MIN_PARALLAX_DEG,
                   max_reproj: float = MAX_REPROJ, min_points: int = MIN_POSE_POINTS):
    """Frame j's depth from its optical flow to frame k alone: essential matrix, then triangulation.

    Structure from motion of two calibrated views, which needs no depth at all: frame j's pixel
    p = (u, v) is seen at q = (pos_x(p), pos_y(p)) in frame k; the essential matrix of the
    ``valid`` correspondences (five-point algorithm in RANSAC, ``cv2.findEssentialMat``, from at
    most ``points`` evenly spaced ones) gives the motion R, t with |t| = 1 (``cv2.recoverPose``,
    cheirality); every valid pixel is then triangulated (``cv2.triangulatePoints``, linear) to its
    z-depth in camera j. A pixel is kept where its point lies in front of both cameras, reprojects
    within ``max_reproj`` pixels into both frames, and its two rays meet at ``min_parallax_deg``
    or more; elsewhere the result is NaN.

    Returns
    -------
    TwoView (depth, R, t, parallax) or None
        ``depth``: HxW float64 z-depth of frame j in units of the (unknown) baseline -- relative
        depth, larger = farther, one unknown scale per pair --, NaN where not determined;
        ``parallax``: HxW angle between the two rays in degrees (NaN where ``depth`` is). None
        when fewer than ``min_points`` correspondences (or essential-matrix inliers) are usable,
        or the motion is degenerate (no translation).

    Notes
    -----
    The depth a monocular video determines by its own geometry: what ``uwdepth adapt --geometry``
    teaches the network (``bench/bench_video_geometry.py`` measures it against rendered depth).
    Pixels on independently moving objects that pass the flow check are triangulated wrongly; the
    RANSAC inliers of the essential matrix are those of the static scene.
    """
    import cv2

    K = np.asarray(K, dtype=np.float64)
    px, py = np.asarray(pos_x, dtype=np.float64), np.asarray(pos_y, dtype=np.float64)
    ok = np.asarray(valid, bool) & np.isfinite(px) & np.isfinite(py)
    h, w = ok.shape
    all_idx = np.flatnonzero(ok)
    idx = _spread(ok, points)
    if idx.size < min_points:
        return None
    v, u = np.divmod(idx, w)
    p1 = np.stack([u, v], 1).astype(np.float64)
    p2 = np.stack([px.ravel()[idx], py.ravel()[idx]], 1)
    cv2.setRNGSeed(0)
    try:
        E, inl = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, float(ransac_px))
        if E is None or E.shape[0] < 3 or inl is None or int(inl.sum()) < min_points:
            return None
        n_good, R, t, _ = cv2.recoverPose(E[:3], p1, p2, K, mask=inl.copy())
    except cv2.error:
        return None
    if n_good < min_points or not np.all(np.isfinite(t)) or np.linalg.norm(t) < 1e-9:
        return None
    t = t.ravel() / np.linalg.norm(t)
    v, u = np.divmod(all_idx, w)
    q1 = np.stack([u, v], 0).astype(np.float64)
    q2 = np.stack([px.ravel()[all_idx], py.ravel()[all_idx]], 0)
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([R, t.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, q1, q2)
    with np.errstate(divide="ignore", invalid="ignore"):
        X = X[:3] / X[3]
        X2 = R @ X + t[:, None]
        z1, z2 = X[2], X2[2]
        r1 = K @ X
        r2 = K @ X2
        e1 = np.hypot(r1[0] / r1[2] - q1[0], r1[1] / r1[2] - q1[1])
        e2 = np.hypot(r2[0] / r2[2] - q2[0], r2[1] / r2[2] - q2[1])
        # parallax: the angle at the point between the rays to the two camera centres (0 and -R^T t)
        c2 = -R.T @ t
        a, b = -X, c2[:, None] - X
        cos = (a * b).sum(0) / (np.linalg.norm(a, axis=0) * np.linalg.norm(b, axis=0))
    keep = (np.isfinite(z1) & (z1 > 0) & (z2 > 0) & (e1 <= max_reproj) & (e2 <= max_reproj)
            & (cos <= np.cos(np.radians(min_parallax_deg))))
    depth = np.full(h * w, np.nan)
    depth[all_idx[keep]] = z1[keep]
    par = np.full(h * w, np.nan)
    par[all_idx[keep]] = np.degrees(np.arccos(np.clip(cos[keep], -1.0, 1.0)))
    return TwoView(depth.reshape(h, w), R, t, par.reshape(h, w))


#: :func:`triangulated_depth`: where two pairs both give a pixel's depth they must agree within
#: this relative difference (after matching their scales), else the pixel is dropped
GEOMETRY_AGREE = 0.15
#: :func:`triangulated_depth`: the pairs' depths must rank the pixels they share alike (Spearman
#: rho at least this), else the frame has no depth: two independent triangulations that disagree
#: say that the flow or the motion is wrong (turbid water, little texture). 0.8 on 12 tuning
#: sequences (seeds 610-621, with the 1 px reprojection bound then in use): kept 81 % of the frames, whose first pair ranks the rendered depth at
#: 0.947, against 0.752 for the frames it drops (0.7: 92 % kept at 0.927; 0.9: 68 % at 0.965)
GEOMETRY_MIN_RANK = 0.8


def triangulated_depth(rgb, others, K, *, agree: float = GEOMETRY_AGREE, min_rank: float = GEOMETRY_MIN_RANK,
                       min_pairs: int = 2, return_parallax: bool = False, flow_preset: str = "medium", **kw):
    """A frame's relative depth from its motion against other frames of the same video.

    For each frame in ``others`` the forward-backward consistent DIS flow of ``rgb`` to it
    (:func:`uwprior.metrics.flow_correspondence`, DIS preset ``flow_preset``) gives a two-view depth
    (:func:`two_view_depth`, keyword options ``kw`` passed on), each in its own unknown scale. The
    pairs' depths are brought to the first usable pair's scale (median log ratio on the pixels
    both determine) and must rank those pixels alike (Spearman rho >= ``min_rank``, else None);
    where several pairs determine a pixel they must also agree within ``agree`` (else it is
    dropped) and their geometric mean is taken; a pixel one pair determines keeps that pair's
    depth. The result is divided by its median. Fewer than ``min_pairs`` usable pairs: None (one
    pair cannot be checked against another).

    Returns HxW float64 relative z-depth (median 1, larger = farther), NaN where not determined,
    or None. With ``return_parallax``: ``(depth, parallax)``, ``parallax`` the root sum of squares
    of the ray angles (degrees, :class:`TwoView`) of the pairs that determined each pixel, NaN
    where ``depth`` is -- the relative error of ``depth`` falls as 1 / parallax (first order:
    sigma(log z) = sigma_ray / parallax, sigma_ray the angular error of a ray) down to a floor of
    flow noise (``bench/bench_geometry_parallax.py``: ~0.085 / parallax in log depth, degrees, to
    a floor of ~0.017 from ~6 degrees); or None.
    """
    from .metrics import spearman

    logs, pars = [], []
    for other in others:
        mx, my, valid = flow_correspondence(rgb, other, preset=flow_preset)
        r = two_view_depth(mx, my, valid, K, **kw)
        if r is None:
            continue
        lz = np.log(r.depth)
        if logs:
            both = np.isfinite(lz) & np.isfinite(logs[0])
            if both.sum() < MIN_POSE_POINTS:
                continue
            idx = _spread(both, 5000)
            if spearman(lz.ravel()[idx], logs[0].ravel()[idx]) < min_rank:
                return None
            lz = lz - np.median(lz[both] - logs[0][both])
        logs.append(lz)
        pars.append(r.parallax)
    if len(logs) < max(1, min_pairs):
        return None
    stack = np.stack(logs)
    n = np.isfinite(stack).sum(0)
    with warnings.catch_warnings():  # all-NaN pixels: NaN, no warning
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(stack, 0)
        spread = np.nanmax(stack, 0) - np.nanmin(stack, 0)
    out = np.where((n >= 1) & ~((n > 1) & (spread > np.log1p(agree))), mean, np.nan)
    good = np.isfinite(out)
    if not good.any():
        return None
    depth = np.exp(out - np.median(out[good]))
    if not return_parallax:
        return depth
    par = np.sqrt(np.nansum(np.stack(pars) ** 2, 0))
    return depth, np.where(good, par, np.nan)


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
    leak, leak_shift : float, optional
        Pull of the chained scale / shift back to the network's own, in [0, 1]; default
        :data:`LEAK` / :data:`LEAK_SHIFT` without a camera, :data:`LEAK_CAMERA` /
        :data:`LEAK_SHIFT_CAMERA` with one.
    K : ndarray, optional
        3x3 pinhole camera of the frames (pixels). Given, each warped depth is moved by the
        camera's motion between the frames (:func:`warp_depth`); None: the flow alone.

    Attributes
    ----------
    records : list of dict
        Per frame: ``median_raw``, ``median_out`` (median depth of the raw and of the output map),
        ``scale``, ``shift`` (the chained fit applied to the raw depth), ``consistent`` (fraction
        of flow-consistent pixels), ``pose`` (whether the camera's motion was found; from frame 1), ``flicker_raw``, ``flicker_out`` (:func:`uwprior.metrics.
        pair_flicker` of this frame against the previous one through the flow, NaN for frame 0).
    """

    def __init__(self, *, align: bool = True, smooth: float = 0.0, leak: float | None = None,
                 leak_shift: float | None = None, K=None):
        if leak is None:
            leak = LEAK if K is None else LEAK_CAMERA
        if leak_shift is None:
            leak_shift = LEAK_SHIFT if K is None else LEAK_SHIFT_CAMERA
        if not 0.0 <= smooth < 1.0:
            raise ValueError(f"smooth must be in [0, 1), got {smooth}")
        if not 0.0 <= leak <= 1.0:
            raise ValueError(f"leak must be in [0, 1], got {leak}")
        if not 0.0 <= leak_shift <= 1.0:
            raise ValueError(f"leak_shift must be in [0, 1], got {leak_shift}")
        self.align, self.smooth, self.leak, self.leak_shift = bool(align), float(smooth), float(leak), float(leak_shift)
        self.K = None if K is None else np.asarray(K, dtype=np.float64)
        self.records: list = []
        #: DIS flows (this frame -> previous, previous -> this) of the last call (None for frame 0),
        #: for :class:`TemporalWindow` to reuse
        self.last_flows = None
        #: the last frame as DIS flow's 8-bit gray (:func:`uwprior.metrics._gray8`), for
        #: :meth:`TemporalWindow.push` to reuse
        self.last_gray = None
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
        gray = self.last_gray = _gray8(rgb)  # once per frame (DIS flow needs 8-bit gray)
        if self._prev is None:
            out = d.copy()
        else:
            prgb, praw, pout = self._prev
            self.last_flows = (dis_flow(gray, prgb), dis_flow(prgb, gray))
            mx, my, valid = flow_correspondence(gray, prgb, flows=self.last_flows)
            rec["consistent"] = float(valid.mean())
            warped, pose = warp_depth(pout, mx, my, valid, self.K)
            rec["pose"] = pose is not None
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
        self._prev = (gray, d, out)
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


class TemporalWindow:
    """Flow-guided mean over a window of frames, offline (each output waits for ``radius`` frames).

    ``push(rgb, depth, flows_to_prev=None)`` takes the next frame (depth already in one scale for
    the video, e.g. :class:`VideoDepth`'s output) and returns the frames now complete, in order, as
    ``(index, depth)``; :meth:`flush` returns the rest at the end. Output frame k is, per pixel,
    the mean of D_k and of every D_j (0 < |j - k| <= radius) warped into frame k through DIS flow,
    over the pixels where the flow is forward-backward consistent and the warped D_j is within
    ``agree`` x D_k of D_k. ``flows_to_prev`` = (flow k -> k-1, flow k-1 -> k) reuses flows already
    computed (:attr:`VideoDepth.last_flows`), so radius 1 costs no extra optical flow.

    ``records`` (per output frame): ``flicker_out`` (:func:`uwprior.metrics.pair_flicker` of the
    output against the previous output through the flow, NaN for frame 0) and ``median_out``.
    """

    def __init__(self, radius: int = WINDOW_RADIUS, *, agree: float = WINDOW_AGREE, K=None):
        if int(radius) < 0:
            raise ValueError(f"radius must be >= 0, got {radius}")
        if not agree > 0:
            raise ValueError(f"agree must be > 0, got {agree}")
        self.radius, self.agree = int(radius), float(agree)
        self.K = None if K is None else np.asarray(K, dtype=np.float64)
        self.records: list = []
        self._rgb, self._depth, self._flows = {}, {}, {}
        self._n = 0  # frames pushed
        self._done = 0  # frames returned
        self._last_out = None

    def _flow(self, a: int, b: int):
        if (a, b) not in self._flows:
            self._flows[(a, b)] = dis_flow(self._rgb[a], self._rgb[b])
        return self._flows[(a, b)]

    def _finish(self, k: int) -> np.ndarray:
        d = self._depth[k].astype(np.float64)
        acc, cnt = d.copy(), np.ones_like(d)
        maps = {}
        for j in range(max(0, k - self.radius), min(self._n, k + self.radius + 1)):
            if j == k:
                continue
            mx, my, valid = flow_correspondence(self._rgb[k], self._rgb[j], flows=(self._flow(k, j), self._flow(j, k)))
            maps[j] = (mx, my, valid)
            w, _ = warp_depth(self._depth[j], mx, my, valid, self.K)
            ok = valid & (np.abs(w - d) <= self.agree * d)
            acc[ok] += w[ok]
            cnt[ok] += 1
        out = np.maximum(acc / cnt, MIN_RELATIVE).astype(np.float32)
        rec = {"median_out": float(np.median(out)), "flicker_out": float("nan")}
        if self._last_out is not None:
            mx, my, valid = maps.get(k - 1) or flow_correspondence(
                self._rgb[k], self._rgb[k - 1], flows=(self._flow(k, k - 1), self._flow(k - 1, k)))
            rec["flicker_out"] = pair_flicker(out, self._last_out, mx, my, valid)
        self.records.append(rec)
        self._last_out = out
        # forget what no later frame needs (frame k itself is the next frame's flicker reference)
        old = k - max(self.radius, 1)
        self._rgb.pop(old, None), self._depth.pop(old, None)
        for key in [key for key in self._flows if min(key) <= old]:
            del self._flows[key]
        return out

    def push(self, rgb, depth, flows_to_prev=None) -> list:
        """Add frame ``self._n``; returns the list of ``(index, depth)`` completed by it.
        ``rgb``: the frame (HxWx3), or already its 8-bit gray (:attr:`VideoDepth.last_gray`)."""
        k = self._n
        self._rgb[k] = _gray8(rgb)  # only DIS flow reads it
        self._depth[k] = np.asarray(depth, dtype=np.float32)
        if flows_to_prev is not None and k > 0:
            self._flows[(k, k - 1)], self._flows[(k - 1, k)] = flows_to_prev
        self._n += 1
        ready = []
        while self._done < self._n - self.radius:
            ready.append((self._done, self._finish(self._done)))
            self._done += 1
        return ready

    def flush(self) -> list:
        """The frames still held back, in order (call once at the end of the video)."""
        ready = []
        while self._done < self._n:
            ready.append((self._done, self._finish(self._done)))
            self._done += 1
        return ready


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
    a.set_ylabel("median relative depth\n(larger = farther)")
    a.legend(loc="best", fontsize=8)
    b.plot(k, [r["flicker_raw"] for r in records], color="tab:gray", label="per-frame")
    b.plot(k, [r["flicker_out"] for r in records], color="tab:blue", label="written")
    b.set_ylabel("flicker vs previous frame\n(mean |ΔD|/D, fraction)")
    b.set_xlabel("frame")
    b.legend(loc="best", fontsize=8)
    a.set_title(title or "temporal consistency", fontsize=10)
    fig.tight_layout()
    return _save(fig, path, plt, dpi=100, overwrite=overwrite)


__all__ = ["TemporalWindow", "TwoView", "VideoDepth", "consistency_figure", "default_camera", "forward_pose", "relative_pose",
           "transfer_depth", "triangulated_depth", "two_view_depth",
           "warp_depth"]
