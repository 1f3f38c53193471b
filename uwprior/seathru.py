"""Colour restoration from an image and its range map, in the style of Sea-thru.

Model: the revised underwater image formation model (Akkaynak & Treibitz, "A Revised Underwater
Image Formation Model", CVPR 2018, Eq. 3; Sea-thru, Akkaynak & Treibitz, CVPR 2019, Eq. 2)::

    I_c = J_c exp(-beta^D_c(z) z) + B^inf_c (1 - exp(-beta^B_c z))

with ``z`` the range along the line of sight and every image **linear light** in [0, 1]. An
sRGB-encoded photograph is decoded to linear light first (IEC 61966-2-1) and the result encoded
again; :func:`seathru` does both when ``encoding="srgb"``.

Steps (Sea-thru Sec. 4):

1. Backscatter (Sec. 4.2): the range is cut into ``bins`` equal bins; in each bin the darkest
   ``percentile`` % of pixels (by R + G + B; optionally of a box-averaged image against noise,
   ``dark_smooth``) are taken as J ~ 0 and ``B_c(z) = B^inf_c (1 - exp(-beta^B_c z)) + J'_c exp(-beta'_c z)``
   is fitted to them per channel by bounded non-linear least squares (``scipy.optimize.least_squares``;
   the second term is Sea-thru's residual direct signal of the "dark" pixels, Eq. 10). Two changes
   to Sea-thru's fit, both to the loss and the coupling, not the model: (a) each residual is divided
   by the size of the direct signal at its range (the bin's median minus its dark value), because
   J = D exp(beta^D z) needs B accurate *relative to D*, and D at far range is ~1e-4 where an
   unweighted fit, set by the near bins, errs by ~1e-4; (b) once beta^D is known (step 3) the fit is
   repeated with the residual tied to it, ``J'_c exp(-beta^D_c(z) z)`` (the residual *is* direct
   signal; a free, slowly decaying J' term can stand in for part of B at far range), and steps 2-3
   are repeated once with that backscatter.
2. Illuminant (Sec. 4.3): the direct signal ``D = I - B`` is averaged locally over pixels of similar
   range (the local space average colour, LSAC, of Ebner as Sea-thru uses it: a = p D + (1 - p)
   mean of the neighbours within ``eps`` in range), computed at <= ``grid`` pixels per side by one
   sparse linear solve of that fixed point (conjugate gradients). Each average is paired with the
   range it was taken over -- the same average applied to the range map -- rather than the pixel's
   own range (they differ near the image's edges and wherever the neighbours lie on one side;
   pairing with the pixel's range flattened beta^D by ~2 %). The medians in :data:`ATT_BINS` range
   bins are what the attenuation is fitted to; a bin is left out where its direct signal is below
   twice the backscatter's uncertainty at that range (the dark points' rms about the fit in the
   nearest dark-point bin, :meth:`Backscatter.uncertainty`; one global rms, set by the near bins,
   would drop every far bin of the red channel).
3. Attenuation (Sec. 4.4): the illuminant ``E_c = k_c exp(-beta^D_c(z) z)``. The **fallback**
   (``attenuation="constant"``, and used automatically when the refined fit fails or the range span
   is too small for it) is one constant ``beta^D_c`` per channel and the level ``log k_c`` from the
   least-squares line ``log a_c = log k_c - beta^D_c z``. The refined model (default) is Sea-thru's
   ``beta^D_c(z) = a e^{bz} + c e^{dz}`` (Eq. 12), fitted with ``k_c`` held at that level so that the
   range it implies, ``z_hat = (log k_c - log a_c) / beta^D_c(z)``, matches the given range (Eq. 13;
   the range error is weighted by beta(z) / beta_const, see :func:`_refined_residual`). Sea-thru
   fixes ``E = f a`` with f = 2 instead; taking ``k_c`` from the data keeps a scene that is not grey
   on average from biasing ``beta^D``. Both assume the scene's average colour does not change with
   range; a scene that is brighter near than far makes beta^D too large.
4. Restoration (Eq. 11): ``J_c = D_c exp(beta^D_c(z) z)``, the gain per pixel capped at
   ``gain_cap``; then an optional white balance (grey world, or first-order grey edge of van de
   Weijer, Gevers & Gijsenij, TIP 2007) and clipping to [0, 1]; how many pixels were clipped or capped
   is reported. Optionally (``denoise``, off by default; not part of Sea-thru) the amplified noise
   is damped by a gain-weighted guided filter.

Depth, scale and offset. Only ``beta z`` enters the model, so the **scale of the depth map is
absorbed** by the fitted coefficients: depth x 0.2 restores the same image, with every beta x 5.
Internally the range is divided by its median, so this holds to rounding. An **offset is not
absorbed**: a map that is 3 m too far makes the far water look too clear and over-amplifies every
channel. Metric depth is used as it is (``depth_kind="metric"``) and checked: the backscatter is
refitted with a free range offset z0, ``B^inf (1 - exp(-beta^B (z + z0)))``, and a clear z0 is
reported as a warning (it is detectable when the map is too far; a map that is too near can be partly
explained by the ``J'`` term, so that direction is caught less reliably). A relative map
(``depth_kind="relative"``, larger = farther, arbitrary scale) gets that offset fitted and removed.
Coefficients are per metre for metric depth, per depth unit for relative depth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import ndimage, optimize, sparse
from scipy.sparse import linalg as sparse_linalg

from .errors import InputError
from .io import as_float_rgb, check_depth, is_constant
from .colour import linear_to_srgb, srgb_to_linear
from .water import JERLOV_TYPES, jerlov

WHITE_BALANCE = ("grey-world", "grey-edge", "none")
ATTENUATION = ("refined", "constant")
DEPTH_KINDS = ("metric", "relative")
ENCODINGS = ("srgb", "linear")

#: Sea-thru Sec. 4.2: 10 range bins, the darkest 1 % of each.
DEFAULT_BINS = 10
DEFAULT_PERCENTILE = 1.0
#: a bin with fewer valid pixels than this holds no usable dark pixels and is skipped
MIN_BIN_PIXELS = 50
#: at least this many bins must give dark pixels, or the backscatter curve is not determined
MIN_BINS = 3
#: dark points given to the fit at most (evenly thinned in range order; keeps the fit fast)
MAX_DARK_POINTS = 1000
#: floor of the direct-signal level that weights the backscatter fit, as a fraction of its largest value
LEVEL_FLOOR = 1e-3
#: gain exp(beta^D z) allowed per pixel; 30x keeps 8-bit noise (1/255) below ~0.12 after restoring
DEFAULT_GAIN_CAP = 30.0
#: LSAC grid side (pixels) and its parameters in grid pixels / median-range units: p = 0.02 gives a
#: screened-Poisson average over ~ sqrt((1-p)/(4p)) = 3.5 grid pixels (~1/36 of the image side; wider
#: averages mix ranges and bias beta^D low at far range);
#: neighbours differing by more than 10 % of the median range are not averaged (Sea-thru's epsilon)
LSAC_GRID = 128
LSAC_P = 0.02
LSAC_EPS = 0.1
#: range bins for the medians of the LSAC that the attenuation is fitted to
ATT_BINS = 16
#: a bin's direct signal must exceed this many times the backscatter's uncertainty at its range
#: (the rms of the dark points about the fitted curve in the nearest dark-point bin), and at least
#: ATT_FLOOR_MIN; a single global rms would be set by the near bins and drop every far red bin
ATT_FLOOR_RMS = 2.0
ATT_FLOOR_MIN = 1e-6
#: range bins of the backscatter's uncertainty profile
UNCERTAINTY_BINS = 10
#: below this relative range span ((p95 - p5) / median) the map is "near flat": warned, constant fit
FLAT_SPAN = 0.15
#: an offset |z0| larger than this fraction of the median range (and the fit clearly better with it)
#: is reported for metric depth
OFFSET_WARN = 0.1
#: guided filter of the direct signal against amplified noise (radius px, eps): the best of
#: r = 4, 8 and eps = 1e-4, 1e-3 on development renders (bench/bench_restore.py's generator, seeds 100-150)
DENOISE_RADIUS = 4
DENOISE_EPS = 1e-4
#: bounds of the fits in median-range units (z / median z); generous: beta^B up to 50 / median range
_BETA_MAX = 50.0


# ------------------------------------------------------------------------------ encodings
def linearize(image: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Decode an image to linear light: sRGB (IEC 61966-2-1) or already linear."""
    if encoding not in ENCODINGS:
        raise InputError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    image = as_float_rgb(image)
    return srgb_to_linear(image) if encoding == "srgb" else image


