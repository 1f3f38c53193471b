"""Depth metrics and the alignment of a prediction to ground truth (NumPy/SciPy only).

Conventions
-----------
* Ground truth ``gt`` is **metric depth in metres** along the optical axis; a pixel is valid when it
  is finite and > 0 (and <= ``max_depth`` when given), as :func:`uwprior.io.valid_mask`.
* A prediction is **relative depth** (larger = farther, arbitrary scale and offset, the
  :class:`uwprior.PriorResult` convention) unless it is declared metric; relative predictions are
  brought to metres by :func:`align` before the error metrics are computed.
* The metric functions (:func:`abs_rel` ... :func:`spearman`) take two equal-shape arrays holding
  only the pixels to score (``pred[valid]``, ``gt[valid]``) in metres; log metrics need pred > 0,
  which :func:`evaluate_depth` ensures by clipping the aligned prediction to ``[min_depth, ...]``.
* Every metric is the value for **one image**. Means over a dataset are means of the per-image
  values (this is what reproduces the FLSea reference table, README "Results"; pooling all pixels
  of all images does not).

References
----------
.. [1] Eigen, Puhrsch, Fergus, "Depth map prediction from a single image using a multi-scale deep
   network", NeurIPS 2014 (abs_rel, sq_rel, rmse, rmse_log, delta thresholds; scale-invariant
   error, Eq. 1).
.. [2] ULAD-Depth, Eq. 5: SILog with alpha = 10, lambda = 0.85 (following AdaBins).
.. [3] Yang et al. 2022, self-supervised underwater depth, Sec. 4.2: Pearson rho and
   SI-MSE "as in UW-Net" [4].
.. [4] Gupta & Mitra, "Unsupervised single image underwater depth estimation" (UW-Net), ICIP 2019,
   and its released ``evaluate_metrics.py``: SI-MSE = 1/(2n) sum (log p - log g + a)^2 with
   a = mean(log g - log p), i.e. Eigen's Eq. 1; Pearson r of prediction and ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

#: Alignment methods of :func:`align`.
ALIGNMENTS = ("none", "median", "lstsq", "lstsq-disp", "sparse")
#: Metric keys returned by :func:`compute_metrics`, in table order.
METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog",
                "a1", "a2", "a3", "pearson", "si_mse", "spearman")
#: Which way is better for each metric: -1 lower, +1 higher.
BETTER = {"abs_rel": -1, "sq_rel": -1, "rmse": -1, "rmse_log": -1, "log10": -1, "silog": -1,
          "a1": 1, "a2": 1, "a3": 1, "pearson": 1, "si_mse": -1, "spearman": 1}
#: Smallest depth in metres a prediction is clipped to after alignment, so that the log metrics and
#: the ratio thresholds are defined (1 mm: no underwater camera sees closer).
MIN_DEPTH = 1e-3
#: SILog constants of ULAD-Depth Eq. 5, which takes them from AdaBins: lambda = 0.85, alpha = 10.
SILOG_LAMBDA = 0.85
SILOG_ALPHA = 10.0
#: Trimmed least squares for sparse alignment: points with |residual| > this many robust sigmas
#: (1.4826 MAD, the normal-consistent MAD) are dropped before the refit.
SPARSE_TRIM_SIGMAS = 3.0


# ------------------------------------------------------------------------------------ metrics
def _pair(pred, gt) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(pred, dtype=np.float64).ravel()
    g = np.asarray(gt, dtype=np.float64).ravel()
    if p.shape != g.shape:
        raise ValueError(f"pred and gt must hold the same number of pixels, got {p.shape} and {g.shape}")
    if p.size == 0:
        raise ValueError("no pixels to score")
    return p, g


def _positive(p: np.ndarray, g: np.ndarray, name: str) -> None:
    if not (np.all(p > 0) and np.all(g > 0)):
        raise ValueError(f"{name} needs pred > 0 and gt > 0 (clip the aligned prediction first)")


def abs_rel(pred, gt) -> float:
    """Absolute relative error mean(|p - g| / g) [1]. Unitless; lower is better."""
    p, g = _pair(pred, gt)
    return float(np.mean(np.abs(p - g) / g))


def sq_rel(pred, gt) -> float:
    """Squared relative error mean((p - g)^2 / g) [1]. In metres; lower is better."""
    p, g = _pair(pred, gt)
    return float(np.mean((p - g) ** 2 / g))


def rmse(pred, gt) -> float:
    """Root mean squared error sqrt(mean((p - g)^2)) [1]. In metres; lower is better."""
    p, g = _pair(pred, gt)
    return float(np.sqrt(np.mean((p - g) ** 2)))


def rmse_log(pred, gt) -> float:
    """sqrt(mean((ln p - ln g)^2)) [1], natural log. Unitless; lower is better."""
    p, g = _pair(pred, gt)
    _positive(p, g, "rmse_log")
    return float(np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2)))


def log10(pred, gt) -> float:
    """Mean absolute log10 error mean(|log10 p - log10 g|). Unitless; lower is better."""
    p, g = _pair(pred, gt)
    _positive(p, g, "log10")
    return float(np.mean(np.abs(np.log10(p) - np.log10(g))))


def silog(pred, gt, *, lam: float = SILOG_LAMBDA, alpha: float = SILOG_ALPHA) -> float:
    """Scale-invariant log error of ULAD-Depth Eq. 5 [2].

    ``alpha * sqrt(mean(d^2) - lam * mean(d)^2)`` with ``d = ln p - ln g`` (natural log) over the
    K scored pixels; defaults ``alpha = 10``, ``lam = 0.85`` as in Eq. 5, so the value equals that
    training loss. (The KITTI benchmark's "SILog" is ``alpha = 100, lam = 1``.) Unitless; lower
    is better. For ``lam = 1`` it is invariant to a global scale of ``p``.
    """
    p, g = _pair(pred, gt)
    _positive(p, g, "silog")
    d = np.log(p) - np.log(g)
    return float(alpha * np.sqrt(max(np.mean(d ** 2) - lam * np.mean(d) ** 2, 0.0)))


def si_mse(pred, gt) -> float:
    """Scale-invariant MSE in log space, as used by Yang et al. 2022 (Sec. 4.2) following UW-Net [3, 4].

    ``1/(2n) * sum_i (ln p_i - ln g_i + a)^2`` with ``a = mean(ln g - ln p)``, which is
    ``0.5 * var(ln p - ln g)`` (Eigen et al. [1] Eq. 1 with its factor 1/2; UW-Net's released
    ``sq_sinv`` computes exactly this, per image). Invariant to a global scale of ``p``. Natural
    log, unitless; lower is better.
    """
    p, g = _pair(pred, gt)
    _positive(p, g, "si_mse")
    d = np.log(p) - np.log(g)
    return float(0.5 * np.mean((d - d.mean()) ** 2))


def threshold_accuracy(pred, gt, *, power: int = 1) -> float:
    """delta < 1.25^power: fraction of pixels with max(p/g, g/p) < 1.25^power [1].

    In [0, 1]; higher is better. ``a1``, ``a2``, ``a3`` are powers 1, 2, 3.
    """
    p, g = _pair(pred, gt)
    _positive(p, g, "threshold_accuracy")
    ratio = np.maximum(p / g, g / p)
    return float(np.mean(ratio < 1.25 ** power))


def pearson(pred, gt) -> float:
    """Pearson correlation r of p and g (Yang et al. 2022 "rho", UW-Net's ``pearsonr``) [3, 4].

    In [-1, 1]; higher is better; invariant to a positive affine map of ``p`` (so to lstsq
    alignment, up to a sign flip). **0.0, not NaN**, when ``p`` or ``g`` is constant: a constant
    prediction carries no ordering information, and a finite value keeps dataset means defined
    (the reference table gives the constant baseline a correlation of 0.00).
    """
    p, g = _pair(pred, gt)
    p = p - p.mean()
    g = g - g.mean()
    den = np.sqrt(np.sum(p * p) * np.sum(g * g))
    if not den > 1e-300 * p.size:
        return 0.0
    return float(np.clip(np.sum(p * g) / den, -1.0, 1.0))


def spearman(pred, gt) -> float:
    """Spearman rank correlation: Pearson r of the ranks (ties get their average rank).

    In [-1, 1]; higher is better; invariant to any increasing map of ``p``. 0.0 (not NaN) when
    ``p`` or ``g`` is constant, as :func:`pearson`.
    """
    p, g = _pair(pred, gt)
    from scipy.stats import rankdata  # imported here: scipy.stats costs ~0.7 s at start-up

    return pearson(rankdata(p), rankdata(g))


def compute_metrics(pred, gt, *, order=None) -> dict:
    """All metrics of one image as a dict (keys :data:`METRIC_NAMES`).

    Parameters
    ----------
    pred, gt : array_like
        The scored pixels only: aligned prediction and ground truth, metres, both > 0.
    order : array_like, optional
        What the correlations (``pearson``, ``spearman``) compare with ``gt``: by default ``pred``.
        :func:`evaluate_depth` passes the prediction **before** alignment, oriented as depth, so
        that an inverted prior scores a negative correlation instead of being flipped by a
        negative lstsq scale.
    """
    p, g = _pair(pred, gt)
    o = p if order is None else _pair(order, gt)[0]
    return {
        "abs_rel": abs_rel(p, g),
        "sq_rel": sq_rel(p, g),
        "rmse": rmse(p, g),
        "rmse_log": rmse_log(p, g),
        "log10": log10(p, g),
        "silog": silog(p, g),
        "a1": threshold_accuracy(p, g, power=1),
        "a2": threshold_accuracy(p, g, power=2),
        "a3": threshold_accuracy(p, g, power=3),
        "pearson": pearson(o, g),
        "si_mse": si_mse(p, g),
        "spearman": spearman(o, g),
    }


# ---------------------------------------------------------------------------------- alignment
@dataclass
class Alignment:
    """An aligned prediction.

    Attributes
    ----------
    depth : ndarray
        float32, the prediction's shape: metric depth in metres, ``scale * pred + shift`` (or
        ``1 / (scale * pred + shift)`` for ``"lstsq-disp"``), clipped to ``[min_depth, max_depth]``.
    method : str
        One of :data:`ALIGNMENTS`.
    scale, shift : float
        The fitted map (shift 0 for "none", "median" and scale-only sparse fits).
    info : dict
        Details, e.g. the number of sparse points used and kept as inliers.
    """

    depth: np.ndarray
    method: str
    scale: float
    shift: float
    info: dict = field(default_factory=dict)


def lstsq_fit(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares y ~ s x + t over flat arrays -> (s, t). For constant x: s = 0, t = mean(y).

    x counts as constant when its spread is at rounding level (RMS deviation <= 1e-12 of max |x|,
    far below float32 resolution): a constant map read through bilinear interpolation differs by
    ~1e-16, which would otherwise give a scale of +-1e15 of either sign.

    The one scale-and-shift fit of the project (alignment here, the fusion rule of
    :mod:`uwdepth.refine.fusion`); pass float64 for sums over many pixels."""
    mx, my = x.mean(), y.mean()
    dx = x - mx
    sxx = float(np.sum(dx * dx))
    if not sxx > x.size * (1e-12 * float(np.max(np.abs(x), initial=0.0))) ** 2:
        return 0.0, float(my)
    s = float(np.sum(dx * (y - my)) / sxx)
    return s, float(my - s * mx)


def sample_at(image: np.ndarray, rows, cols, *, shape: tuple | None = None,
              mode: str = "bilinear") -> np.ndarray:
    """Sample a 2-D map at (row, col) coordinates given in another (full) resolution.

    Parameters
    ----------
    image : ndarray
        HxW map (e.g. a prediction at network resolution).
    rows, cols : array_like
        Pixel coordinates (float) in a ``shape`` frame, pixel centres at integers.
    shape : (H0, W0), optional
        The frame the coordinates refer to; default ``image.shape``. Coordinates are mapped with
        pixel-centre alignment, ``r' = (r + 0.5) * h / H0 - 0.5`` (what ``cv2.resize`` does).
    mode : {"bilinear", "nearest"}
        Interpolation. Points outside the image are clamped to the border pixel.

    Returns
    -------
    ndarray
        float64 (N,) values.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise ValueError(f"sample_at needs an HxW map, got shape {img.shape}")
    h, w = img.shape
    h0, w0 = (h, w) if shape is None else (int(shape[0]), int(shape[1]))
    r = (np.asarray(rows, dtype=np.float64) + 0.5) * (h / h0) - 0.5
    c = (np.asarray(cols, dtype=np.float64) + 0.5) * (w / w0) - 0.5
    r = np.clip(r, 0, h - 1)
    c = np.clip(c, 0, w - 1)
    if mode == "nearest":
        return img[np.rint(r).astype(np.intp), np.rint(c).astype(np.intp)]
    if mode == "bilinear":
        from scipy.ndimage import map_coordinates

        return map_coordinates(img, [r, c], order=1, mode="nearest")
    raise ValueError(f"mode must be 'bilinear' or 'nearest', got {mode!r}")


def _trimmed_lstsq(x: np.ndarray, y: np.ndarray, *, iterations: int = 10) -> tuple[float, float, np.ndarray]:
    """Robust y ~ s x + t: start from the median ratio, then refit least squares on the points
    within ``SPARSE_TRIM_SIGMAS`` robust sigmas of the current fit until the inliers settle."""
    pos = x > 0
    s = float(np.median(y[pos] / x[pos])) if pos.any() else 0.0
    t = float(np.median(y - s * x))
    inl = np.ones(x.size, bool)
    for _ in range(iterations):
        res = y - (s * x + t)
        sigma = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        # floor: a fit that is exact on most points must not reject the rest for rounding noise
        sigma = max(sigma, 1e-6 * max(float(np.median(np.abs(y))), 1e-12))
        new = np.abs(res) <= SPARSE_TRIM_SIGMAS * sigma
        if new.sum() < 2:
            break
        s, t = lstsq_fit(x[new], y[new])
        if np.array_equal(new, inl):
            break
        inl = new
    return s, t, inl


def align_sparse(pred, points, *, shape: tuple | None = None, shift: bool = True,
                 sample: str = "bilinear") -> tuple[float, float, dict]:
    """Fit metric scale (and shift) of a relative prediction to sparse ranges.

    Parameters
    ----------
    pred : ndarray
        HxW relative depth (larger = farther), any resolution.
    points : ndarray
        (N, 3) ``row, col, depth_m`` at full-resolution pixel coordinates (as
        :func:`uwprior.io.read_sparse` returns).
    shape : (H0, W0), optional
        The full resolution the coordinates refer to; default ``pred.shape``.
    shift : bool
        True: fit ``depth = s * pred + t`` by trimmed least squares (start at the median ratio,
        drop points beyond 3 robust sigmas = 3 * 1.4826 * MAD of the residuals, refit, repeat until
        the inlier set is stable, at most 10 times); tolerates a minority of gross outliers.
        False: scale only, ``s = median(depth_i / pred_i)`` over points with pred > 0 (breakdown
        point 50 %).
    sample : {"bilinear", "nearest"}
        How the prediction is read at the points (:func:`sample_at`).

    Returns
    -------
    scale, shift : float
    info : dict
        ``n_points`` used and ``n_inliers``.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"sparse points must be an (N, 3) row,col,depth_m array, got shape {pts.shape}")
    pred = np.asarray(pred)
    h0, w0 = pred.shape if shape is None else shape
    ok = (np.isfinite(pts).all(axis=1) & (pts[:, 2] > 0) & (pts[:, 0] >= -0.5) & (pts[:, 0] <= h0 - 0.5)
          & (pts[:, 1] >= -0.5) & (pts[:, 1] <= w0 - 0.5))
    pts = pts[ok]
    x = sample_at(pred, pts[:, 0], pts[:, 1], shape=(h0, w0), mode=sample) if len(pts) else np.zeros(0)
    fin = np.isfinite(x)
    x, y = x[fin], pts[fin, 2]
    if shift:
        if x.size < 2:
            raise InputError(f"sparse alignment with shift needs >= 2 points inside the image, got {x.size}")
        s, t, inl = _trimmed_lstsq(x, y)
        return s, t, {"n_points": int(x.size), "n_inliers": int(inl.sum())}
    pos = x > 0
    if not pos.any():
        raise InputError("sparse scale alignment: the prediction is <= 0 at every sparse point")
    return float(np.median(y[pos] / x[pos])), 0.0, {"n_points": int(x.size), "n_inliers": int(pos.sum())}


