"""IBLA (uwprior.priors.ibla) against rendered scenes, its reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import ibla


@pytest.mark.parametrize("kind,seed", [("grey", 0), ("dark", 1), ("grey", 2)])
def test_ibla_ranks_depth_and_finds_background(kind, seed):
    img, d, B = scene(kind, seed=seed)
    res = ibla.ibla(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    assert 0.0 <= res.depth.min() and res.depth.max() <= 1.0
    assert spearman(res.depth, d) >= 0.95
    np.testing.assert_allclose(res.background, B, atol=0.03)
    assert res.extras["bl_candidates"].shape == (3, 3)
    t = res.transmission
    assert t.shape == SHAPE + (3,) and np.all(t > 0) and np.all(t <= 1)
    for c in range(3):
        assert spearman(t[..., c], d) <= -0.95
    # blue water: red attenuates fastest (beta_R largest) under the Zhao et al. ratio
    assert np.all(t[..., 0] <= t[..., 2])


def test_blurriness_is_high_where_sharp():
    rng = np.random.default_rng(0)
    tex = rng.random((64, 96)).astype(np.float32)
    img = np.repeat(tex[..., None], 3, axis=2)
    img[:, 48:] = 0.5 + 0.02 * tex[:, 48:, None]  # right half: almost flat (blurred, far-looking)
    P = ibla.blurriness(img, patch=5)
    assert P[:, 5:40].mean() > 5 * P[:, 60:].mean()


def test_ibla_degrades_when_the_scene_looks_like_water():
    img, d, _ = scene("like_water")
    assert spearman(ibla.ibla(img).depth, d) < 0.93


def test_gaussian_kernel_and_coefficients():
    k = ibla.gaussian_kernel(9)
    assert k.size == 9 and k.sum() == pytest.approx(1.0) and k[4] == k.max()
    beta = ibla.transmission_coefficients(np.array([0.05, 0.7, 0.8]), 1 / 7)
    assert beta[0] == pytest.approx(1 / 7)
    # beta_k / beta_R = B_R (m l_k + i) / (B_k (m l_R + i)), Zhao et al. 2015
    ratio = (0.05 * (-0.00113 * 450 + 1.62517)) / (0.8 * (-0.00113 * 620 + 1.62517))
    assert beta[2] == pytest.approx(ratio / 7)


@pytest.mark.parametrize("kind", ["grey", "bright"])
@pytest.mark.parametrize("refine", [None, "fast"])
def test_fast_equals_reference(kind, refine):
    img, _, _ = scene(kind, seed=3)
    fast, ref = ibla.ibla(img, smooth=refine), reference.ibla(img, smooth=refine)
    np.testing.assert_allclose(fast.depth, ref.depth, atol=2e-6)
    np.testing.assert_allclose(fast.transmission, ref.transmission, atol=2e-6)
    np.testing.assert_allclose(fast.background, ref.background, atol=1e-6)
    np.testing.assert_allclose(fast.extras["blurriness"], ref.extras["blurriness"], atol=1e-6)
    np.testing.assert_allclose(fast.extras["bl_candidates"], ref.extras["bl_candidates"], atol=1e-6)


def test_integer_input_and_bad_input():
    img, _, _ = scene("grey", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    assert ibla.ibla(u8).depth.dtype == np.float32
    for bad, needle in [(np.zeros((14, 40, 3), np.float32) + 0.2, "smaller than"),
                        (np.zeros((32, 32, 3), np.float32), "all black"),
                        (np.full((32, 32, 3), 0.9, np.float32), "one colour")]:
        with pytest.raises(InputError, match=needle):
            ibla.ibla(bad)
    with pytest.raises(InputError, match="beta_r"):
        ibla.ibla(img, beta_r=0)


def test_no_nan_on_extreme_images():
    rng = np.random.default_rng(3)
    no_green_blue = np.zeros((32, 48, 3), np.float32)
    no_green_blue[..., 0] = rng.random((32, 48))
    tiny = np.zeros((15, 15, 3), np.float32)
    tiny[7, 7] = 0.5
    for img in (no_green_blue, tiny):
        res = ibla.ibla(img)
        assert np.isfinite(res.depth).all() and np.isfinite(res.transmission).all()
        assert np.isfinite(res.background).all()
