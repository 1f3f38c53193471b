"""Every Numba kernel in uwprior._kernels against its NumPy twin in uwprior.reference."""

from __future__ import annotations

import numpy as np
import pytest

from uwprior import _kernels as K
from uwprior import reference as R
from uwprior.errors import InputError

RNG = np.random.default_rng(0)
IMG = RNG.random((23, 31, 3)).astype(np.float32)  # odd sizes: no accidental symmetry
MAP = RNG.random((23, 31)).astype(np.float32)
F3 = lambda *v: np.array(v, np.float32)  # noqa: E731


def _same(a, b, **tol):
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y, **tol)
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    if tol:
        np.testing.assert_allclose(a, b, **tol)
    else:
        np.testing.assert_array_equal(a, b)


def test_every_kernel_has_a_twin():
    kernels = [n for n in dir(K) if not n.startswith("_") and hasattr(getattr(K, n), "py_func")]
    missing = [n for n in kernels if not hasattr(R, n)]
    assert kernels and not missing


# a shift with noise: about half the pixels pass the forward-backward check, a border lands outside
FLOW = (np.array([2.3, -1.7]) + RNG.normal(0.0, 0.3, (23, 31, 2))).astype(np.float32)
CASES = {
    # the lead's kernels
    "channel_min_scaled": (IMG, F3(2.0, 1.5, 1.0), np.array([True, False, True])),
    "attenuation_degree": (IMG,),
    "mean_at": (IMG.reshape(-1, 3), np.array([0, 5, 5, 700], np.int64)),
    "beta_ratio_maps": (IMG.reshape(-1, 3), np.arange(IMG.shape[0] * IMG.shape[1]),
                        F3(0.1, 0.5, 0.6), np.float32(1e-6)),
    # the priors' kernels
    "min_channels_affine": (IMG, F3(0.0, 2.0, 1.25), F3(np.inf, 0.0, 0.0)),
    "red_and_max_gb": (IMG,),
    "split_difference": (np.ascontiguousarray(IMG[..., :2]),),
    "linear_red_maxgb": (IMG, F3(0.51157954, -0.90511117, 0.50516165)),
    "weighted_channels": (IMG, F3(0.299, 0.587, 0.114)),
    "rmi_map": (IMG, F3(0.299, 0.587, 0.114), F3(0.46353632, 0.49598983, -0.38875134)),
    "affine_clip": (MAP, np.float32(1.0), np.float32(-0.95), np.float32(0.1), np.float32(0.9)),
    "argmax_power_at": (IMG.reshape(-1, 3), np.array([3, 9, 400, 2], np.int64), 2),
    "max_abs_diff_scaled": (IMG, F3(0.1, 0.6, 0.7), F3(1 / 0.9, 1 / 0.6, 1 / 0.7)),
    "min_abs_affine": (IMG, F3(1.0, 0.0, 1.0), F3(0.3, 0.0, 0.9), F3(0.7, 1.0, 0.1)),
    "outer_scale": (MAP, F3(-0.2, -0.05, -0.03)),
    "mean_abs_diff": (MAP, RNG.random((4, 23, 31)).astype(np.float32)),
    "ibla_depth": (MAP, MAP[::-1].copy(), MAP.T.copy().reshape(23, 31), F3(0.0, 0.1, 0.2),
                   F3(1.0, 2.0, 0.0), 0.3, 0.8),
    "quadtree_region": (MAP, 3, True, False),
    "median_u8": ((MAP * 255).astype(np.uint8), 5),
    "quantize_u8": (np.concatenate([MAP.ravel(), F3(-0.1, 0.5 / 255, 1.5 / 255, 1.2)]),),
    # flow warping (uwprior.metrics._remap): inside, on the last row/column, and outside (clamped)
    "bilinear_clamped": (MAP.astype(np.float64),
                         RNG.uniform(-3.0, 33.0, (23, 31)), RNG.uniform(-3.0, 25.0, (23, 31))),
    "flow_consistency": (FLOW, (-FLOW + RNG.normal(0.0, 0.7, FLOW.shape)).astype(np.float32), 1.0),
}
# float reductions in a different order, or another log implementation, than NumPy's
TOLERANT = {"mean_at": dict(rtol=1e-12), "bilinear_clamped": dict(atol=1e-12),
            "flow_consistency": dict(atol=1e-12), "ibla_depth": dict(atol=1e-6),
            "beta_ratio_maps": dict(rtol=1e-6, atol=1e-6)}  # Numba vs NumPy log: 1 ulp


@pytest.mark.parametrize("name", sorted(CASES))
def test_kernel_equals_reference(name):
    args = CASES[name]
    _same(getattr(K, name)(*args), getattr(R, name)(*args), **TOLERANT.get(name, {}))


@pytest.mark.parametrize("largest", [True, False])
def test_top_k_selection_with_ties(largest):
    key = RNG.integers(0, 5, 200).astype(np.float32)  # many exact ties
    for k in (1, 7, 40, 200):
        expect = R.top_k_indices(key, k, largest)
        _same(K.top_k_indices(key, k, largest), expect)
        thr = np.sort(key)[::-1][k - 1] if largest else np.sort(key)[k - 1]
        _same(K.indices_by_threshold(key, np.float32(thr), k, largest), expect)
        assert len(set(expect.tolist())) == k