def align(pred, gt=None, *, method: str = "lstsq", valid=None, sparse=None, shape: tuple | None = None,
          sparse_shift: bool = True, sample: str = "bilinear", min_depth: float = MIN_DEPTH,
          max_depth: float | None = None) -> Alignment:
    """Map a prediction to metric depth.

    Parameters
    ----------
    pred : ndarray
        HxW prediction: relative depth (larger = farther) for "median", "lstsq" and "sparse";
        disparity-like (larger = nearer, ~ 1/depth up to scale and shift) for "lstsq-disp"; metric
        depth for "none".
    gt : ndarray, optional
        HxW ground-truth metres, same shape as ``pred``; needed by all but "none" and "sparse".
    method : str
        "none": use ``pred`` as metres. "median": ``s = median(gt) / median(pred)`` over valid
        pixels (median scaling, Eigen et al.; pred must have a positive median). "lstsq":
        least-squares scale and shift in depth, ``min sum (s pred + t - gt)^2`` over valid pixels
        (a constant prediction gets s = 0, t = mean(gt)). "lstsq-disp": least squares in inverse
        depth, ``min sum (s pred + t - 1/gt)^2``, depth = 1 / (s pred + t). "sparse": scale (and
        shift) from ``sparse`` points, see :func:`align_sparse`; uses no dense ground truth.
    valid : ndarray of bool, optional
        Pixels of ``gt`` to fit on; default: finite, > 0 and <= ``max_depth``.
    sparse : ndarray, optional
        (N, 3) ``row, col, depth_m`` for "sparse", coordinates in the ``shape`` frame.
    shape : (H0, W0), optional
        Frame of the sparse coordinates; default ``gt.shape`` if given, else ``pred.shape``.
    sparse_shift, sample :
        Passed to :func:`align_sparse` as ``shift`` and ``sample``.
    min_depth, max_depth : float
        The aligned depth is clipped to ``[min_depth, max_depth]`` metres (no upper clip when
        ``max_depth`` is None). For "lstsq-disp" the aligned inverse depth is clipped to
        ``[1 / max_depth, 1 / min_depth]`` first, where ``max_depth`` defaults to the largest valid
        ground-truth depth, so that non-positive disparities do not become infinite depth.

    Returns
    -------
    Alignment
    """
    if method not in ALIGNMENTS:
        raise InputError(f"unknown alignment {method!r}; choose from {', '.join(ALIGNMENTS)}")
    p = np.asarray(pred, dtype=np.float64)
    if p.ndim != 2:
        raise InputError(f"prediction must be an HxW map, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("prediction contains NaN or inf")
    info: dict = {}
    needs_gt = method in ("median", "lstsq", "lstsq-disp")
    if needs_gt:
        if gt is None:
            raise InputError(f"alignment {method!r} needs ground truth")
        g_full = np.asarray(gt, dtype=np.float64)
        if g_full.shape != p.shape:
            raise InputError(f"prediction shape {p.shape} != ground-truth shape {g_full.shape}")
        m = valid_mask(g_full, valid, max_depth)
        if not m.any():
            raise InputError("no valid ground-truth pixels to align on")
        x, y = p[m], g_full[m]
    hi = np.inf if max_depth is None else float(max_depth)
    if method == "none":
        s, t = 1.0, 0.0
        out = p
    elif method == "median":
        mp = float(np.median(x))
        if not mp > 0:
            raise InputError(f"median scaling needs a prediction with positive median, got {mp:.3g} "
                             "(use lstsq alignment for relative depth with an offset)")
        s, t = float(np.median(y)) / mp, 0.0
        out = s * p
    elif method == "lstsq":
        s, t = lstsq_fit(x, y)
        out = s * p + t
    elif method == "lstsq-disp":
        s, t = lstsq_fit(x, 1.0 / y)
        cap = hi if np.isfinite(hi) else float(y.max())
        out = 1.0 / np.clip(s * p + t, 1.0 / cap, 1.0 / min_depth)
        info["disparity_clip"] = [1.0 / cap, 1.0 / min_depth]
    else:
        if sparse is None:
            raise InputError("alignment 'sparse' needs sparse points (a sparse/<stem>.csv per image)")
        if shape is None:
            shape = p.shape if gt is None else np.asarray(gt).shape
        s, t, info = align_sparse(p, sparse, shape=shape, shift=sparse_shift, sample=sample)
        out = s * p + t
    out = np.clip(out, min_depth, hi).astype(np.float32)
    return Alignment(out, method, float(s), float(t), info)


# evaluate_depth's keyword ``align`` (the method name) shadows the function inside it.
_align = align


def valid_mask(gt: np.ndarray, valid=None, max_depth: float | None = None) -> np.ndarray:
    """The ground-truth pixels every score uses: finite, > 0, <= ``max_depth`` (when given) and in
    ``valid`` (when given) -> bool HxW."""
    m = np.isfinite(gt) & (gt > 0)
    if max_depth is not None:
        m &= gt <= max_depth
    if valid is not None:
        valid = np.asarray(valid, dtype=bool)
        if valid.shape != gt.shape:
            raise InputError(f"valid mask shape {valid.shape} != ground-truth shape {gt.shape}")
        m &= valid
    return m


#: a map resized to another frame may differ from it in aspect ratio by at most this factor
MAX_ASPECT_CHANGE = 1.5


def resize_to(pred: np.ndarray, shape: tuple) -> np.ndarray:
    """Bilinear resize of an HxW map to ``shape`` (pixel-centre aligned, like ``cv2.resize``).

    A map whose aspect ratio differs from ``shape``'s by more than :data:`MAX_ASPECT_CHANGE`
    (e.g. a transposed W x H map) is refused (:class:`InputError`): it is another frame's map,
    and stretching it would score or fit the wrong pixels without a word."""
    import cv2

    pred = np.asarray(pred, dtype=np.float32)
    if pred.shape == tuple(shape):
        return pred
    if pred.ndim == 2 and min(pred.shape) > 0 and min(shape) > 0:
        change = (pred.shape[0] / pred.shape[1]) / (shape[0] / shape[1])
        if max(change, 1.0 / change) > MAX_ASPECT_CHANGE:
            transposed = " (transposed?)" if tuple(pred.shape) == (shape[1], shape[0]) else ""
            raise InputError(f"a {pred.shape[0]}x{pred.shape[1]} map cannot be resized to a {shape[0]}x{shape[1]} "
                             f"frame{transposed}: the aspect ratios differ by {max(change, 1 / change):.2f}x "
                             "(rows x columns; is it the map of another image?)")
    return cv2.resize(pred, (int(shape[1]), int(shape[0])), interpolation=cv2.INTER_LINEAR)


def evaluate_depth(pred, gt, *, align: str = "lstsq", valid=None, max_depth: float | None = None,
                   min_depth: float = MIN_DEPTH, sparse=None, sparse_shift: bool = True,
                   sample: str = "bilinear", disparity: bool | None = None,
                   return_aligned: bool = False):
    """Align a prediction to ground truth and compute every metric of one image.

    Parameters
    ----------
    pred : ndarray
        HxW prediction, relative depth (larger = farther) unless ``align="none"`` (metric metres)
        or ``"lstsq-disp"`` (disparity-like). Another resolution than ``gt`` is resized bilinearly
        to ``gt``'s shape first (:func:`resize_to`: a map of another aspect ratio, e.g. a
        transposed one, is refused); sparse coordinates refer to ``gt``'s frame.
    gt : ndarray
        HxW ground-truth depth in metres; invalid pixels 0, NaN or inf.
    align : str
        One of :data:`ALIGNMENTS` (see :func:`align`).
    valid : ndarray of bool, optional
        Extra mask ANDed with "gt finite and > 0 (and <= max_depth)".
    max_depth, min_depth : float
        Ground truth beyond ``max_depth`` is not scored; the aligned prediction is clipped to
        ``[min_depth, max_depth]``.
    sparse, sparse_shift, sample :
        For ``align="sparse"`` (:func:`align_sparse`).
    disparity : bool, optional
        Whether ``pred`` is disparity-like, for orienting the correlations; default: True exactly
        for ``align="lstsq-disp"``.
    return_aligned : bool
        Also return the aligned float32 depth map (``gt``'s shape).

    Returns
    -------
    dict
        :data:`METRIC_NAMES` plus ``n_valid`` (scored pixels), ``scale``, ``shift`` and ``align``.
        The error metrics compare the aligned, clipped prediction with ``gt`` on the valid pixels;
        ``pearson`` and ``spearman`` compare the prediction **before alignment** (negated when it
        is disparity-like) with ``gt``, so they measure the ordering the method itself produced:
        an inverted prior scores below 0 and a constant one scores 0.0.
    """
    g = np.asarray(gt, dtype=np.float64)
    if g.ndim != 2:
        raise InputError(f"ground truth must be an HxW map, got shape {g.shape}")
    p = np.asarray(pred)
    if p.ndim != 2:
        raise InputError(f"prediction must be an HxW map, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("prediction contains NaN or inf")
    p = resize_to(p, g.shape).astype(np.float64)
    m = valid_mask(g, valid, max_depth)
    if not m.any():
        raise InputError("ground truth has no valid pixels (all 0, NaN, inf or beyond max_depth)")
    al = _align(p, g, method=align, valid=m, sparse=sparse, shape=g.shape, sparse_shift=sparse_shift,
                sample=sample, min_depth=min_depth, max_depth=max_depth)
    if disparity is None:
        disparity = align == "lstsq-disp"
    order = -p[m] if disparity else p[m]
    out = compute_metrics(al.depth[m], g[m], order=order)
    out.update(n_valid=int(m.sum()), scale=al.scale, shift=al.shift, align=align)
    if return_aligned:
        return out, al.depth
    return out


# ------------------------------------------------------------------------ temporal consistency
#: Occlusion test of the pose correspondence: a pixel of frame k counts only where frame k+1's
#: ground truth at the landing point agrees with the depth the point should have there within
#: this relative tolerance (rejects occluded points, depth edges mixed by bilinear sampling, and
#: moving objects, whose true depth does not follow the camera motion).
FLICKER_OCCLUSION = 0.03
#: Forward-backward consistency of optical flow (pixels): ``|f(p) + b(p + f(p))| <= this +
#: 5 % of |f|`` (the usual form of the check; occluded and moving pixels fail it).
FLOW_FB_PIXELS = 1.0


def _remap(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Bilinear sample of an HxW map at (column, row) = (map_x, map_y), border clamped, float64
    (a Numba kernel; SciPy's ``map_coordinates`` of the clamped coordinates is its reference, and
    was ~17 ms per 480x640 map, most of a video's temporal step)."""
    from ._kernels import bilinear_clamped

    img = np.ascontiguousarray(image, dtype=np.float64)
    mx = np.ascontiguousarray(map_x, dtype=np.float64)
    my = np.ascontiguousarray(map_y, dtype=np.float64)
    if mx.shape != my.shape:
        raise ValueError(f"map_x {mx.shape} and map_y {my.shape} differ")
    return bilinear_clamped(img, mx, my)


def pose_correspondence(gt_k, gt_next, K, pose_k, pose_next, *, occlusion: float = FLICKER_OCCLUSION):
    """Where each pixel of frame k lands in frame k+1, from frame k's ground-truth depth and the poses.

    A pixel p = (u, v) (u = column, v = row) with ground-truth z-depth z_k is back-projected,
    ``P_k = z_k K^-1 (u, v, 1)``, moved into frame k+1's camera, ``P' = T_{k+1}^-1 T_k P_k``
    (poses camera-to-world, OpenCV camera axes, as in ``poses.txt``), and projected, ``p' = K P' /
    z'``. Valid: z_k > 0 and finite, z' > 0, p' inside the image, and frame k+1's ground truth at p'
    (bilinear) within ``occlusion`` (relative) of z'.

    Parameters
    ----------
    gt_k, gt_next : ndarray
        HxW ground-truth z-depth (m) of frames k and k+1; 0 / NaN / inf = unknown.
    K : ndarray
        3x3 pinhole intrinsics (pixels, pixel centres at integers).
    pose_k, pose_next : ndarray
        4x4 camera-to-world poses.

    Returns
    -------
    map_x, map_y : ndarray
        float64 HxW landing column / row in frame k+1.
    ratio : ndarray
        float64 HxW ``z_k / z'``: how the true depth of the point changes from frame k to k+1
        (the camera moved); multiplying frame k+1's depth at p' by it gives frame k's depth.
    valid : ndarray of bool
    """
    g = np.asarray(gt_k, dtype=np.float64)
    g1 = np.asarray(gt_next, dtype=np.float64)
    if g.ndim != 2 or g.shape != g1.shape:
        raise InputError(f"ground-truth depths must be two HxW maps of one shape, got {g.shape} and {g1.shape}")
    K = np.asarray(K, dtype=np.float64)
    h, w = g.shape
    ok = np.isfinite(g) & (g > 0)
    z = np.where(ok, g, 0.0)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    T = np.linalg.inv(np.asarray(pose_next, dtype=np.float64)) @ np.asarray(pose_k, dtype=np.float64)
    q = pts @ T[:3, :3].T + T[:3, 3]
    zq = q[..., 2]
    front = zq > MIN_DEPTH
    zs = np.where(front, zq, 1.0)
    map_x = K[0, 0] * q[..., 0] / zs + K[0, 2]
    map_y = K[1, 1] * q[..., 1] / zs + K[1, 2]
    inside = (map_x >= 0) & (map_x <= w - 1) & (map_y >= 0) & (map_y <= h - 1)
    g1s = _remap(np.where(np.isfinite(g1) & (g1 > 0), g1, 0.0), map_x, map_y)
    valid = ok & front & inside & (np.abs(g1s - zs) <= occlusion * zs)
    ratio = np.where(valid, z / zs, 1.0)
    return map_x, map_y, ratio, valid


def _gray8(rgb) -> np.ndarray:
    """HxWx3 / HxW, uint8 (0-255) or float ([0, 1]) -> uint8 gray (mean of R, G, B) for DIS flow."""
    a = np.asarray(rgb)
    if a.dtype == np.uint8 and a.ndim == 2:
        return a
    scale = 1.0 if a.dtype == np.uint8 else 255.0
    a = a.astype(np.float32)
    if a.ndim == 3:
        a = a[..., :3].mean(-1)
    return np.clip(a * scale + 0.5, 0, 255).astype(np.uint8)


#: :func:`dis_flow` presets: ``medium`` (OpenCV's medium preset: patches searched down to half
#: resolution, every 3rd pixel), ``full`` (the same down to full resolution, every 2nd pixel; ~3x
#: the time). On the 9 tuning sequences of ``bench/bench_video_geometry.py`` (seeds 600-602 and
#: 613-615 lateral, 610-612 forward) ``full`` made the farthest quartile of the two-view depth less
#: biased towards the camera on 8 of 9 (mean log error -0.123 -> -0.100)
DIS_PRESETS = ("medium", "full")


def dis_flow(rgb_a, rgb_b, *, preset: str = "medium") -> np.ndarray:
    """OpenCV DIS optical flow from image a to image b: float32 HxWx2 (dx, dy) in pixels, so
    pixel (u, v) of a is at (u + dx, v + dy) in b. Images: HxWx3 RGB or HxW, float in [0, 1] or
    uint8. ``preset``: :data:`DIS_PRESETS`."""
    import cv2

    if preset not in DIS_PRESETS:
        raise ValueError(f"DIS preset must be one of {DIS_PRESETS}, got {preset!r}")
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    if preset == "full":
        dis.setFinestScale(0)
        dis.setPatchStride(2)
    return dis.calc(_gray8(rgb_a), _gray8(rgb_b), None)


def flow_correspondence(rgb_k, rgb_next, *, fb_pixels: float = FLOW_FB_PIXELS, flows=None,
                        preset: str = "medium"):
    """Where each pixel of frame k lands in frame k+1, from optical flow (no poses).

    Forward flow f (k -> k+1) and backward flow b (k+1 -> k) by :func:`dis_flow` (its ``preset``;
    or given as ``flows=(f, b)``); a pixel is valid when it lands inside the image and is forward-backward
    consistent, ``|f(p) + b(p + f(p))| <= fb_pixels + 0.05 |f(p)|`` -- the "static" pixels: an
    occluded or independently moving pixel usually fails the check. Returns (map_x, map_y, valid).
    """
    from ._kernels import flow_consistency

    f, b = flows if flows is not None else (dis_flow(rgb_k, rgb_next, preset=preset),
                                            dis_flow(rgb_next, rgb_k, preset=preset))
    f = np.ascontiguousarray(f, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    if f.ndim != 3 or f.shape[2] != 2 or b.shape != f.shape:
        raise ValueError(f"flows must both be HxWx2, got {f.shape} and {b.shape}")
    return flow_consistency(f, b, float(fb_pixels))


def pair_flicker(depth_k, depth_next, map_x, map_y, valid, *, ratio=None, floor: float | None = None) -> float:
    """Relative difference between frame k's depth and frame k+1's depth warped into frame k.

    ``flicker = mean_p |D~_{k+1}(p) - D_k(p)| / D_k(p)`` over valid pixels with D_k > 0, where
    ``D~_{k+1}(p) = D_{k+1}(map(p)) * ratio(p)``: frame k+1's depth sampled bilinearly where p
    lands (:func:`pose_correspondence` or :func:`flow_correspondence`), times the true depth change
    ``ratio = z_k / z_{k+1}`` when known (poses), so that a depth map that follows the camera
    motion exactly scores 0. A per-frame scale error s_k gives exactly ``|s_{k+1}/s_k - 1|``.
    Depths in any consistent unit (metres after alignment). NaN when no pixel is valid.
    ``floor``: pixels at or below it in either map (an alignment's clip to its minimum depth) are
    left out: divided by a clipped depth of a millimetre, a few of them would be the whole score.
    """
    d = np.asarray(depth_k, dtype=np.float64)
    raw = _remap(depth_next, map_x, map_y)
    wn = raw * ratio if ratio is not None else raw
    m = np.asarray(valid, bool) & np.isfinite(d) & (d > 0) & np.isfinite(wn)
    if floor is not None:
        m &= (d > floor) & (raw > floor)
    if not m.any():
        return float("nan")
    return float(np.mean(np.abs(wn[m] - d[m]) / d[m]))


def sequence_flicker(depths, gts=None, *, poses=None, K=None, rgbs=None, kind: str = "relative",
                     max_depth: float | None = None, min_depth: float = MIN_DEPTH, disparity: bool = False) -> dict:
    """Flicker of a depth sequence: :func:`pair_flicker` of every consecutive pair, and its mean.

    Parameters
    ----------
    depths : sequence of ndarray
        HxW depth per frame, in frame order (relative: larger = farther, any scale; or metres).
    gts : sequence of ndarray, optional
        Ground-truth z-depth (m) per frame. With ground truth, a **relative** sequence is first
        brought to metres by **one** least-squares scale and shift for the whole sequence (fitted on
        the pooled valid pixels of all frames, gt <= ``max_depth``), clipped to ``[min_depth,
        max_depth]``; a per-frame fit would hide the very scale flicker measured, and a constant map
        then scores the true depth change between frames, not 0; pixels the fit clips to
        ``min_depth`` are not scored (:func:`pair_flicker`'s ``floor``). Metric sequences are used as they
        are. Without ground truth the depths are used as they are (flicker is scale-invariant, not
        shift-invariant).
    poses, K : optional
        (N, 4, 4) camera-to-world poses and 3x3 intrinsics: correspondence from the ground truth and
        poses (:func:`pose_correspondence`, needs ``gts``), including the true depth change.
        Otherwise ``rgbs`` (N frames) give the correspondence by optical flow on forward-backward
        consistent pixels (:func:`flow_correspondence`); the true depth change between frames is then
        unknown and counts as flicker. With ground truth, either way only pixels whose ground truth
        is valid and <= ``max_depth`` in frame k are scored.
    kind : {"relative", "metric"}
    disparity : bool
        For a relative sequence with ground truth: the depths are disparity-like (larger = nearer)
        and the one fit is in inverse depth, as :func:`align`'s "lstsq-disp": ``depth = 1 / (s d +
        t)``, the inverse depth clipped to ``[1 / max_depth, 1 / min_depth]`` (``max_depth``
        defaulting to the deepest valid ground truth); ``scale`` and ``shift`` are then in 1/m.

    Returns
    -------
    dict
        ``flicker`` (mean over pairs, NaN pairs skipped), ``per_pair`` (list, N - 1), ``n_pairs``,
        ``correspondence`` ("pose" or "flow"), ``scale``/``shift`` of the sequence alignment.
    """
    ds = [np.asarray(d, dtype=np.float64) for d in depths]
    if len(ds) < 2:
        raise InputError(f"flicker needs at least 2 frames, got {len(ds)}")
    if kind not in ("relative", "metric"):
        raise ValueError(f"kind must be 'relative' or 'metric', got {kind!r}")
    scale, shift = 1.0, 0.0
    floor = None
    if gts is not None:
        gs = [np.asarray(g, dtype=np.float64) for g in gts]
        if len(gs) != len(ds) or any(g.shape != d.shape for g, d in zip(gs, ds)):
            raise InputError("flicker: one ground-truth map of the prediction's shape per frame is needed")
        if kind == "relative":
            ms = [valid_mask(g, None, max_depth) for g in gs]
            x = np.concatenate([d[m] for d, m in zip(ds, ms)])
            y = np.concatenate([g[m] for g, m in zip(gs, ms)])
            if x.size < 2:
                raise InputError("flicker: no valid ground-truth pixel to align the sequence to")
            if disparity:  # as align "lstsq-disp": one fit in inverse depth, depth = 1 / (s d + t)
                scale, shift = lstsq_fit(x, 1.0 / y)
                cap = max_depth if max_depth is not None else float(y.max())
                ds = [1.0 / np.clip(scale * d + shift, 1.0 / cap, 1.0 / min_depth) for d in ds]
            else:
                scale, shift = lstsq_fit(x, y)
                hi = max_depth if max_depth is not None else np.inf
                ds = [np.clip(scale * d + shift, min_depth, hi) for d in ds]
            floor = min_depth  # pixels the fit put at or below min_depth are clipped, not depth
    if poses is not None:
        if gts is None or K is None:
            raise InputError("flicker with poses needs the ground-truth depth and the intrinsics K")
        if len(poses) != len(ds):
            raise InputError(f"flicker: {len(poses)} poses for {len(ds)} frames")
        mode = "pose"
    elif rgbs is not None:
        if len(rgbs) != len(ds):
            raise InputError(f"flicker: {len(rgbs)} images for {len(ds)} frames")
        mode = "flow"
    else:
        raise InputError("flicker needs poses (with ground truth and K) or the frames' images (optical flow)")
    per = []
    for k in range(len(ds) - 1):
        if mode == "pose":
            mx, my, ratio, valid = pose_correspondence(gs[k], gs[k + 1], K, poses[k], poses[k + 1])
            if max_depth is not None:
                valid &= gs[k] <= max_depth
        else:
            mx, my, valid = flow_correspondence(rgbs[k], rgbs[k + 1])
            ratio = None
            if gts is not None:   # the pixels the alignment was fitted on: valid, <= max_depth
                valid &= valid_mask(gs[k], None, max_depth)
        per.append(pair_flicker(ds[k], ds[k + 1], mx, my, valid, ratio=ratio, floor=floor))
    arr = np.array(per, dtype=np.float64)
    mean = float(np.nanmean(arr)) if np.isfinite(arr).any() else float("nan")
    return {"flicker": mean, "per_pair": [float(v) for v in arr], "n_pairs": int(np.isfinite(arr).sum()),
            "correspondence": mode, "scale": float(scale), "shift": float(shift)}
