"""MIP (uwprior.priors.mip) against rendered scenes, its reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import mip


@pytest.mark.parametrize("kind,seed", [("grey", 0), ("grey", 1), ("dark", 0)])
def test_mip_ranks_depth_where_red_is_present(kind, seed):
    img, d, B = scene(kind, seed=seed)
    res = mip.mip(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    # MIP is blocky (patch maxima) and noisy in the far range where red is gone: a looser bar
    assert spearman(res.depth, d) >= 0.75
    t = res.transmission
    assert np.all(t > 0) and np.all(t <= 1) and t.max() == pytest.approx(1.0)
    assert spearman(t, d) <= -0.75
    # background light: the pixel of least transmission, i.e. the farthest water
    np.testing.assert_allclose(res.background, B, atol=0.07)
    assert res.extras["mip_difference"].shape == SHAPE


def test_mip_fails_without_red_in_the_scene():
    # With J_R = 0 the red channel only carries backscatter, which *grows* with range.
    img, d, _ = scene("no_red")
    assert spearman(mip.mip(img).depth, d) < 0.0


def test_mip_difference_definition():
    img, _, _ = scene("grey")
    D = mip.mip_difference(img, patch=5)
    ref, _ = reference._mip_difference(img, 5)
    np.testing.assert_array_equal(D, ref)
    assert D.min() >= -1 and D.max() <= 1


@pytest.mark.parametrize("kind", ["grey", "no_red"])
@pytest.mark.parametrize("opts", [{}, {"patch": 9, "t_min": 0.2}])
def test_fast_equals_reference(kind, opts):
    img, _, _ = scene(kind, seed=5)
    fast, ref = mip.mip(img, smooth=None, **opts), reference.mip(img, smooth=None, **opts)
    np.testing.assert_allclose(fast.depth, ref.depth, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(fast.transmission, ref.transmission, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(fast.background, ref.background)
    np.testing.assert_array_equal(fast.extras["mip_difference"], ref.extras["mip_difference"])
    if opts:
        assert fast.transmission.min() >= 0.2 - 1e-7


def test_refined_equals_reference():
    img, d, _ = scene("grey", seed=2)
    fast, ref = mip.mip(img, smooth="fast"), reference.mip(img, smooth="fast")
    np.testing.assert_allclose(fast.depth, ref.depth, atol=1e-5)
    # r = 50 smooths most of a 64x96 frame away; the order must survive, not the detail
    assert spearman(fast.depth, d) >= 0.5


def test_integer_input_matches_float():
    img, _, _ = scene("grey", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    a, b = mip.mip(u8), mip.mip(u8.astype(np.float32) / np.float32(255))
    assert a.depth.dtype == np.float32 and a.transmission.dtype == np.float32
    np.testing.assert_array_equal(a.depth, b.depth)


@pytest.mark.parametrize("bad,needle", [
    (np.zeros((40, 10, 3), np.float32) + 0.5, "smaller than"),
    (np.zeros((32, 32, 3), np.float32), "all black"),
    (np.ones((32, 32, 3), np.uint8) * 255, "saturated"),
    (np.full((32, 32, 3), 0.3, np.float32), "one colour"),
])
def test_bad_images(bad, needle):
    with pytest.raises(InputError, match=needle):
        mip.mip(bad)


def test_bad_options():
    img, _, _ = scene("grey")
    with pytest.raises(InputError, match="t_min"):
        mip.mip(img, t_min=0.0)
    with pytest.raises(InputError, match="odd"):
        mip.mip(img, patch=0)
    with pytest.raises(InputError, match="smooth"):
        mip.mip(img, smooth="soft")


def test_no_nan_when_difference_spans_more_than_one():
    # A pure red patch next to a pure blue one: D spans [-1, 1], so t = D + 1 - max D reaches -1.
    img = np.zeros((32, 64, 3), np.float32)
    img[:, :32, 0] = 1.0
    img[:, 32:, 2] = 1.0
    res = mip.mip(img, patch=3)
    assert np.isfinite(res.depth).all() and res.transmission.min() > 0
