"""GDCP (uwprior.priors.gdcp) against rendered scenes, its reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import gdcp


@pytest.mark.parametrize("kind,seed", [("dark", 0), ("grey", 1), ("bright", 2)])
def test_gdcp_ranks_depth_and_finds_ambient_light(kind, seed):
    # GDCP adapts the dark channel per channel, so even the bright scene (where DCP and UDCP
    # invert) is read correctly.
    img, d, B = scene(kind, seed=seed)
    res = gdcp.gdcp(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    assert spearman(res.depth, d) >= 0.9
    t = res.transmission
    assert np.all(t >= 0.2 - 1e-6) and np.all(t <= 1)
    assert spearman(t, d) <= -0.9
    np.testing.assert_allclose(res.background, B, atol=0.03)
    assert spearman(res.extras["generalized_dark_channel"], d) >= 0.5


def test_gdcp_degrades_when_the_scene_looks_like_water():
    img, d, _ = scene("like_water")
    ref_img, ref_d, _ = scene("grey")
    assert spearman(gdcp.gdcp(img).depth, d) < 0.9 <= spearman(gdcp.gdcp(ref_img).depth, ref_d)


def test_rescale_range_keeps_order_when_t_is_small():
    assert gdcp.rescale_range(np.array([[0.1, 0.6]], np.float32), 0.2) == (0.2, pytest.approx(0.6))
    lo, hi = gdcp.rescale_range(np.array([[0.01, 0.1]], np.float32), 0.2)
    assert lo == pytest.approx(0.02) and hi == pytest.approx(0.1)
    assert gdcp.rescale_range(np.zeros((2, 2), np.float32), 0.2) == (0.2, 0.2)


def test_transmission_filter_median_matches_scipy():
    from scipy import ndimage as ndi

    rng = np.random.default_rng(0)
    raw = rng.random((40, 50)).astype(np.float32)
    q = np.rint(raw * 255).astype(np.uint8)
    expect = ndi.median_filter(q, size=15, mode="nearest").astype(np.float32) * np.float32(1 / 255)
    np.testing.assert_array_equal(gdcp.transmission_filter(raw, 15), expect)
    mx = gdcp.transmission_filter(raw, 15, "max")
    np.testing.assert_array_equal(mx, ndi.maximum_filter(raw, 15, mode="reflect"))


@pytest.mark.parametrize("kind", ["dark", "bright", "like_water"])
@pytest.mark.parametrize("opts", [{}, {"trans_filter": "max", "patch": 9}])
def test_fast_equals_reference(kind, opts):
    img, _, _ = scene(kind, seed=3)
    fast, ref = gdcp.gdcp(img, smooth=None, **opts), reference.gdcp(img, smooth=None, **opts)
    np.testing.assert_allclose(fast.depth, ref.depth, atol=2e-6)
    np.testing.assert_allclose(fast.transmission, ref.transmission, atol=2e-6)
    np.testing.assert_allclose(fast.background, ref.background, atol=1e-6)
    np.testing.assert_allclose(fast.extras["fit"], ref.extras["fit"], atol=1e-5)
    np.testing.assert_allclose(fast.extras["gradient"], ref.extras["gradient"], atol=1e-5)


def test_refined_equals_reference():
    img, _, _ = scene("dark", seed=2)
    np.testing.assert_allclose(gdcp.gdcp(img, smooth="fast").depth,
                               reference.gdcp(img, smooth="fast").depth, atol=1e-5)


def test_integer_input_and_bad_input():
    img, _, _ = scene("grey", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    assert gdcp.gdcp(u8).depth.dtype == np.float32
    for bad, needle in [(np.zeros((14, 40, 3), np.float32) + 0.2, "smaller than"),
                        (np.ones((32, 32, 3), np.float32), "saturated"),
                        (np.full((32, 32, 3), (0.2, 0.4, 0.1), np.float32), "one colour")]:
        with pytest.raises(InputError, match=needle):
            gdcp.gdcp(bad)
    with pytest.raises(InputError, match="trans_filter"):
        gdcp.gdcp(img, trans_filter="mean")
    with pytest.raises(InputError, match="t0"):
        gdcp.gdcp(img, t0=1.0)


def test_no_nan_on_extreme_images():
    rng = np.random.default_rng(2)
    flat_grad = np.zeros((32, 48, 3), np.float32)
    flat_grad[:, :24] = (0.2, 0.5, 0.6)  # two flat halves: one edge, gradient map nearly constant
    flat_grad[:, 24:] = (0.1, 0.4, 0.5)
    dim = (2e-3 * rng.random((32, 48, 3))).astype(np.float32)
    for img in (flat_grad, dim):
        res = gdcp.gdcp(img)
        assert np.isfinite(res.depth).all() and res.transmission.min() > 0
