"""Metric depth from sparse known ranges (depth completion), NumPy/SciPy/OpenCV only.

A robot usually knows a few metric ranges per frame (SLAM or visual-odometry keypoints, a DVL or
altimeter beam, a laser pair). :func:`complete` turns those points, optionally together with a
relative depth map (a prior or the network), into a dense **metric depth map in metres** (along
the optical axis, larger = farther).

Methods
-------
``interp``
    The points alone: linear interpolation over their Delaunay triangulation, nearest point
    outside the convex hull (:func:`scipy.interpolate.griddata`). The baseline every table shows.
``spline``
    The points alone: a robust smoothing thin-plate spline in log depth. Smooth where the points
    are sparse, extrapolates by the fitted plane instead of repeating the border point (held
    within 1.5x of the measured range), and drops points whose leave-one-out residual is a gross
    outlier.
``affine``
    The relative map with one global scale and shift fitted to the points (trimmed least squares,
    :func:`uwprior.metrics.align_sparse`). Uses nothing local.
``local`` (default)
    ``spline`` of the log-ratio between the points and the affine-aligned relative map, added back
    to that map with a weight ``a`` in [0, 1] chosen per image by leave-one-out cross-validation
    on the points themselves: ``log D = S(log d - a log A) + a log A``, ``A`` the affine map.
    A relative map that predicts the held-out points well gets ``a`` near 1 and contributes its
    detail (edges, objects) between points; one that does not gets ``a`` = 0 and the result is
    ``spline``: a bad relative map cannot do much harm. With a constant relative map it reduces
    exactly to the points-alone base (``base="spline"``, or ``interp`` with ``base="linear"``):
    the log-ratio's spline is held within 1.5x of the points' ratios, as ``spline`` holds its own.
    Outliers are judged on that log-ratio at the chosen weight (a correct range on a near object
    the map shows is kept, however much it stands out from the points around it).

Coordinates
-----------
Points are an (N, 3) array ``row, col, depth_m``: **full-resolution pixel coordinates** of the
image (pixel centres at integers, row down, col right) and metric depth along the optical axis.
The relative map may have another resolution; it is sampled with pixel-centre alignment
(:func:`uwprior.metrics.sample_at`).

References
----------
.. [1] Duchon, "Splines minimizing rotation-invariant semi-norms in Sobolev spaces", 1977
   (thin-plate spline); Wahba, "Spline models for observational data", SIAM 1990, Ch. 4
   (the smoothing spline's hat matrix and the closed-form leave-one-out residual
   ``e_i / (1 - H_ii)``).
.. [2] Ebner et al., "Metrically scaled monocular depth estimation through sparse priors for
   underwater robots" (UW-Depth), ICRA 2024: the sparse-prior protocol on FLSea (depth <= 10 m).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.interpolate import griddata

from .errors import InputError
from .io import check_sparse_values

#: Completion methods of :func:`complete`, default first.
COMPLETION_METHODS = ("local", "spline", "interp", "affine")
#: Fewest usable points: a plane (the spline's polynomial part, and affine's scale + shift with
#: one point to spare) needs three.
MIN_POINTS = 3
#: Smoothing of the thin-plate spline (the ridge added to its kernel matrix, coordinates scaled so
#: that the image's longer side is 1, values in log metres). Chosen on held-out synthetic renderings
#: (`python bench/bench_sparse.py --synthetic runs/sparse_data/val --tune`: abs_rel 0.0328, 0.0321,
#: 0.0313, 0.0310, 0.0310 for 1e-4, 3e-4, 1e-3, 3e-3, 1e-2), not on the real dev frames.
SPLINE_SMOOTHING = 3e-3
#: Grid step in pixels on which the spline is evaluated before bilinear upsampling; the spline is
#: smooth on this scale (points are tens of pixels apart) and the relative map adds the detail.
SPLINE_STEP = 16
#: Most points the spline solves with (an (N+3)^2 dense system); more are subsampled evenly.
SPLINE_MAX_POINTS = 2000
#: Leave-one-out outlier rejection: a point whose LOO log residual exceeds this many robust sigmas
#: (1.4826 MAD) and ``OUTLIER_FLOOR`` is dropped and the spline refitted.
OUTLIER_SIGMAS = 5.0
#: ... but never for a residual below 50 % (log 1.5): range noise of a few percent is not an outlier.
OUTLIER_FLOOR = float(np.log(1.5))
#: ``spline`` stays within [min / f, max * f] of the measured ranges (10 random points of the FLSea
#: dev frames: abs_rel 0.196 unclamped, 0.186 with f = 1.5; no change with 30 or more points).
EXTRAPOLATION_FACTOR = 1.5
#: Candidate weights of the relative map in ``local``.
LOCAL_WEIGHTS = np.linspace(0.0, 1.0, 11)
#: Exact duplicates are merged; two depths at one pixel that differ by more than this (relative)
#: are a contradiction and refused.
DUPLICATE_RTOL = 0.01


@dataclass
class Completion:
    """Result of :func:`complete`.

    Attributes
    ----------
    depth : ndarray
        float32 HxW **metric depth in metres** along the optical axis, larger = farther, > 0.
    method : str
        The method used.
    info : dict
        What was used: points given / used / dropped (``n_given`` = ``n_outside`` +
        ``n_duplicates`` + ``n_outliers`` + ``n_used``; ``n_used`` = ``len(points)``), and per
        method the affine fit, the relative map's weight ``a`` and its leave-one-out error.
    points : ndarray
        (M, 3) the points the result rests on (validated; for ``spline`` and ``local`` without the
        rejected outliers).
    """

    depth: np.ndarray
    method: str
    info: dict = field(default_factory=dict)
    points: np.ndarray | None = None


# ----------------------------------------------------------------------------------- points
def prepare_points(points, shape: tuple, *, name: str = "sparse points") -> tuple[np.ndarray, dict]:
    """Validate sparse ranges for an image of ``shape`` and return the usable ones.

    Parameters
    ----------
    points : array_like
        (N, 3) ``row, col, depth_m``, full-resolution pixel coordinates of the image.
    shape : (H, W)
        The image's full resolution.
    name : str
        Used in messages (e.g. the CSV's path).

    Returns
    -------
    points : ndarray
        float64 (M, 3), inside the image, exact duplicates merged.
    info : dict
        ``n_given``, ``n_outside`` (dropped, with a warning), ``n_duplicates`` (merged).

    Raises
    ------
    InputError
        Not (N, 3); NaN, inf, <= 0 or implausible depth (:func:`uwprior.io.check_sparse_values`)
        or non-finite coordinates; every point outside the image (typically a CSV for another
        image size); one pixel given two different depths; fewer than :data:`MIN_POINTS` usable
        points.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name}: expected (N, 3) row,col,depth_m, got shape {pts.shape}")
    n = len(pts)
    if n == 0:
        raise InputError(f"{name}: no points")
    check_sparse_values(pts, name=name, first_line=1)
    h, w = int(shape[0]), int(shape[1])
    inside = (pts[:, 0] >= -0.5) & (pts[:, 0] <= h - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= w - 0.5)
    n_out = int((~inside).sum())
    if n_out == n:
        raise InputError(f"{name}: all {n} points lie outside the {h}x{w} image (row in "
                         f"[{pts[:, 0].min():.0f}, {pts[:, 0].max():.0f}], col in "
                         f"[{pts[:, 1].min():.0f}, {pts[:, 1].max():.0f}]); coordinates are "
                         "full-resolution pixel row, col of this image")
    if n_out:
        warnings.warn(f"{name}: {n_out} of {n} points lie outside the {h}x{w} image and are ignored",
                      stacklevel=2)
    pts = pts[inside]
    key = np.round(pts[:, :2], 3)
    uniq, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    n_dup = len(pts) - len(uniq)
    if n_dup:
        lo = np.full(len(uniq), np.inf)
        hi = np.zeros(len(uniq))
        np.minimum.at(lo, inv, pts[:, 2])
        np.maximum.at(hi, inv, pts[:, 2])
        clash = hi > lo * (1 + DUPLICATE_RTOL)
        if clash.any():
            j = int(np.flatnonzero(clash)[0])
            raise InputError(f"{name}: pixel (row {uniq[j, 0]:g}, col {uniq[j, 1]:g}) is given "
                             f"{counts[j]} different depths ({lo[j]:.4g}-{hi[j]:.4g} m)")
        first = np.unique(inv, return_index=True)[1]
        pts = pts[np.sort(first)]
    if len(pts) < MIN_POINTS:
        raise InputError(f"{name}: {len(pts)} usable point(s) inside the image; completion needs "
                         f">= {MIN_POINTS}")
    return pts, {"n_given": n, "n_outside": n_out, "n_duplicates": int(n_dup), "n_used": len(pts)}