def encode(image: np.ndarray, encoding: str = "srgb") -> np.ndarray:
    """Encode linear light for output: sRGB or linear (clipped to [0, 1])."""
    if encoding not in ENCODINGS:
        raise InputError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    x = np.clip(np.asarray(image, np.float32), 0.0, 1.0)
    return linear_to_srgb(x) if encoding == "srgb" else x


# ---------------------------------------------------------------------------- the results
@dataclass
class Backscatter:
    """Fitted backscatter per channel (R, G, B), ranges in the fit's depth units.

    ``B(z) = B_inf (1 - exp(-beta_b (z + z0)))``; ``J_res exp(-beta_res z)`` is the residual direct
    signal of the dark pixels (fitted, not part of the backscatter). ``z0`` is 0 unless an offset
    was fitted. ``rms`` is the residual of the fit over the dark points; ``rel_rms`` the residual
    relative to the direct signal's level (the weighted one, see :func:`fit_backscatter`).
    """

    B_inf: np.ndarray
    beta_b: np.ndarray
    J_res: np.ndarray
    beta_res: np.ndarray
    z0: float = 0.0
    rms: float = 0.0
    rel_rms: float = 0.0
    n_points: int = 0
    n_bins: int = 0
    #: rms of the dark points about the curve per range bin: centres (M,) and rms (M, 3)
    rms_z: np.ndarray | None = None
    rms_by_z: np.ndarray | None = None

    def uncertainty(self, z) -> np.ndarray:
        """The fit's rms residual (3,) in the dark-point range bin nearest to ``z`` (``rms`` if
        no profile)."""
        if self.rms_z is None or not len(self.rms_z):
            return np.full(3, self.rms)
        return self.rms_by_z[int(np.argmin(np.abs(self.rms_z - float(z))))]

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Backscatter map, float32 ``z.shape + (3,)``."""
        zz = np.maximum(np.asarray(z, np.float32) + np.float32(self.z0), 0)[..., None]
        return (self.B_inf * (1 - np.exp(-zz * self.beta_b))).astype(np.float32)


@dataclass
class Attenuation:
    """beta^D_c(z) = a e^{bz} + c e^{dz} per channel (rows R, G, B; columns a, b, c, d) and the
    illuminant level k_c; ``model`` is "refined" or "constant" (b = c = d = 0)."""

    params: np.ndarray
    log_k: np.ndarray
    model: str
    note: str = ""

    def beta(self, z: np.ndarray) -> np.ndarray:
        """beta^D(z), float32 ``z.shape + (3,)`` (per depth unit)."""
        z = np.asarray(z, np.float32)[..., None]
        a, b, c, d = (self.params[:, i].astype(np.float32) for i in range(4))
        return (a * np.exp(b * z) + c * np.exp(d * z)).astype(np.float32)


@dataclass
class Coefficients:
    """Everything fitted, in **median-range units** (z / ``scale``) so the fit is scale-free.

    ``scale`` is the depth that was divided out (metres for metric depth); ``offset`` the range
    offset added to the given depth before dividing (0 for metric depth used as is).
    """

    backscatter: Backscatter
    attenuation: Attenuation
    scale: float
    offset: float
    depth_kind: str
    warnings: list = field(default_factory=list)

    def normalise(self, depth: np.ndarray) -> np.ndarray:
        return ((np.asarray(depth, np.float32) + np.float32(self.offset)) / np.float32(self.scale)).astype(np.float32)

    def to_dict(self, depth_range=None) -> dict:
        """JSON-ready coefficients, per metre (metric) or per given depth unit (relative)."""
        s = self.scale
        bs, at = self.backscatter, self.attenuation
        unit = "1/m" if self.depth_kind == "metric" else "1/(depth unit)"
        out = {"depth_kind": self.depth_kind, "coefficient_unit": unit,
               "depth_offset_added": round(float(self.offset), 6),
               "B_inf": _r(bs.B_inf), "beta_B": _r(bs.beta_b / s),
               "dark_residual_J": _r(bs.J_res), "dark_residual_beta": _r(bs.beta_res / s),
               "backscatter_rms": round(float(bs.rms), 6),
               "backscatter_rms_relative_to_direct": round(float(bs.rel_rms), 6), "backscatter_points": bs.n_points,
               "backscatter_bins": bs.n_bins, "attenuation_model": at.model,
               "beta_D_params_abcd": [_r([p[0] / s, p[1] / s, p[2] / s, p[3] / s]) for p in at.params],
               "beta_D_params_note": "beta_D(z) = a exp(b z) + c exp(d z), z in the given depth units "
                                     "plus depth_offset_added"}
        if at.note:
            out["attenuation_note"] = at.note
        if depth_range is not None:
            lo, med, hi = (float(v) for v in depth_range)
            zs = np.array([lo, med, hi], np.float32)
            out["beta_D_at_depth"] = {f"{v:.3g}": _r(at.beta(self.normalise(np.array(v)))[()] / s) for v in zs}
            out["beta_D_at_depth_note"] = (f"keys: the given depth's 5th percentile, median and 95th percentile "
                                           f"({'m' if self.depth_kind == 'metric' else 'depth units'}, before "
                                           "depth_offset_added); values: beta_D (R, G, B) there, "
                                           f"{unit}")
        return out


def _r(v) -> list:
    return [round(float(x), 6) for x in np.asarray(v).reshape(-1)]


@dataclass
class Restoration:
    """Result of :func:`restore`: linear-light maps (float32) and the checks.

    ``J`` is the restored scene radiance before white balance and clipping (may exceed 1);
    ``output`` after white balance, clipped to [0, 1]; ``backscatter`` B(z) HxWx3; ``illuminant``
    the fitted k_c exp(-beta^D_c(z) z) HxWx3; ``gain`` exp(beta^D z) after the cap.
    """

    J: np.ndarray
    output: np.ndarray
    backscatter: np.ndarray
    illuminant: np.ndarray
    gain: np.ndarray
    coefficients: Coefficients
    stats: dict


# ------------------------------------------------------------------------------- checking
def _prepare(image, depth, valid):
    image = as_float_rgb(image)
    depth = check_depth(depth)
    if depth.shape != image.shape[:2]:
        raise InputError(f"depth {depth.shape} and image {image.shape[:2]} differ in size")
    v = depth > 0 if valid is None else (np.asarray(valid, bool) & (depth > 0))
    if v.shape != depth.shape:
        raise InputError(f"valid mask {v.shape} and depth {depth.shape} differ in size")
    if v.mean() < 0.05:
        raise InputError(f"depth has {100 * v.mean():.1f} % valid (> 0) pixels; need at least 5 %")
    if is_constant(image):
        raise InputError("image is constant (all black or saturated): nothing to restore")
    return image, depth, v


def range_from_z(z: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Range along each pixel's ray from z-depth (distance along the optical axis).

    The revised model's attenuation and backscatter grow with the distance light travels, the
    range ``r`` along the line of sight (Akkaynak & Treibitz 2018, Eq. 3; Sea-thru, Eq. 2); depth maps (``uwdepth
    predict``, ``uwdepth simulate``, FLSea) hold z-depth. ``r = z * |(x, y, 1)|`` with ``x = (j -
    cx) / fx``, ``y = (i - cy) / fy`` (pinhole intrinsics in pixels of this map; pixel (row i, col
    j) centred at (u, v) = (j, i)); at a 60 degree horizontal field of view the corners of a 4:3
    frame are 1.2x farther along their rays than their z-depth. Invalid pixels (<= 0) stay as
    they are. Float32 HxW.
    """
    z = np.asarray(z, np.float32)
    h, w = z.shape
    x = (np.arange(w, dtype=np.float64) - cx) / fx
    y = (np.arange(h, dtype=np.float64) - cy) / fy
    per_z = np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2).astype(np.float32)
    return np.where(z > 0, z * per_z, z).astype(np.float32)