def test_channel_stats_and_linear_fit():
    m, above = K.channel_stats(IMG, np.float32(0.5))
    rm, rabove = R.channel_stats(IMG, np.float32(0.5))
    np.testing.assert_allclose(m, rm, rtol=1e-10)
    np.testing.assert_array_equal(above, rabove)
    x = RNG.random((23, 31)).astype(np.float32)
    y = np.stack([0.2 + 0.5 * x, 0.9 - 0.3 * x, 0.4 + 0 * x], axis=2).astype(np.float32)
    fit = K.linear_fit_channels(x, y)
    np.testing.assert_allclose(fit, R.linear_fit_channels(x, y), atol=1e-6)
    np.testing.assert_allclose(fit, [[0.2, 0.5], [0.9, -0.3], [0.4, 0.0]], atol=1e-6)
    flat = K.linear_fit_channels(np.ones_like(x), y)  # constant x: slope 0, no NaN
    np.testing.assert_array_equal(flat[:, 1], 0.0)


@pytest.mark.parametrize("variance,largest", [(True, False), (False, True), (False, False)])
def test_quadtree_region_variants(variance, largest):
    key = RNG.random((64, 80)).astype(np.float32)
    _same(K.quadtree_region(key, 4, variance, largest), R.quadtree_region(key, 4, variance, largest))
    r0, r1, c0, c1 = K.quadtree_region(key, 4, variance, largest)
    assert 4 <= r1 - r0 < 8 and 4 <= c1 - c0 < 10


@pytest.mark.parametrize("k", [1, 3, 15, 31])
def test_median_u8_any_window(k):
    import cv2

    img = (RNG.random((20, 37)) * 255).astype(np.uint8)  # k = 31 is wider than the image
    _same(K.median_u8(img, k), R.median_u8(img, k))
    if k <= 15:
        _same(K.median_u8(img, k), cv2.medianBlur(img, k) if k > 1 else img)


def test_kernels_keep_float32():
    assert K.min_channels_affine(IMG, F3(1, 1, 1), F3(0, 0, 0)).dtype == np.float32
    one, zero = np.float32(1), np.float32(0)
    assert K.affine_clip(MAP, zero, one, zero, one).dtype == np.float32
    assert K.outer_scale(MAP, F3(1, 2, 3)).shape == MAP.shape + (3,)


@pytest.mark.parametrize("variant", ["paper", "released"])
def test_ulad_and_ais_references(variant):
    """The twins of the lead's ULAD/AIS priors (used by the bench): AD exact; the L* channel of
    the paper's AIS within OpenCV's tabulated-gamma error (~2e-3)."""
    from uwprior.priors import ulad

    img = np.ascontiguousarray(RNG.random((40, 52, 3)).astype(np.float32) * 0.8 + 0.1)
    _same(ulad.ulad(img, variant=variant).depth, R.ulad(img, variant=variant).depth)
    fast, ref = ulad.ais(img, variant=variant), R.ais(img, variant=variant)
    ad = 0 if variant == "paper" else 1
    _same(fast[..., ad], ref[..., ad])
    np.testing.assert_allclose(fast, ref, atol=5e-3)
    _same(ulad.ais_prior(img, variant=variant).depth, R.ais_prior(img, variant=variant).depth)


def test_nan_keys_are_refused_not_read_out_of_bounds():
    from uwprior import background as bg

    img = np.random.default_rng(0).random((40, 40, 3)).astype(np.float32)
    key = img.mean(2)
    key[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        bg.top_fraction(key, 0.01)
    # the kernel itself never returns an index it did not set
    idx = K.indices_by_threshold(key.ravel(), np.float32(np.nan), 16, True)
    assert idx.size < 16 and np.all((idx >= 0) & (idx < key.size))
    bad = img.copy()
    bad[3, 3] = np.nan
    for call in (lambda: bg.dark_channel_top(bad, patch=3), lambda: bg.quadtree(bad),
                 lambda: bg.brightest_pixel(bad), lambda: bg.dark_channel(bad, patch=3)):
        with pytest.raises(InputError, match="NaN"):
            call()
    with pytest.raises(InputError, match="indices"):
        bg.mean_of(img, np.array([0, 40 * 40], np.int64))


def test_quadtree_ties_between_flat_quadrants_go_top_left():
    # four constant quadrants: every variance is 0 (up to the rounding of a one-pass sum), so the
    # documented tie rule decides, in the kernel as in the reference
    key = np.empty((64, 64), np.float32)
    key[:32, :32], key[:32, 32:], key[32:, :32], key[32:, 32:] = 0.7, 0.3, 0.9, 0.1
    for largest in (False, True):
        np.testing.assert_array_equal(K.quadtree_region(key, 16, True, largest), [0, 16, 0, 16])
        np.testing.assert_array_equal(R.quadtree_region(key, 16, True, largest), [0, 16, 0, 16])


def test_median_filter_of_gdcp_takes_odd_patches_only():
    from uwprior.priors.gdcp import transmission_filter

    raw = np.random.default_rng(1).random((20, 21)).astype(np.float32)
    with pytest.raises(InputError, match="odd"):
        transmission_filter(raw, 4)
    np.testing.assert_allclose(transmission_filter(raw, 3),
                               R.median_u8(R.quantize_u8(raw), 3) / 255.0, rtol=1e-6)


def test_linear_fit_treats_x_constant_to_rounding_alike_in_kernel_and_reference():
    x = (0.5 + 1e-7 * np.random.default_rng(3).random((12, 9))).astype(np.float32)
    img = np.random.default_rng(4).random((12, 9, 3)).astype(np.float32)
    np.testing.assert_allclose(K.linear_fit_channels(x, img), R.linear_fit_channels(x, img), atol=1e-6)