# ------------------------------------------------------------------------ thin-plate spline
def _tps_kernel(r2: np.ndarray) -> np.ndarray:
    """phi(r) = r^2 log r, written in r^2 (phi = r2 log(r2) / 2), 0 at r = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = 0.5 * r2 * np.log(r2)
    k[r2 <= 0] = 0.0
    return k


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


@dataclass
class _Spline:
    """A fitted smoothing thin-plate spline; ``centres`` in normalised coordinates."""

    centres: np.ndarray
    weights: np.ndarray      # (N, k)
    poly: np.ndarray         # (3, k): constant, row, col
    loo: np.ndarray          # (N, k) leave-one-out residuals (value - LOO prediction)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        k = _tps_kernel(_sqdist(q, self.centres))
        return k @ self.weights + self.poly[0] + q[:, :1] * self.poly[1] + q[:, 1:2] * self.poly[2]


#: points whose spread across their principal line is below this (normalised units) are collinear
COLLINEAR_TOL = 1e-6


def _poly_basis(xy: np.ndarray) -> np.ndarray:
    """``B`` (3, k): the spline's polynomial part is ``[1, x, y] @ B @ c``. k = 3 (a plane) for
    points that span the plane; k = 2 (constant + slope along the line, constant across it) for
    collinear points, e.g. a laser line, where a plane is not determined and the bordered system
    is singular; k = 1 (a constant) for a single point or points at one place."""
    centre = xy.mean(0)
    _, sv, vt = np.linalg.svd(xy - centre, full_matrices=False)
    sv = np.concatenate([sv, np.zeros(2 - len(sv))])
    if sv[0] <= COLLINEAR_TOL * np.sqrt(len(xy)):
        return np.array([[1.0], [0.0], [0.0]])
    if sv[1] > COLLINEAR_TOL * np.sqrt(len(xy)):
        return np.eye(3)
    u = vt[0]  # the line's direction: t = (xy - centre) . u
    return np.array([[1.0, -float(centre @ u)], [0.0, u[0]], [0.0, u[1]]])


def _system_inverse(xy: np.ndarray, smoothing: float) -> tuple[np.ndarray, np.ndarray]:
    """A^-1 of the bordered smoothing-spline system [[K + s I, P], [P^T, 0]], P = [1, x, y] B,
    and the basis ``B`` (:func:`_poly_basis`; the system is singular when P has a dependent
    column, so such a column is never in it)."""
    import scipy.linalg

    n = len(xy)
    basis = _poly_basis(xy)
    k = basis.shape[1]
    a = np.zeros((n + k, n + k))
    a[:n, :n] = _tps_kernel(_sqdist(xy, xy)) + smoothing * np.eye(n)
    p = np.column_stack([np.ones(n), xy]) @ basis
    a[:n, n:] = p
    a[n:, :n] = p.T
    import warnings

    try:
        with warnings.catch_warnings():  # judged below: scipy only warns on a singular matrix
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            ainv = scipy.linalg.inv(a, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        ainv = None
    if ainv is None or not np.isfinite(ainv).all() or np.abs(ainv @ a - np.eye(n + k)).max() > 1e-3:
        ainv = np.linalg.pinv(a)  # still singular (e.g. interpolation through repeated points)
    return ainv, basis


def _solve(ainv: np.ndarray, xy: np.ndarray, values: np.ndarray, basis: np.ndarray) -> _Spline:
    """Weights, plane and leave-one-out residuals of the spline with system inverse ``ainv``
    (built with the polynomial ``basis``).
    The fitted values are v - s w and the leave-one-out residual is w_i / (A^-1)_ii (Wahba 1990):
    exact, no refits; also for smoothing = 0 (interpolation), where (A^-1)_ii < 0."""
    n = len(xy)
    sol = ainv[:, :n] @ values
    w = sol[:n]
    diag = np.diag(ainv)[:n, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        loo = np.where(np.abs(diag) > 1e-300, w / diag, 0.0)
    return _Spline(xy, w, basis @ sol[n:], loo)


def _fit_spline(xy: np.ndarray, values: np.ndarray, smoothing: float) -> _Spline:
    """Smoothing TPS through (xy, values), values (N, k): minimises
    sum (f(x_i) - v_i)^2 + smoothing * J(f) (Wahba 1990), as the bordered linear system."""
    ainv, basis = _system_inverse(xy, smoothing)
    return _solve(ainv, xy, values, basis)


def _drop_points(ainv: np.ndarray, drop: np.ndarray) -> np.ndarray:
    """The system inverse without the points ``drop`` (indices < N), from the full one, with no
    new inversion: inv(A_SS) = (A^-1)_SS - (A^-1)_SR ((A^-1)_RR)^-1 (A^-1)_RS (Schur complement)."""
    keep = np.setdiff1d(np.arange(len(ainv)), drop)
    a_sr = ainv[np.ix_(keep, drop)]
    return ainv[np.ix_(keep, keep)] - a_sr @ np.linalg.solve(ainv[np.ix_(drop, drop)], a_sr.T)


def _robust_sigma(x: np.ndarray) -> float:
    return 1.4826 * float(np.median(np.abs(x - np.median(x))))


def _outlier_threshold(e: np.ndarray) -> float:
    """The residual beyond which a point is a gross outlier, from the leave-one-out residuals
    ``e`` of the points kept (:data:`OUTLIER_SIGMAS` robust sigmas, at least :data:`OUTLIER_FLOOR`)."""
    return max(OUTLIER_SIGMAS * _robust_sigma(e), OUTLIER_FLOOR)


def _hold(logv: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Log values held within :data:`EXTRAPOLATION_FACTOR` of the ``measured`` ones: a fitted
    plane extrapolates beyond the points, and with few points, or points in one corner, it can
    run away."""
    f = np.log(EXTRAPOLATION_FACTOR)
    return np.clip(logv, measured.min() - f, measured.max() + f)


