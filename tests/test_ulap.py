"""ULAP (uwprior.priors.ulap) against rendered scenes, its reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import ulap


@pytest.mark.parametrize("kind,seed", [("grey", 0), ("grey", 1), ("dark", 2)])
def test_ulap_ranks_depth_and_finds_background(kind, seed):
    img, d, B = scene(kind, seed=seed)
    res = ulap.ulap(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    assert 0.0 <= res.depth.min() and res.depth.max() <= 1.0
    assert spearman(res.depth, d) >= 0.85
    np.testing.assert_allclose(res.background, B, atol=0.04)
    t = res.transmission
    assert t.shape == SHAPE + (3,) and t.dtype == np.float32
    assert np.all(t > 0) and np.all(t <= 1)
    for c in range(3):
        assert spearman(t[..., c], d) <= -0.85
    # red is attenuated most: Nrer_R < Nrer_G < Nrer_B
    assert np.all(t[..., 0] <= t[..., 1]) and np.all(t[..., 1] <= t[..., 2])
    d0 = float(res.extras["d_0"])
    assert 0.0 <= d0 <= 1.0
    np.testing.assert_allclose(res.extras["d_f"], 8.0 * (res.depth + d0), rtol=1e-5)


def test_linear_model_coefficients():
    img, _, _ = scene("dark")
    d = ulap.linear_depth(img)
    expect = 0.51157954 + 0.50516165 * img[..., 1:].max(axis=2) - 0.90511117 * img[..., 0]
    np.testing.assert_allclose(d, expect, atol=1e-6)


def test_ulap_degrades_without_red():
    img, d, _ = scene("no_red")
    assert spearman(ulap.ulap(img).depth, d) < 0.7


def test_tail_stretch_matches_numpy_quantile():
    rng = np.random.default_rng(0)
    for shape in [(64, 96), (7, 5), (480, 3)]:
        m = rng.normal(size=shape).astype(np.float32)
        lo, hi = np.quantile(m, [0.0005, 0.9995])
        expect = np.clip((m - lo) / (hi - lo), 0, 1)
        np.testing.assert_allclose(ulap.tail_stretch(m), expect, atol=1e-6)
    assert not ulap.tail_stretch(np.ones((4, 4), np.float32)).any()


def test_nearest_point():
    img = np.full((8, 8, 3), 0.5, np.float32)
    B = np.array([0.1, 0.5, 0.5], np.float32)
    assert ulap.nearest_point(img, B) == pytest.approx(1 - 0.4 / 0.9)
    assert ulap.nearest_point(np.broadcast_to(B, (8, 8, 3)), B) == pytest.approx(1.0)


@pytest.mark.parametrize("kind", ["grey", "no_red"])
@pytest.mark.parametrize("refine", [None, "fast"])
def test_fast_equals_reference(kind, refine):
    img, _, _ = scene(kind, seed=3)
    fast, ref = ulap.ulap(img, smooth=refine), reference.ulap(img, smooth=refine)
    np.testing.assert_allclose(fast.depth, ref.depth, atol=2e-6)
    np.testing.assert_allclose(fast.transmission, ref.transmission, atol=2e-6)
    np.testing.assert_array_equal(fast.background, ref.background)
    np.testing.assert_allclose(fast.extras["d_f"], ref.extras["d_f"], atol=2e-5)


def test_integer_input_and_bad_input():
    img, _, _ = scene("grey", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    a = ulap.ulap(u8)
    assert a.depth.dtype == np.float32 and a.transmission.dtype == np.float32
    for bad, needle in [(np.zeros((8, 40, 3), np.float32) + 0.2, "smaller than"),
                        (np.zeros((32, 32, 3), np.uint16), "all black"),
                        (np.full((32, 32, 3), 0.7, np.float32), "one colour")]:
        with pytest.raises(InputError, match=needle):
            ulap.ulap(bad)
    with pytest.raises(InputError, match="tail"):
        ulap.ulap(img, tail=0.6)
    with pytest.raises(InputError, match="d_inf"):
        ulap.ulap(img, d_inf=-1)


def test_no_nan_on_extreme_images():
    rng = np.random.default_rng(1)
    red_only = np.zeros((32, 48, 3), np.float32)
    red_only[..., 0] = rng.random((32, 48))
    white_b = rng.random((32, 48, 3)).astype(np.float32)
    white_b[:4] = 1.0  # saturated water: B = 1 in every channel
    for img in (red_only, white_b):
        res = ulap.ulap(img)
        assert np.isfinite(res.depth).all() and np.isfinite(res.transmission).all()
