import numpy as np
import pytest
from scipy import ndimage
from scipy.stats import spearmanr

from conftest import OCEAN_B, OCEAN_BETA, smooth_depth, textured_radiance
from uwprior import estimate
from uwprior.errors import InputError
from uwprior.formation import render
from uwprior.priors.ulad import ais, ais_prior, attenuation_degree, ulad


def _ad_numpy(img, patch):
    """Plain NumPy/SciPy twin of Eq. (3): patch minima per channel, then the Euclidean RG/RB distance."""
    m = ndimage.minimum_filter(img, size=(patch, patch, 1), mode="reflect") if patch else img
    return np.sqrt((m[..., 0] - m[..., 1]) ** 2 + (m[..., 0] - m[..., 2]) ** 2)


@pytest.mark.parametrize("variant,patch", [("paper", 15), ("paper", 5), ("released", 0)])
def test_ad_matches_numpy(variant, patch):
    img = np.random.default_rng(0).uniform(size=(40, 50, 3)).astype(np.float32)
    got = attenuation_degree(img, patch=patch or 15, variant=variant)
    np.testing.assert_allclose(got, _ad_numpy(img, patch), atol=1e-6)


def test_ad_ranks_depth_in_ocean_water(ocean_scene):
    I, d, _ = ocean_scene
    res = estimate(I, "ulad")
    assert res.depth.shape == d.shape and res.depth.dtype == np.float32
    assert spearmanr(res.depth.ravel(), d.ravel()).statistic > 0.9


def test_ad_fails_where_no_colour_shift():
    # grey water (equal beta, grey B): no attenuation difference, AD carries no depth
    h, w = 64, 96
    d = smooth_depth(h, w)
    J = textured_radiance(h, w)
    I = render(J, d, [0.2, 0.2, 0.2], [0.4, 0.4, 0.4])
    ad = ulad(I).depth
    rho = 0.0 if np.ptp(ad) < 1e-6 else spearmanr(ad.ravel(), d.ravel()).statistic
    assert abs(rho) < 0.3  # constant AD (rho undefined) or no rank information


def test_ais_channels():
    rng = np.random.default_rng(3)
    img = rng.uniform(size=(32, 33, 3)).astype(np.float32)
    a = ais(img)
    assert a.shape == (32, 33, 3) and a.dtype == np.float32
    np.testing.assert_allclose(a[..., 0], _ad_numpy(img, 15), atol=1e-6)
    assert 0 <= a[..., 1].min() and a[..., 1].max() <= 1.0 + 1e-5
    assert a[..., 2].min() == 0 and a[..., 2].max() == pytest.approx(1.0)
    r = ais(img, variant="released")
    np.testing.assert_allclose(r[..., 1], _ad_numpy(img, 0), atol=1e-6)
    gray = img @ np.array([0.2989, 0.5870, 0.1140], np.float32)
    np.testing.assert_allclose(r[..., 2], gray, atol=1e-6)
    res = estimate(img, "ais")
    np.testing.assert_array_equal(res.depth, a[..., 0])


def test_ulad_bad_input():
    with pytest.raises(InputError, match="smaller than"):
        ulad(np.zeros((10, 10, 3), np.float32), patch=15)
    with pytest.raises(InputError, match="variant"):
        ulad(np.random.default_rng(0).random((20, 20, 3), np.float32), variant="nope")
    # the same input check as every other prior (uwprior.io.check_contrast)
    for fn in (ulad, ais_prior):
        with pytest.raises(InputError, match="all black"):
            fn(np.zeros((20, 20, 3), np.float32))
    with pytest.raises(InputError, match="gray"):
        estimate(np.zeros((20, 20), np.float32), "ulad")
    with pytest.raises(InputError, match="unknown method"):
        estimate(np.zeros((20, 20, 3), np.float32), "nope")