def _robust_fit(xy: np.ndarray, values: np.ndarray, smoothing: float,
                combine=None) -> tuple[_Spline, np.ndarray]:
    """Fit, drop gross outliers by their leave-one-out residual, refit (at most twice; the refit
    downdates the system inverse instead of inverting again), then take back the dropped points
    that the final fit predicts within the threshold (a gross outlier also spoils its neighbours'
    leave-one-out residuals, and they were dropped with it). The residual judged is
    ``loo @ combine(loo)``, ``combine`` giving a (K,) vector from the (M, K) leave-one-out residuals
    of the kept points; default the first column. Returns the final spline (fitted on the kept
    points) and the kept mask."""
    combine = (lambda loo: np.eye(loo.shape[1])[0]) if combine is None else combine
    keep = np.ones(len(xy), bool)
    ainv, basis = _system_inverse(xy, smoothing)
    sp = _solve(ainv, xy, values, basis)
    for _ in range(2):
        if keep.sum() <= MIN_POINTS + 1:
            break
        e = sp.loo @ combine(sp.loo)
        bad = np.abs(e) > _outlier_threshold(e)
        if not bad.any() or keep.sum() - bad.sum() < MIN_POINTS:
            break
        rest = np.flatnonzero(keep)[~bad]
        if _poly_basis(xy[rest]).shape[1] < basis.shape[1]:
            break  # the points left would be collinear: the downdate cannot drop the plane term
        ainv = _drop_points(ainv, np.flatnonzero(bad))
        keep[np.flatnonzero(keep)[bad]] = False
        sp = _solve(ainv, xy[keep], values[keep], basis)
    if not keep.all():
        c = combine(sp.loo)
        e = sp.loo @ c
        dropped = np.flatnonzero(~keep)
        r = (values[dropped] - sp(xy[dropped])) @ c
        back = np.abs(r) <= _outlier_threshold(e)
        if back.any():
            keep[dropped[back]] = True
            sp = _fit_spline(xy[keep], values[keep], smoothing)
    return sp, keep