def depth_span(depth: np.ndarray, valid: np.ndarray) -> float:
    """Relative range span (p95 - p5) / median of the valid depth (0 = flat)."""
    p5, med, p95 = np.percentile(depth[valid], [5, 50, 95])
    return float((p95 - p5) / med) if med > 0 else 0.0


# ----------------------------------------------------------------------------- backscatter
def dark_points(image: np.ndarray, z: np.ndarray, valid: np.ndarray, *, bins: int = DEFAULT_BINS,
                percentile: float = DEFAULT_PERCENTILE, smooth: int = 1):
    """The darkest ``percentile`` % of the valid pixels of each of ``bins`` equal range bins.

    Darkness is R + G + B, of a ``smooth`` x ``smooth`` box-averaged image when ``smooth`` > 1
    (the averaged values are returned too: against sensor noise, so that the minimum does not
    select negative noise; but averaging mixes small shadows with their lit surround, so it is off
    by default). Bins with fewer than :data:`MIN_BIN_PIXELS` pixels are skipped.

    Returns (z (N,), rgb (N, 3), number of bins used, level (N, 3)): ``level`` is, for each dark
    point, its bin's median image value minus the bin's median dark value per channel -- the size
    of the direct signal at that range, which is what a backscatter error is relative to
    (:func:`fit_backscatter` weights by it) -- or the spread (sd) of the bin's dark values if that
    is larger (noise).
    """
    if smooth > 1:
        image = cv2.blur(image, (smooth, smooth), borderType=cv2.BORDER_REFLECT)
    key = image.sum(axis=2)
    zv = z[valid]
    kv = key[valid]
    rv = image[valid]
    lo, hi = float(zv.min()), float(zv.max())
    edges = np.linspace(lo, hi, bins + 1)
    which = np.clip(np.searchsorted(edges, zv, side="right") - 1, 0, bins - 1)
    order = np.argsort(which.astype(np.int16), kind="stable")  # pixels grouped by bin, once (radix sort)
    starts = np.searchsorted(which[order], np.arange(bins + 1))
    zs, rs, ls, used = [], [], [], 0
    for b in range(bins):
        idx = order[starts[b]:starts[b + 1]]
        if idx.size < MIN_BIN_PIXELS:
            continue
        k = max(1, int(round(idx.size * percentile / 100.0)))
        pick = idx[np.argpartition(kv[idx], k - 1)[:k]]
        zs.append(zv[pick])
        rs.append(rv[pick])
        # the direct signal's size at this range (the bin's median, from <= 4000 of its pixels),
        # but no smaller than the dark values' own spread (sensor noise: the darkest pixels of a
        # noisy bin are partly its negative noise)
        sub = rv[idx[:: max(1, idx.size // 4000)]]
        level = np.maximum(np.median(sub, axis=0) - np.median(rv[pick], axis=0), rv[pick].std(axis=0))
        ls.append(np.repeat(level[None], k, axis=0))
        used += 1
    if used < MIN_BINS:
        raise InputError(f"only {used} of {bins} range bins hold enough pixels for dark points "
                         f"(need {MIN_BINS}); the depth map covers too few distinct ranges")
    return (np.concatenate(zs), np.concatenate(rs).astype(np.float64), used,
            np.concatenate(ls).astype(np.float64))


def _bs_model(p, z, with_offset, decay=None):
    B_inf, beta_b, J_res = p[:3]
    z0 = p[4] if with_offset else 0.0
    er = np.exp(-p[3] * z) if decay is None else decay
    return B_inf * (1 - np.exp(-beta_b * np.maximum(z + z0, 0))) + J_res * er


def _bs_residual(p, z, y, with_offset, wgt, decay=None):
    if decay is not None:  # p = (B_inf, beta_b, J_res); the residual decays with the given beta^D
        p = np.r_[p, 0.0]
    return (_bs_model(p, z, with_offset, decay) - y) * wgt


def _bs_jacobian(p, z, y, with_offset, wgt, decay=None):
    B_inf, beta_b, J_res = p[:3]
    z0 = p[4] if with_offset else 0.0
    zz = np.maximum(z + z0, 0)
    eb = np.exp(-beta_b * zz)
    if decay is not None:
        return np.stack([1 - eb, B_inf * zz * eb, decay], axis=1) * wgt[:, None]
    er = np.exp(-p[3] * z)
    cols = [1 - eb, B_inf * zz * eb, er, -J_res * z * er]
    if with_offset:
        cols.append(B_inf * beta_b * eb * (z + z0 > 0))
    return np.stack(cols, axis=1) * wgt[:, None]


def _fit_channel(z, y, wgt, *, with_offset, z0_bounds, starts=(0.5, 3.0), decay=None, init=None):
    """Bounded least squares of one channel from each beta_B start (or from ``init``, a full
    parameter vector); the best."""
    best = None
    lo = [0.0, 0.0, 0.0, 0.0]
    hi = [1.0, _BETA_MAX, 1.0, _BETA_MAX]
    if with_offset:
        lo.append(z0_bounds[0])
        hi.append(z0_bounds[1])
    if decay is not None:
        lo, hi = lo[:3], hi[:3]
    for bb in (starts if init is None else (None,)):
        if init is None:
            x0 = [min(max(float(y.max()) * 1.2, 1e-3), 1.0), bb, min(max(float(y.min()), 1e-4), 1.0), 1.0]
            if with_offset:
                x0.append(0.0)
        else:
            x0 = list(init)
        x0 = np.clip(x0[:len(lo)], np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        res = optimize.least_squares(_bs_residual, x0, jac=_bs_jacobian, bounds=(lo, hi),
                                     args=(z, y, with_offset, wgt, decay), method="trf", x_scale="jac",
                                     max_nfev=100)
        if best is None or res.cost < best.cost:
            best = res
    return best


def _weights(level, n):
    """Per-point weights 1 / level (floored at LEVEL_FLOOR x the channel's largest level), mean 1."""
    if level is None:
        return np.ones((n, 3))
    level = np.asarray(level, np.float64)
    floor = np.maximum(LEVEL_FLOOR * level.max(axis=0), 1e-6)
    w = 1.0 / np.maximum(level, floor)
    return w / w.mean(axis=0)


def fit_backscatter(z: np.ndarray, rgb: np.ndarray, *, level=None, attenuation=None,
                    fit_offset: bool = False, z0_bounds: tuple = (0.0, 0.0), refit: bool = True,
                    init: Backscatter | None = None) -> Backscatter:
    """Fit B_c(z) per channel to dark points (z (N,), rgb (N, 3)), Sea-thru Eq. 10.

    Bounds (z in median-range units): B_inf, J' in [0, 1]; beta_B, beta' in [0, 50]; with
    ``fit_offset`` the range offset z0 in ``z0_bounds``, shared by the three channels (the channel
    fits are done independently first, then, with ``refit``, again at the median of their z0; without
    it the per-channel fits are returned with that median, enough for a check).

    ``level`` (N, 3; from :func:`dark_points`) is the size of the direct signal at each point's
    range. Given, each residual is divided by it (floored at :data:`LEVEL_FLOOR` of the largest):
    what the restoration needs is a backscatter error small *relative to the direct signal*
    D = I - B, since J = D exp(beta^D z); unweighted, the near bins (dark residual ~1e-3) set the
    curve and leave far-range errors of ~1e-4 where D itself is ~1e-4 (Sea-thru fits unweighted;
    this changes the loss, not the model). ``rms`` is the unweighted residual either way.

    ``attenuation`` (an :class:`Attenuation`, z in the same units): the dark pixels' residual
    direct signal is then ``J' exp(-beta^D_c(z) z)`` with that fitted beta^D instead of a free
    beta' (the residual *is* direct signal, attenuated by the same water). With beta' free, a
    slowly decaying J' term can stand in for part of the backscatter itself at far range (the
    two are nearly degenerate), which is where the direct signal is smallest; :func:`fit` refits
    this way once beta^D is known. Not with ``fit_offset``. ``init``: an earlier fit to start
    from (one start instead of two beta_B starts).
    """
    if attenuation is not None and fit_offset:
        raise ValueError("attenuation-tied residual and a fitted offset cannot be combined")
    z = np.asarray(z, np.float64)
    if z.size > MAX_DARK_POINTS:  # every k-th point in range order: all bins stay represented
        keep = np.argsort(z, kind="stable")[:: int(np.ceil(z.size / MAX_DARK_POINTS))]
        z, rgb = z[keep], rgb[keep]
        level = None if level is None else np.asarray(level)[keep]
    wgt = _weights(level, z.size)
    decay = None
    if attenuation is not None:
        decay = np.exp(-np.minimum(attenuation.beta(z).astype(np.float64) * z[:, None], 80.0))
    out = np.zeros((3, 5))
    for c in range(3):
        start = None if init is None else [init.B_inf[c], init.beta_b[c], init.J_res[c], init.beta_res[c]]
        r = _fit_channel(z, rgb[:, c], wgt[:, c], with_offset=fit_offset, z0_bounds=z0_bounds,
                         starts=(1.0,) if fit_offset else (0.5, 3.0),
                         decay=None if decay is None else decay[:, c], init=start)
        out[c, :r.x.size] = r.x
    z0 = 0.0
    zf = z
    if fit_offset:
        # one offset for the whole map: the median of the channels', then refit the rest with it
        z0 = float(np.median(out[:, 4]))
    if fit_offset and refit:
        zf = z + z0
        for c in range(3):
            r = _fit_channel(zf, rgb[:, c], wgt[:, c], with_offset=False, z0_bounds=z0_bounds)
            out[c, :4] = r.x  # every term now in z + z0
            out[c, 4] = 0.0
    res = np.stack([_bs_model(out[c], zf, fit_offset and not refit, None if decay is None else decay[:, c])
                    - rgb[:, c] for c in range(3)], axis=1)
    if decay is not None:  # report the residual's decay at the median range (z = 1)
        out[:, 3] = attenuation.beta(np.float32(1.0)).astype(np.float64)
    edges = np.linspace(zf.min(), zf.max(), UNCERTAINTY_BINS + 1)
    which = np.clip(np.searchsorted(edges, zf, side="right") - 1, 0, UNCERTAINTY_BINS - 1)
    has = [b for b in range(UNCERTAINTY_BINS) if (which == b).any()]
    rms_z = np.array([np.median(zf[which == b]) for b in has])
    rms_by_z = np.array([np.sqrt(np.mean(res[which == b] ** 2, axis=0)) for b in has]).reshape(-1, 3)
    return Backscatter(B_inf=out[:, 0].astype(np.float32), beta_b=out[:, 1].astype(np.float32),
                       J_res=np.clip(out[:, 2], 0, 1).astype(np.float32), beta_res=out[:, 3].astype(np.float32),
                       z0=z0, rms=float(np.sqrt(np.mean(res ** 2))),
                       rel_rms=float(np.sqrt(np.mean((res * wgt) ** 2))), n_points=int(z.size),
                       rms_z=rms_z, rms_by_z=rms_by_z)


# -------------------------------------------------------------------- local space average
def _neighbours(z: np.ndarray, valid: np.ndarray, eps: float):
    h, w = z.shape
    idx = np.arange(h * w).reshape(h, w)
    pairs = []
    for a, b in ((idx[:, :-1], idx[:, 1:]), (idx[:-1, :], idx[1:, :])):
        a, b = a.ravel(), b.ravel()
        zf, vf = z.ravel(), valid.ravel()
        ok = vf[a] & vf[b] & (np.abs(zf[a] - zf[b]) < eps)
        pairs.append((a[ok], b[ok]))
    i = np.concatenate([p[0] for p in pairs] + [p[1] for p in pairs])
    j = np.concatenate([p[1] for p in pairs] + [p[0] for p in pairs])
    return i, j


def _lsac_system(z: np.ndarray, valid: np.ndarray, p: float, eps: float):
    """The sparse system of :func:`local_space_average` for one range map (reusable)."""
    n = z.size
    i, j = _neighbours(z, valid, eps)
    A = sparse.csr_matrix((np.ones(i.size), (i, j)), shape=(n, n))
    deg = np.asarray(A.sum(axis=1)).ravel()
    alone = deg == 0
    diag = np.where(alone, 1.0, deg)
    M = (sparse.diags(diag) - (1.0 - p) * A).tocsr()
    return M, sparse.diags(1.0 / diag), alone, deg, p


def local_space_average(direct: np.ndarray, z: np.ndarray, valid: np.ndarray, *, p: float = LSAC_P,
                        eps: float = LSAC_EPS, system=None, x0=None) -> np.ndarray:
    """Local space average colour of ``direct`` over 4-neighbours within ``eps`` in range.

    The fixed point of Sea-thru's iteration ``a = p D + (1 - p) mean_{N_eps}(a)`` solved directly:
    ``(deg - (1 - p) A) a = p deg D`` with A the adjacency of pixels whose ranges differ by less
    than ``eps`` (symmetric positive definite; a pixel with no such neighbour keeps a = D).
    :func:`local_space_average_reference` runs the iteration itself.

    Parameters
    ----------
    direct : float HxWxC (C = 3: the direct signal I - B, linear; any C works, e.g. the range
        itself, which gives the range each average was taken over).
    z : float HxW range; valid : bool HxW; p in (0, 1); eps in the units of ``z``.
    system : the matrix of an earlier call with the same z, valid, p, eps (``_lsac_system``), reused.
    x0 : HxWxC start of the solver (e.g. the average of a similar direct signal); default ``direct``.
    """
    h, w = z.shape
    n = h * w
    M, pre, alone, deg, _ = system if system is not None else _lsac_system(z, valid, p, eps)
    D = direct.reshape(n, -1).astype(np.float64)
    rhs = np.where(alone[:, None], D, p * deg[:, None] * D)
    start = D if x0 is None else np.asarray(x0, np.float64).reshape(n, -1)
    # M is symmetric, strictly diagonally dominant: Jacobi-preconditioned CG converges in a few
    # dozen steps for p >= 0.01 (a direct factorisation costs ~10x more here)
    sol = np.empty_like(D)
    for c in range(D.shape[1]):
        sol[:, c], _ = sparse_linalg.cg(M, rhs[:, c], x0=start[:, c], rtol=1e-6, atol=0.0, M=pre, maxiter=2000)
    return sol.reshape(direct.shape).astype(np.float32)


def local_space_average_reference(direct, z, valid, *, p: float = LSAC_P, eps: float = LSAC_EPS,
                                  iterations: int = 20000, tol: float = 1e-9) -> np.ndarray:
    """Sea-thru's LSAC iteration, plainly (NumPy; slow): the reference for :func:`local_space_average`."""
    h, w = z.shape
    i, j = _neighbours(z, valid, eps)
    D = direct.reshape(h * w, 3).astype(np.float64)
    deg = np.bincount(i, minlength=h * w).astype(np.float64)
    a = D.copy()
    for _ in range(iterations):
        s = np.zeros_like(a)
        np.add.at(s, i, a[j])
        mean = np.where(deg[:, None] > 0, s / np.maximum(deg, 1)[:, None], a)
        new = np.where(deg[:, None] > 0, p * D + (1 - p) * mean, D)
        if np.max(np.abs(new - a)) < tol:
            a = new
            break
        a = new
    return a.reshape(h, w, 3).astype(np.float32)


# ------------------------------------------------------------------------------ attenuation
def _grid(direct, z, valid, grid):
    h, w = z.shape
    f = min(1.0, grid / max(h, w))
    if f >= 1.0:
        return direct, z, valid
    size = (max(2, int(round(w * f))), max(2, int(round(h * f))))
    vf = valid.astype(np.float32)
    wsum = cv2.resize(vf, size, interpolation=cv2.INTER_AREA)
    dz = cv2.resize(z * vf, size, interpolation=cv2.INTER_AREA)
    dd = cv2.resize(direct * vf[..., None], size, interpolation=cv2.INTER_AREA)
    ok = wsum > 0.5
    safe = np.maximum(wsum, 1e-6)
    return dd / safe[..., None], dz / safe, ok


def _samples(a, z, valid, max_samples, rng_seed=0):
    """Up to ``max_samples`` valid grid pixels: z (N,) and a (N, 3)."""
    idx = np.flatnonzero(valid.ravel())
    if idx.size > max_samples:
        idx = np.random.default_rng(rng_seed).choice(idx, max_samples, replace=False)
    return z.ravel()[idx].astype(np.float64), a.reshape(-1, 3)[idx].astype(np.float64)


def binned_log_average(zs: np.ndarray, a: np.ndarray, floor, *, bins: int = ATT_BINS):
    """Median of log a_c in equal range bins, per channel, over bins where at least half the
    pixels have a_c above the floor (below it the direct signal is lost in the backscatter's
    uncertainty, and dropping single pixels would bias the median upwards). ``floor`` is (3,), one
    value per channel, or a function of the bin's range giving (3,) (the backscatter's uncertainty
    at that range, :meth:`Backscatter.uncertainty`). A channel left with fewer than 2 such bins
    keeps every bin with a positive median instead (noted in the result).

    Returns (z centres (K,), log a (K, 3) with NaN for dropped bins, counts (K,), notes).
    """
    edges = np.linspace(zs.min(), zs.max(), bins + 1)
    which = np.clip(np.searchsorted(edges, zs, side="right") - 1, 0, bins - 1)
    zc, med, n = [], [], []
    for b in range(bins):
        m = which == b
        if m.sum() < 10:
            continue
        zc.append(float(np.median(zs[m])))
        n.append(int(m.sum()))
        med.append(np.median(a[m], axis=0))
    med = np.array(med, np.float64).reshape(-1, 3)
    la = np.full_like(med, np.nan)
    notes = []
    fl = np.array([floor(z) for z in zc]).reshape(-1, 3) if callable(floor) else np.broadcast_to(floor, med.shape)
    for c in range(3):
        ok = med[:, c] > fl[:, c]
        if ok.sum() < 2:
            ok = med[:, c] > 0
            notes.append(f"channel {'RGB'[c]}: direct signal near the backscatter's uncertainty at every range")
        la[ok, c] = np.log(med[ok, c])
    return np.array(zc), la, np.array(n, np.float64), notes


def _constant_fit(zs, la, w):
    """log a_c = log k_c - beta_c z, weighted least squares over the bins with a value; beta_c
    below 0 (a direct signal that grows with range: scene or lighting, not water) is set to 0."""
    params = np.zeros((3, 4))
    log_k = np.zeros(3)
    for c in range(3):
        ok = np.isfinite(la[:, c])
        if ok.sum() < 2:
            raise InputError("fewer than 2 range bins keep a direct signal above the backscatter in "
                             f"channel {'RGB'[c]}: the attenuation cannot be fitted")
        X = np.stack([np.ones(ok.sum()), -zs[ok]], axis=1) * np.sqrt(w[ok])[:, None]
        coef = np.linalg.lstsq(X, la[ok, c] * np.sqrt(w[ok]), rcond=None)[0]
        if coef[1] < 0:
            coef = [float(np.average(la[ok, c], weights=w[ok])), 0.0]
        log_k[c], params[c, 0] = coef
    return params, log_k


def _refined_residual(x, zs, la, log_k, beta0):
    """(z - z_hat) beta(z) / beta0: the implied-range error (Sea-thru Eq. 13), weighted by how much
    the channel attenuates at that range relative to its constant fit ``beta0``. Unweighted, the
    noise of log a is divided by beta, and a weakly attenuated channel is pushed to a larger beta
    just to shrink that noise."""
    a, b, c, d = x
    beta = a * np.exp(b * zs) + c * np.exp(d * zs)
    return (zs - (log_k - la) / np.maximum(beta, 1e-6)) * beta / beta0


def fit_attenuation(zc: np.ndarray, log_a: np.ndarray, counts: np.ndarray, *, model: str = "refined",
                    min_span: float = FLAT_SPAN) -> Attenuation:
    """Fit beta^D_c(z) and log k_c to the binned LSAC (:func:`binned_log_average`), Sea-thru Eq. 12-13.

    First the constant fit (the fallback) gives beta_c and the level log k_c (least squares over the
    bins, weighted by their pixel counts). ``model="refined"`` then fits the two-term exponential
    with k_c held fixed (with k free, beta(z) = const / z would make every implied range match),
    minimising the count-weighted |z - z_hat| (soft-L1 loss, scale 0.1 median-range units), bounds
    a, c >= 0 and b, d <= 0 (Sea-thru's), started from the constant beta. It falls back to the
    constant fit (noted) if the refined fit fails, gives a beta that is not positive over the range,
    or the range span of the bins is below ``min_span``.
    """
    if model not in ATTENUATION:
        raise InputError(f"attenuation must be one of {ATTENUATION}, got {model!r}")
    params, log_k = _constant_fit(zc, log_a, counts)
    if model == "constant":
        return Attenuation(params, log_k, "constant")
    if (zc.max() - zc.min()) / max(float(np.median(zc)), 1e-12) < min_span:
        return Attenuation(params, log_k, "constant", note="fallback: range span too small for the refined fit")
    refined = params.copy()
    zgrid = np.linspace(zc.min(), zc.max(), 32)
    lo, hi = [0.0, -10.0, 0.0, -10.0], [_BETA_MAX, 0.0, _BETA_MAX, 0.0]
    for c in range(3):
        ok = np.isfinite(log_a[:, c])
        if ok.sum() < 5:  # four parameters need more bins than that
            return Attenuation(params, log_k, "constant", note="fallback: too few range bins keep a direct signal")
        sw = np.sqrt(counts[ok] / counts[ok].mean())
        x0 = np.clip([max(params[c, 0], 1e-3), -1e-3, 1e-3, -1e-3], np.array(lo) + 1e-9, np.array(hi) - 1e-9)
        try:
            r = optimize.least_squares(lambda x: sw * _refined_residual(x, zc[ok], log_a[ok, c], log_k[c], max(params[c, 0], 1e-3)),
                                       x0, bounds=(lo, hi), loss="soft_l1", f_scale=0.1, method="trf",
                                       max_nfev=200)
        except (ValueError, np.linalg.LinAlgError):
            return Attenuation(params, log_k, "constant", note="fallback: refined fit failed")
        beta = r.x[0] * np.exp(r.x[1] * zgrid) + r.x[2] * np.exp(r.x[3] * zgrid)
        if r.status <= 0 or not np.all(np.isfinite(r.x)) or beta.min() <= 1e-6:
            return Attenuation(params, log_k, "constant", note="fallback: refined fit did not converge")
        refined[c] = r.x
    return Attenuation(refined, log_k, "refined")


# ------------------------------------------------------------------------------ fitting
def _fit_illuminant(prepped, zn, bs, attenuation, *, grid, p, eps, max_samples, cache=None):
    """LSAC of the direct signal I - B per image, pooled samples binned by range, beta^D fitted.
    ``cache`` (a dict, filled on the first call) keeps each image's LSAC system and last average
    for a second pass with a slightly different backscatter."""
    zs_all, a_all = [], []
    per = max(200, max_samples // len(prepped))
    cache = {} if cache is None else cache
    for k, ((im, _, v), z) in enumerate(zip(prepped, zn)):
        direct = np.maximum(im - bs(z), 0)
        dg, zg, vg = _grid(direct, z, v, grid)
        if k not in cache:
            system = _lsac_system(zg, vg, p, eps)
            # the range each average was taken over (the same weights applied to z): near the
            # image's edges and where neighbours lie on one side, it differs from the pixel's own
            # range, and pairing the average with the pixel's range flattens beta^D (~2 %)
            zbar = local_space_average(zg[..., None], zg, vg, p=p, eps=eps, system=system)[..., 0]
            cache[k] = [system, None, zbar]
        a = local_space_average(dg, zg, vg, p=p, eps=eps, system=cache[k][0], x0=cache[k][1])
        cache[k][1] = a
        zs, aa = _samples(a, cache[k][2], vg, per, rng_seed=k)
        zs_all.append(zs)
        a_all.append(aa)
    floor = lambda z: np.maximum(ATT_FLOOR_RMS * bs.uncertainty(z), ATT_FLOOR_MIN)
    zc, la, counts, notes = binned_log_average(np.concatenate(zs_all), np.concatenate(a_all), floor)
    return fit_attenuation(zc, la, counts, model=attenuation), notes


def _offset_check(zd, rd, ld, bs, z_min):
    """Refit with a free offset; returns z0 (median-range units) and whether it is clear (the
    residual relative to the direct signal, the fitted loss, clearly smaller with it)."""
    step = max(1, zd.size // 300)  # a check: 300 points are plenty
    order = np.argsort(zd, kind="stable")[::step]
    alt = fit_backscatter(zd[order], rd[order], level=None if ld is None else ld[order], fit_offset=True,
                          z0_bounds=(-z_min, 2.0), refit=False)
    clear = abs(alt.z0) > OFFSET_WARN and alt.rel_rms < 0.8 * bs.rel_rms
    return alt, clear


def fit(images, depths, *, valids=None, depth_kind: str = "metric", attenuation: str = "refined",
        bins: int = DEFAULT_BINS, percentile: float = DEFAULT_PERCENTILE, dark_smooth: int = 1,
        offset: str = "auto", weighted: bool = True, tie_residual: bool = True,
        grid: int = LSAC_GRID, p: float = LSAC_P, eps: float = LSAC_EPS,
        max_samples: int = 20000) -> Coefficients:
    """Fit one set of coefficients to one image or to several (a survey: samples pooled).

    Parameters
    ----------
    images : linear-light HxWx3 image or a list of them (float in [0, 1]).
    depths : HxW range map(s), same sizes; > 0 = valid; larger = farther.
    depth_kind : "metric" (metres, used as is, offset checked) or "relative" (arbitrary scale;
        the range offset is fitted from the backscatter and removed).
    attenuation : "refined" (Sea-thru's two-term beta^D(z)) or "constant" (the fallback).
    offset : "auto" (check for metric, fit for relative), "check", "fit" or "none".
    weighted : weight the backscatter fit by the direct signal's level (:func:`fit_backscatter`);
        False = Sea-thru's unweighted least squares.
    tie_residual : refit the backscatter with the dark pixels' residual decaying by the fitted
        beta^D (``fit_backscatter(attenuation=...)``), then beta^D again; False = one pass with
        Sea-thru's free beta'.

    Returns
    -------
    Coefficients (in median-range units; :meth:`Coefficients.to_dict` gives them per metre).
    """
    if depth_kind not in DEPTH_KINDS:
        raise InputError(f"depth_kind must be one of {DEPTH_KINDS}, got {depth_kind!r}")
    if offset not in ("auto", "check", "fit", "none"):
        raise InputError(f"offset must be auto, check, fit or none, got {offset!r}")
    if offset == "auto":
        offset = "check" if depth_kind == "metric" else "fit"
    if not isinstance(images, (list, tuple)):
        images, depths, valids = [images], [depths], [valids]
    if valids is None:
        valids = [None] * len(images)
    if not (len(images) == len(depths) == len(valids)) or not images:
        raise InputError("give as many depth maps as images (at least one)")
    prepped = [_prepare(im, d, v) for im, d, v in zip(images, depths, valids)]
    warnings: list = []
    allz = np.concatenate([d[v] for _, d, v in prepped])
    scale = float(np.median(allz))
    if not scale > 0:
        raise InputError("depth has no positive values")
    span = float((np.percentile(allz, 95) - np.percentile(allz, 5)) / scale)
    if span < FLAT_SPAN:
        warnings.append(f"depth map is nearly flat (span (p95-p5)/median = {span:.3f}): attenuation "
                        "cannot be told from scene colour; using constant beta_D")
        attenuation = "constant"
    zn = [(d / np.float32(scale)).astype(np.float32) for _, d, _ in prepped]
    # backscatter from pooled dark points (bins over each image's own range)
    pts = [dark_points(im, z, v, bins=bins, percentile=percentile, smooth=dark_smooth) for (im, _, v), z in zip(prepped, zn)]
    zd = np.concatenate([q[0] for q in pts]).astype(np.float64)
    rd = np.concatenate([q[1] for q in pts])
    ld = np.concatenate([q[3] for q in pts]) if weighted else None
    bs = fit_backscatter(zd, rd, level=ld)
    bs.n_bins = int(sum(q[2] for q in pts))
    shift = 0.0
    if offset in ("check", "fit"):
        z_min = float(min(z[v].min() for z, (_, _, v) in zip(zn, prepped)))
        if offset == "fit":
            alt = fit_backscatter(zd, rd, level=ld, fit_offset=True, z0_bounds=(-z_min, 2.0))
            shift = alt.z0
            # the depth is shifted below, so the curve is used without its own offset
            bs = Backscatter(alt.B_inf, alt.beta_b, alt.J_res, alt.beta_res, z0=0.0, rms=alt.rms,
                            rel_rms=alt.rel_rms, n_points=alt.n_points, n_bins=bs.n_bins,
                            rms_z=alt.rms_z, rms_by_z=alt.rms_by_z)
        else:
            alt, clear = _offset_check(zd, rd, ld, bs, z_min)
            if clear:
                unit = " m" if depth_kind == "metric" else " (depth units)"
                warnings.append(f"depth looks offset: the backscatter fits best with range = depth "
                                f"{alt.z0 * scale:+.3g}{unit} (it should vanish at range 0); restoring with the "
                                "depth as given (to remove it: `uwdepth restore --offset fit`, or offset='fit' in Python)")
    if shift != 0.0:
        zn = [np.maximum(z + np.float32(shift), 0).astype(np.float32) for z in zn]
    zd = zd + shift
    cache: dict = {}
    att, notes = _fit_illuminant(prepped, zn, bs, attenuation, grid=grid, p=p, eps=eps, max_samples=max_samples,
                                 cache=cache)
    if tie_residual:
        # second pass: the dark pixels' residual decays with the beta^D just fitted, then beta^D again
        bs = fit_backscatter(zd, rd, level=ld, attenuation=att, init=bs)
        bs.n_bins = int(sum(q[2] for q in pts))
        att, notes = _fit_illuminant(prepped, zn, bs, attenuation, grid=grid, p=p, eps=eps,
                                     max_samples=max_samples, cache=cache)
    for note in notes + ([att.note] if att.note else []):
        warnings.append(f"attenuation: {note}")
    if (att.params[:, 0] == 0).any() and att.model == "constant":
        warnings.append("attenuation: a channel's direct signal does not fall with range; its beta_D is set to 0")
    # normalised fit z' = (z + shift * scale) / scale
    return Coefficients(bs, att, scale=scale, offset=shift * scale, depth_kind=depth_kind, warnings=warnings)


# ---------------------------------------------------------------------------- restoring
def white_balance(image: np.ndarray, method: str = "grey-world", *, mask=None) -> np.ndarray:
    """Scale channels so their mean (grey world) or mean gradient magnitude (first-order grey edge,
    Gaussian sigma 1 px) is equal, keeping the mean over channels. ``mask``: pixels to measure on."""
    if method not in WHITE_BALANCE:
        raise InputError(f"white balance must be one of {WHITE_BALANCE}, got {method!r}")
    if method == "none":
        return image
    m = np.ones(image.shape[:2], bool) if mask is None else mask
    if method == "grey-world":
        stat = np.array([image[..., c][m].mean() for c in range(3)])
    else:
        stat = np.zeros(3)
        for c in range(3):
            g = cv2.GaussianBlur(image[..., c], (0, 0), 1.0)
            mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
            stat[c] = mag[m].mean()
    if not np.all(stat > 1e-9):
        return image
    gains = stat.mean() / stat
    return (image * gains.astype(np.float32)).astype(np.float32)


def _fill(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    if valid.all():
        return depth
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return depth[tuple(idx)]


def restore(image: np.ndarray, depth: np.ndarray, coefficients: Coefficients, *, valid=None,
            gain_cap: float = DEFAULT_GAIN_CAP, white_balance_method: str = "grey-world",
            denoise: bool = False) -> Restoration:
    """Apply fitted coefficients to a linear-light image (Sea-thru Eq. 11).

    Pixels without depth get the depth of the nearest valid pixel (their share is reported as
    ``filled_fraction``). ``stats`` reports the fractions of pixels whose direct signal was negative
    (``clipped_low``: I below the backscatter), whose gain hit ``gain_cap`` (``gain_capped``) and
    that were clipped at 1 after white balance (``clipped_high``), per channel. With a white balance the
    output is also scaled down (``exposure_scale`` <= 1) so that its 99th percentile is at most 1.
    """
    if not gain_cap >= 1:
        raise InputError(f"gain cap must be >= 1, got {gain_cap}")
    image, depth, v = _prepare(image, depth, valid)
    z = coefficients.normalise(_fill(depth, v))
    z = np.maximum(z, 0)
    B = coefficients.backscatter(z)
    D = image - B
    low = (D < 0).reshape(-1, 3).mean(axis=0)
    D = np.maximum(D, 0)
    bz = coefficients.attenuation.beta(z) * z[..., None]
    gain = np.exp(np.minimum(bz, 80.0))
    capped = (gain > gain_cap).reshape(-1, 3).mean(axis=0)
    gain = np.minimum(gain, np.float32(gain_cap)).astype(np.float32)
    if denoise:
        from .filters import guided_filter

        smooth = np.stack([guided_filter(image, np.ascontiguousarray(D[..., c]), radius=DENOISE_RADIUS,
                                         eps=DENOISE_EPS) for c in range(3)], axis=-1)
        wgt = 1.0 - 1.0 / gain
        D = wgt * smooth + (1.0 - wgt) * D
    J = (D * gain).astype(np.float32)
    out = white_balance(J, white_balance_method, mask=v)
    expo = 1.0
    if white_balance_method != "none":
        # a display image: bring the 99th percentile into range rather than clip large areas
        expo = float(min(1.0, 1.0 / max(float(np.percentile(out[v], 99)), 1e-6)))
        out = out * np.float32(expo)
    high = (out > 1).reshape(-1, 3).mean(axis=0)
    out = np.clip(out, 0, 1)
    illum = (np.exp(coefficients.attenuation.log_k).astype(np.float32) * np.exp(-np.minimum(bz, 80.0))).astype(np.float32)
    stats = {"clipped_low": _r(low), "gain_capped": _r(capped), "clipped_high": _r(high),
             "gain_cap": float(gain_cap), "white_balance": white_balance_method,
             "exposure_scale": round(expo, 6), "denoise": bool(denoise),
             "filled_fraction": round(float(1 - v.mean()), 6)}
    return Restoration(J=J, output=out, backscatter=B, illuminant=illum, gain=gain,
                       coefficients=coefficients, stats=stats)


# ---------------------------------------------------------------------------- Jerlov check
def jerlov_check(coefficients: Coefficients, depth_m: float) -> dict:
    """Name the nearest Jerlov type to beta^D at ``depth_m`` (metres; metric depth only) and flag
    implausible coefficients.

    Nearest = smallest Euclidean distance of (beta_R, beta_G, beta_B) per metre to Jerlov's K_d
    (:mod:`uwprior.water`). Flags: a coefficient <= 0 or > 5 / m; in clear water (beta_B, beta_G
    < 0.3 / m, Jerlov oceanic I-III and coastal 1C-3C) red must be attenuated most, so beta_R smaller
    than beta_G or beta_B is flagged; B_inf at its bound (0 or 1).
    """
    s = coefficients.scale
    zn = coefficients.normalise(np.array(depth_m, np.float32))
    beta = coefficients.attenuation.beta(zn)[()] / s
    flags = []
    if coefficients.depth_kind != "metric":
        return {"nearest_jerlov": None, "flags": ["relative depth: coefficients are per depth unit, "
                                                  "not comparable with Jerlov types"]}
    dist = {t: float(np.linalg.norm(beta - jerlov(t).beta)) for t in JERLOV_TYPES}
    nearest = min(dist, key=dist.get)
    for name, v in (("beta_D", beta), ("beta_B", coefficients.backscatter.beta_b / s)):
        if (v <= 0).any() or (v > 5).any():
            flags.append(f"{name} outside (0, 5] 1/m: {_r(v)}")
    if beta[1] < 0.3 and beta[2] < 0.3 and beta[0] < max(beta[1], beta[2]):
        flags.append(f"clear water but red is not attenuated most: beta_D = {_r(beta)} 1/m")
    bi = coefficients.backscatter.B_inf
    if (bi <= 1e-4).any() or (bi >= 1 - 1e-4).any():
        flags.append(f"B_inf at a bound of [0, 1]: {_r(bi)}")
    return {"nearest_jerlov": nearest, "distance_per_m": round(dist[nearest], 6),
            "beta_D_per_m_at": {"depth_m": round(float(depth_m), 4), "beta": _r(beta)}, "flags": flags}


# ---------------------------------------------------------------------------- one call
def seathru(image: np.ndarray, depth: np.ndarray, *, valid=None, encoding: str = "srgb",
            depth_kind: str = "metric", attenuation: str = "refined", offset: str = "auto",
            white_balance_method: str = "grey-world", gain_cap: float = DEFAULT_GAIN_CAP,
            denoise: bool = False, coefficients: Coefficients | None = None) -> Restoration:
    """Restore one image from its range map (fit, then :func:`restore`).

    ``image`` is decoded with ``encoding`` ("srgb" for ordinary photographs, "linear" for raw or
    the project's linear renderings); ``Restoration.output`` is linear light -- encode it with
    :func:`encode`. Give ``coefficients`` (e.g. fitted over a survey with :func:`fit`) to skip
    the fit. ``Restoration.stats`` also holds the warnings and the Jerlov check (metric depth).
    """
    lin = linearize(image, encoding)
    if coefficients is None:
        coefficients = fit(lin, depth, valids=valid, depth_kind=depth_kind, attenuation=attenuation,
                           offset=offset)
    res = restore(lin, depth, coefficients, valid=valid, gain_cap=gain_cap,
                  white_balance_method=white_balance_method, denoise=denoise)
    d = np.asarray(depth)
    v = d > 0 if valid is None else (np.asarray(valid, bool) & (d > 0))
    med = float(np.median(d[v]))
    res.stats["warnings"] = list(coefficients.warnings)
    res.stats["jerlov"] = jerlov_check(coefficients, med)
    res.stats["encoding"] = encoding
    return res
