"""Metrics against hand-computed values; alignment recovers known maps; masks and caps."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from uwprior import metrics as M
from uwprior.errors import InputError

LN2 = math.log(2.0)


# ------------------------------------------------------------------------------ metrics
def test_error_metrics_by_hand():
    p, g = np.array([1.0, 2.0, 4.0]), np.array([2.0, 2.0, 2.0])
    # d = ln p - ln g = [-ln2, 0, ln2]: mean 0, mean d^2 = 2 ln2^2 / 3
    assert M.abs_rel(p, g) == pytest.approx((0.5 + 0 + 1.0) / 3)
    assert M.sq_rel(p, g) == pytest.approx((0.5 + 0 + 2.0) / 3)
    assert M.rmse(p, g) == pytest.approx(math.sqrt(5 / 3))
    assert M.rmse_log(p, g) == pytest.approx(LN2 * math.sqrt(2 / 3))
    assert M.log10(p, g) == pytest.approx(2 * math.log10(2) / 3)
    assert M.silog(p, g) == pytest.approx(10 * LN2 * math.sqrt(2 / 3))
    assert M.si_mse(p, g) == pytest.approx(LN2 ** 2 / 3)


def test_silog_lambda_and_scale():
    p, g = np.array([2.0, 4.0]), np.array([1.0, 1.0])
    # d = [ln2, 2 ln2]: mean d^2 = 2.5 ln2^2, mean d = 1.5 ln2
    assert M.silog(p, g) == pytest.approx(10 * LN2 * math.sqrt(2.5 - 0.85 * 2.25))
    assert M.silog(p, g, lam=1.0, alpha=100.0) == pytest.approx(100 * LN2 * math.sqrt(2.5 - 2.25))
    # lambda = 1 and SI-MSE ignore a global scale of the prediction
    assert M.silog(3 * p, g, lam=1.0) == pytest.approx(M.silog(p, g, lam=1.0))
    assert M.si_mse(3 * p, g) == pytest.approx(M.si_mse(p, g))


def test_threshold_accuracy_by_hand():
    p, g = np.array([1.2, 1.5, 1.9, 3.0]), np.ones(4)
    # ratios 1.2, 1.5, 1.9, 3 against 1.25, 1.5625, 1.953
    assert M.threshold_accuracy(p, g, power=1) == 0.25
    assert M.threshold_accuracy(p, g, power=2) == 0.5
    assert M.threshold_accuracy(p, g, power=3) == 0.75
    assert M.threshold_accuracy(1 / p, g, power=2) == 0.5  # symmetric in p/g and g/p


def test_correlations_by_hand_and_vs_scipy():
    # dp = [-4/3, -1/3, 5/3], dg = [-1, 0, 1]: r = 3 / sqrt(42/9 * 2) = 9 / sqrt(84)
    assert M.pearson([1, 2, 4], [1, 2, 3]) == pytest.approx(9 / math.sqrt(84))
    # ranks [1, 3, 2] vs [1, 2, 3]: 1 - 6 * 2 / (3 * 8) = 0.5
    assert M.spearman([1, 3, 2], [1, 2, 3]) == pytest.approx(0.5)
    assert M.spearman([1, 2, 4], [1, 2, 3]) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    a = rng.integers(0, 5, 200).astype(float)  # ties
    b = a + rng.normal(0, 2, 200)
    assert M.pearson(a, b) == pytest.approx(stats.pearsonr(a, b)[0], abs=1e-12)
    assert M.spearman(a, b) == pytest.approx(stats.spearmanr(a, b)[0], abs=1e-12)


def test_constant_correlation_is_zero_not_nan():
    assert M.pearson(np.ones(10), np.arange(10.0)) == 0.0
    assert M.spearman(np.ones(10), np.arange(10.0)) == 0.0
    assert M.spearman(np.arange(10.0), np.full(10, 2.0)) == 0.0


def test_metrics_refuse_bad_input():
    with pytest.raises(ValueError):
        M.abs_rel([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        M.rmse_log([0.0, 1.0], [1.0, 1.0])
    with pytest.raises(ValueError):
        M.rmse([], [])


def test_compute_metrics_perfect_prediction():
    g = np.linspace(0.5, 9.0, 50)
    m = M.compute_metrics(g, g)
    assert set(m) == set(M.METRIC_NAMES)
    for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "silog", "si_mse"):
        assert m[k] == pytest.approx(0.0, abs=1e-12)
    for k in ("a1", "a2", "a3", "pearson", "spearman"):
        assert m[k] == pytest.approx(1.0)


# ---------------------------------------------------------------------------- alignment
def _gt(h=24, w=32, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.5, 8.0, (h, w))


def test_lstsq_recovers_scale_and_shift():
    g = _gt()
    pred = (g + 0.7) / 2.5  # so gt = 2.5 pred - 0.7
    al = M.align(pred, g, method="lstsq")
    assert al.scale == pytest.approx(2.5, rel=1e-10)
    assert al.shift == pytest.approx(-0.7, abs=1e-10)
    np.testing.assert_allclose(al.depth, g, rtol=1e-6)
    assert al.depth.dtype == np.float32 and al.depth.shape == g.shape


def test_lstsq_disparity_recovers_inverse_map():
    g = _gt()
    disp = (1 / g - 0.05) / 3.0  # 1/gt = 3 disp + 0.05
    al = M.align(disp, g, method="lstsq-disp")
    assert (al.scale, al.shift) == (pytest.approx(3.0), pytest.approx(0.05))
    np.testing.assert_allclose(al.depth, g, rtol=1e-5)


def test_median_scaling():
    g = _gt()
    al = M.align(g / 3.0, g, method="median")
    assert al.scale == pytest.approx(3.0) and al.shift == 0.0
    with pytest.raises(InputError, match="median"):
        M.align(g - 100.0, g, method="median")


def test_lstsq_uses_only_valid_pixels():
    g = _gt()
    pred = g / 2.0
    g_bad = g.copy()
    g_bad[:5] = 0.0          # invalid: must not pull the fit
    g_bad[5, :] = np.nan
    pred[:6] = 1000.0
    al = M.align(pred, g_bad, method="lstsq")
    assert al.scale == pytest.approx(2.0) and al.shift == pytest.approx(0.0, abs=1e-9)


def test_constant_prediction_aligns_to_mean():
    g = _gt()
    res = M.evaluate_depth(np.ones_like(g), g, align="lstsq")
    assert res["scale"] == 0.0 and res["shift"] == pytest.approx(g.mean())
    assert res["pearson"] == 0.0 and res["spearman"] == 0.0
    assert np.isfinite([res[k] for k in M.METRIC_NAMES]).all()


def _linear_field(h, w, shape0):
    """f(r0, c0) = 1 + 0.02 r0 + 0.01 c0 sampled at the centres of an h x w grid laid over a
    full-resolution frame ``shape0``: bilinear sampling at any full-res point is then exact."""
    h0, w0 = shape0
    r0 = (np.arange(h) + 0.5) * h0 / h - 0.5
    c0 = (np.arange(w) + 0.5) * w0 / w - 0.5
    return 1.0 + 0.02 * r0[:, None] + 0.01 * c0[None, :]


def _points(n, shape0, seed=1):
    rng = np.random.default_rng(seed)
    r = rng.uniform(1, shape0[0] - 2, n)
    c = rng.uniform(1, shape0[1] - 2, n)
    return r, c, 1.0 + 0.02 * r + 0.01 * c


@pytest.mark.parametrize("shift", [True, False])
def test_sparse_alignment_recovers_scale_with_outliers(shift):
    shape0 = (60, 80)
    pred = _linear_field(30, 40, shape0)  # prediction at half resolution
    r, c, f = _points(200, shape0)
    depth = 1.7 * f + (0.4 if shift else 0.0)
    depth[:15] *= 3.0  # 7.5 % gross outliers
    pts = np.stack([r, c, depth], 1)
    s, t, info = M.align_sparse(pred, pts, shape=shape0, shift=shift)
    assert s == pytest.approx(1.7, rel=1e-6)
    assert t == pytest.approx(0.4 if shift else 0.0, abs=1e-6)
    if shift:
        assert info["n_inliers"] == 185
    assert info["n_points"] == 200


def test_sparse_alignment_through_align_and_points_outside():
    shape0 = (60, 80)
    pred = _linear_field(60, 80, shape0)
    r, c, f = _points(50, shape0)
    pts = np.stack([np.r_[r, -10.0], np.r_[c, 5.0], np.r_[2.0 * f, 99.0]], 1)  # last point off-image
    al = M.align(pred, method="sparse", sparse=pts, sparse_shift=False)
    assert al.scale == pytest.approx(2.0) and al.info["n_points"] == 50
    with pytest.raises(InputError, match="sparse"):
        M.align(pred, method="sparse")


def test_sample_at_nearest_and_scaled_coordinates():
    img = np.arange(12.0).reshape(3, 4)
    assert M.sample_at(img, [1.2], [2.6], mode="nearest")[0] == img[1, 3]
    # the full-res frame is 2x: full-res pixel (3, 5) has centre in low-res pixel (1, 2)
    assert M.sample_at(img, [3.0], [5.0], shape=(6, 8), mode="nearest")[0] == img[1, 2]
    # bilinear halfway between (0, 0) and (0, 1)
    assert M.sample_at(img, [0.0], [0.5])[0] == pytest.approx(0.5)


# ---------------------------------------------------------------------- masks, caps, errors
def test_valid_mask_and_max_depth():
    g = _gt()
    g[0, :] = 0.0
    g[1, :] = np.nan
    g[2, :] = 50.0  # beyond max_depth
    valid = np.ones_like(g, bool)
    valid[3, :] = False
    pred = np.where(np.isfinite(g), g, 1.0)
    res = M.evaluate_depth(pred, g, align="none", max_depth=10.0, valid=valid)
    assert res["n_valid"] == g.size - 4 * g.shape[1]
    assert res["abs_rel"] == pytest.approx(0.0, abs=1e-7)


def test_predictions_are_clipped_after_alignment():
    g = np.full((4, 4), 5.0)
    g[0, 0] = 2.0
    pred = np.full((4, 4), 5.0)
    pred[0, 0] = 100.0
    res, aligned = M.evaluate_depth(pred, g, align="none", max_depth=10.0, return_aligned=True)
    assert aligned.max() == 10.0
    assert res["rmse"] == pytest.approx(math.sqrt((10.0 - 2.0) ** 2 / 16))
    res, aligned = M.evaluate_depth(np.full((4, 4), -3.0), g, align="none", return_aligned=True)
    assert aligned.min() == pytest.approx(M.MIN_DEPTH)
    assert np.isfinite(res["rmse_log"])


def test_correlations_use_prediction_before_alignment():
    g = _gt()
    res = M.evaluate_depth(-g, g, align="lstsq")  # inverted: lstsq flips it to a perfect fit
    assert res["abs_rel"] == pytest.approx(0.0, abs=1e-6) and res["scale"] == pytest.approx(-1.0)
    assert res["spearman"] == pytest.approx(-1.0) and res["pearson"] == pytest.approx(-1.0)
    disp = 1.0 / g
    res = M.evaluate_depth(disp, g, align="lstsq-disp")  # disparity: negated for the correlations
    assert res["spearman"] == pytest.approx(1.0)


def test_prediction_at_other_resolution_is_resized():
    g = np.tile(np.linspace(1.0, 5.0, 40)[None, :], (30, 1))
    pred = np.tile(np.linspace(0.0, 1.0, 20)[None, :], (15, 1))
    res, aligned = M.evaluate_depth(pred, g, align="lstsq", return_aligned=True)
    assert aligned.shape == g.shape
    assert res["spearman"] > 0.99 and res["abs_rel"] < 0.02


def test_evaluate_refuses_bad_input():
    g = _gt()
    with pytest.raises(InputError, match="NaN"):
        M.evaluate_depth(np.full_like(g, np.nan), g)
    with pytest.raises(InputError, match="no valid"):
        M.evaluate_depth(np.ones_like(g), np.zeros_like(g))
    with pytest.raises(InputError, match="alignment"):
        M.evaluate_depth(np.ones_like(g), g, align="bogus")
    with pytest.raises(InputError, match="valid mask"):
        M.evaluate_depth(np.ones_like(g), g, valid=np.ones((2, 2), bool))


def test_a_map_of_another_aspect_is_refused_not_stretched():
    """resize_to (evaluate_depth's and complete's resize) refuses a transposed map, which it
    stretched before (the ground truth scored against its own transpose: abs_rel 0.33); another
    resolution of about the same frame is resized as before."""
    from uwprior.completion import complete
    from uwprior.metrics import resize_to

    rng = np.random.default_rng(0)
    gt = 1.0 + rng.random((48, 64))
    with pytest.raises(InputError, match="transposed"):
        M.evaluate_depth(gt.T.copy(), gt)
    pts = np.array([[5.0, 5.0, 1.2], [40.0, 10.0, 1.5], [20.0, 60.0, 1.8], [30.0, 30.0, 1.4]])
    with pytest.raises(InputError, match="aspect"):
        complete(pts, (48, 64), relative=gt.T.copy(), method="local")
    assert resize_to(gt, (333, 517)).shape == (333, 517)  # 0.75 -> 0.64: the same kind of frame
    assert M.evaluate_depth(resize_to(gt, (24, 32)), gt)["abs_rel"] < 0.2