def _local_errors(loo: np.ndarray) -> list:
    """``local``'s leave-one-out abs_rel at the points for each weight in :data:`LOCAL_WEIGHTS`,
    from the spline's residuals of (log depth, log affine map)."""
    return [float(np.mean(np.abs(np.expm1(-(loo[:, 0] - a * loo[:, 1]))))) for a in LOCAL_WEIGHTS]


def _grid_eval(spline: _Spline, shape: tuple, scale: float, step: int) -> np.ndarray:
    """Evaluate the spline on a grid of ``step`` pixels and upsample bilinearly to ``shape``."""
    h, w = shape
    step = max(1, int(step))
    gr = np.arange(0, h + step, step, dtype=np.float64)
    gc = np.arange(0, w + step, step, dtype=np.float64)
    rr, cc = np.meshgrid(gr, gc, indexing="ij")
    q = np.column_stack([rr.ravel(), cc.ravel()]) / scale
    vals = spline(q)
    out = []
    for k in range(vals.shape[1]):
        g = vals[:, k].reshape(rr.shape).astype(np.float32)
        if step == 1:
            out.append(g[:h, :w])
            continue
        # grid node j sits at pixel j * step: an affine map, not cv2.resize's centre convention
        m = np.float32([[1.0 / step, 0, 0], [0, 1.0 / step, 0]])
        out.append(cv2.warpAffine(g, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_REPLICATE))
    return np.stack(out, axis=-1)


def _subsample(n: int, k: int) -> np.ndarray:
    return np.arange(n) if n <= k else np.linspace(0, n - 1, k).round().astype(np.intp)


# -------------------------------------------------------------------------------- methods
def _interp(pts: np.ndarray, shape: tuple, values: np.ndarray | None = None) -> np.ndarray:
    h, w = shape
    v = pts[:, 2] if values is None else values
    rr, cc = np.mgrid[0:h, 0:w]
    try:
        out = griddata(pts[:, :2], v, (rr, cc), method="linear")
    except Exception:  # collinear points (QhullError): no triangulation, nearest everywhere
        out = np.full(shape, np.nan)
    outside = ~np.isfinite(out)
    if outside.any():   # nearest point only where the triangulation does not reach
        out[outside] = griddata(pts[:, :2], v, (rr[outside], cc[outside]), method="nearest")
    return out


def _affine(relative: np.ndarray, pts: np.ndarray, shape: tuple) -> tuple[np.ndarray, dict]:
    """Relative map -> metres by the trimmed scale + shift fit. A fit with scale <= 0 (the points
    contradict the map's depth order, or the map is constant) replaces the map by the median
    range (it then carries no information) and says so with ``"unusable": True``."""
    from .metrics import align_sparse, resize_to

    s, t, fit = align_sparse(relative, pts, shape=shape, shift=True)
    if not s > 0:
        return (np.full(shape, float(np.median(pts[:, 2]))),
                {"scale": float(s), "shift": float(t), **fit, "unusable": True})
    aff = s * resize_to(relative, shape).astype(np.float64) + t
    # an affine fit can go <= 0 at the near end of a map that is not linear in depth: floor it at
    # a tenth of the nearest measured range (no point says anything closer is possible)
    floor = 0.1 * float(pts[:, 2].min())
    return np.maximum(aff, floor), {"scale": float(s), "shift": float(t), **fit}


def complete(points, shape: tuple | None = None, relative=None, *, method: str = "local",
             base: str = "spline", smoothing: float = SPLINE_SMOOTHING, step: int = SPLINE_STEP,
             weight: float | None = None, name: str = "sparse points") -> Completion:
    """Dense metric depth from sparse ranges and (optionally) a relative depth map.

    Parameters
    ----------
    points : array_like
        (N, 3) ``row, col, depth_m``: full-resolution pixel coordinates and metres
        (:func:`prepare_points` validates them).
    shape : (H, W), optional
        Output (full) resolution; default ``relative.shape``. Required without ``relative``.
    relative : ndarray, optional
        HxW relative depth (larger = farther, arbitrary scale and offset; any resolution), e.g. a
        prior's ``.depth`` or the network's output. Needed by ``affine``; used by ``local``.
    method : {"local", "spline", "interp", "affine"}
        See the module docstring.
    base : {"spline", "linear"}
        ``local`` only: how the log-ratio residuals are spread between points (``linear`` = the
        ``interp`` triangulation).
    smoothing : float
        Thin-plate smoothing (:data:`SPLINE_SMOOTHING`); 0 interpolates exactly.
    step : int
        Spline evaluation grid in pixels (:data:`SPLINE_STEP`), bilinear in between.
    weight : float, optional
        ``local`` only: fix the relative map's weight ``a`` instead of choosing it by
        leave-one-out cross-validation (1 = trust the map fully, 0 = ignore it).
    name : str
        Used in error messages.

    Returns
    -------
    Completion
        ``.depth`` float32 HxW metres (> 0, larger = farther); ``.info`` says what was used.
    """
    if method not in COMPLETION_METHODS:
        raise InputError(f"unknown completion method {method!r}; choose from {', '.join(COMPLETION_METHODS)}")
    if base not in ("spline", "linear"):
        raise InputError(f"base must be 'spline' or 'linear', got {base!r}")
    if relative is not None:
        relative = np.asarray(relative, dtype=np.float64)
        if relative.ndim != 2:
            raise InputError(f"relative depth must be an HxW map, got shape {relative.shape}")
        if not np.isfinite(relative).all():
            raise InputError("relative depth contains NaN or inf")
        shape = relative.shape if shape is None else shape
    if shape is None:
        raise InputError("complete() needs the image shape when no relative map is given")
    shape = (int(shape[0]), int(shape[1]))
    if method in ("affine", "local") and relative is None:
        raise InputError(f"completion method {method!r} needs a relative depth map")
    pts, info = prepare_points(points, shape, name=name)
    out = _complete(pts, info, relative, shape, method=method, base=base, smoothing=smoothing, step=step,
                    weight=weight, name=name)
    bad = ~(np.isfinite(out.depth) & (out.depth > 0))
    if bad.any():  # never a silently broken map (kept as a guard: no known input reaches it)
        raise InputError(f"{name}: completion {method!r} gave no usable depth at {int(bad.sum())} of "
                         f"{bad.size} pixels (points at {len(pts)} place(s) too few or degenerate for it); "
                         "the method 'interp' needs no more")
    return out


def _complete(pts, info, relative, shape, *, method, base, smoothing, step, weight, name) -> Completion:
    """:func:`complete` on validated points (its body; the caller checks the result)."""
    h, w = shape
    scale = float(max(h, w))
    ld = np.log(pts[:, 2])
    if method == "interp":
        return Completion(_interp(pts, shape).astype(np.float32), method, info, pts)
    if method == "affine":
        aff, fit = _affine(relative, pts, shape)
        if fit.get("unusable"):
            warnings.warn(f"{name}: the points contradict the relative map's depth order (fitted "
                          f"scale {fit['scale']:.3g}); 'affine' falls back to their median range",
                          stacklevel=3)
        return Completion(aff.astype(np.float32), method, {**info, "affine": fit}, pts)

    sub = _subsample(len(pts), SPLINE_MAX_POINTS)
    if len(sub) < info["n_used"]:
        info["n_spline"] = len(sub)
    all_pts = pts
    rest = np.setdiff1d(np.arange(len(all_pts)), sub)
    pts, ld = pts[sub], ld[sub]
    xy = pts[:, :2] / scale

    def inliers(sp, keep, c, values, fields):
        """Every given point except the outliers: those the spline rejected and, of the points
        left out of its subsample (never judged by it), those the final fit (``fields``, HxWxK
        from :func:`_grid_eval`) predicts worse than the outlier threshold (``values(points)``:
        the fitted (M, K) values, ``c``: how they combine into the residual judged). Also sets
        ``n_used`` and ``n_outliers``."""
        from .metrics import sample_at

        drop = np.zeros(len(all_pts), bool)
        drop[sub[~keep]] = True
        if len(rest):
            q = all_pts[rest]
            fit = np.column_stack([sample_at(fields[..., k], q[:, 0], q[:, 1]) for k in range(fields.shape[-1])])
            r = (values(q) - fit) @ c
            drop[rest[np.abs(r) > _outlier_threshold(sp.loo @ c)]] = True
        info.update(n_used=int((~drop).sum()), n_outliers=int(drop.sum()))
        return all_pts[~drop]
    if method == "spline":
        sp, keep = _robust_fit(xy, ld[:, None], smoothing)
        fields = _grid_eval(sp, shape, scale, step)
        used = inliers(sp, keep, np.ones(1), lambda p: np.log(p[:, 2:3]), fields)
        # outside the points the spline extrapolates its fitted plane; with few points that plane
        # can run away, so it is held within EXTRAPOLATION_FACTOR of the measured range (of the
        # points kept: a rejected outlier measured nothing)
        logd = _hold(fields[..., 0], ld[keep])
        return Completion(np.exp(logd).astype(np.float32), method,
                          {**info, "loo_abs_rel": float(np.mean(np.abs(np.expm1(-sp.loo[:, 0]))))},
                          used)

    # local: S(ld - a la) + a la = S(ld) - a S(la) + a la, since the smoother is linear in its values
    from .metrics import sample_at

    aff, fit = _affine(relative, pts, shape)
    la_pts = np.log(sample_at(aff, pts[:, 0], pts[:, 1], mode="bilinear"))
    fixed = None if weight is None else float(np.clip(weight, 0.0, 1.0))

    def ratio(loo):
        # a point is judged by what local would predict for it (the log-ratio to the map at the
        # weight the points choose), not by its raw log depth: a correct range on a near object
        # that the map shows is no outlier, though it stands out from the points around it
        a = fixed if fixed is not None else float(LOCAL_WEIGHTS[int(np.argmin(_local_errors(loo)))])
        return np.array([1.0, -a])
    sp, keep = _robust_fit(xy, np.column_stack([ld, la_pts]), smoothing, combine=ratio)
    fields = _grid_eval(sp, shape, scale, step) if base == "spline" or len(rest) else None
    used = inliers(sp, keep, ratio(sp.loo), lambda p: np.column_stack(
        [np.log(p[:, 2]), np.log(sample_at(aff, p[:, 0], p[:, 1], mode="bilinear"))]), fields)
    pts, ld, la_pts = pts[keep], ld[keep], la_pts[keep]
    if fixed is None:
        # leave-one-out error of the log depth at every point, for each candidate weight
        errs = _local_errors(sp.loo)
        a = float(LOCAL_WEIGHTS[int(np.argmin(errs))])
        loo = {"loo_abs_rel": min(errs), "loo_abs_rel_points_alone": errs[0]}
    else:
        a = fixed
        loo = {}
    la = np.log(aff)
    if base == "spline":
        # the log-ratio's spline held like ``spline``'s (a = 0 gives exactly ``spline``)
        logd = _hold(fields[..., 0] - a * fields[..., 1], ld - a * la_pts) + a * la
    else:
        # ratio interpolated linearly, so that a constant map gives exactly ``interp``
        aa = np.exp(a * la)
        logd = np.log(_interp(pts, shape, pts[:, 2] / np.exp(a * la_pts)) * aa)
    return Completion(np.exp(logd).astype(np.float32), method,
                      {**info, "affine": fit, "weight": a, "base": base, **loo}, used)


__all__ = ["complete", "prepare_points", "Completion", "COMPLETION_METHODS", "MIN_POINTS"]
