import numpy as np
import pytest
from scipy.stats import spearmanr

from conftest import OCEAN_B, OCEAN_BETA, smooth_depth, textured_radiance
from uwprior.errors import InputError
from uwprior.formation import beta_check, dark_pixels, render, render_revised, restore, transmission


def test_transmission_range_and_monotone():
    d = np.linspace(0, 30, 50, dtype=np.float32)[None, :]
    t = transmission(d, OCEAN_BETA)
    assert t.shape == (1, 50, 3)
    assert np.all(t > 0) and np.all(t <= 1) and np.all(t[0, 0] == 1)
    assert np.all(np.diff(t[0], axis=0) < 0)
    assert np.all(t[0, 10:, 0] < t[0, 10:, 1])  # red attenuated most
    with pytest.raises(InputError, match="NaN"):
        transmission(np.array([[np.nan]]), 0.1)
    with pytest.raises(InputError, match=">= 0"):
        transmission(np.array([[-1.0]]), 0.1)


def test_render_limits_and_restore():
    h, w = 16, 20
    J = textured_radiance(h, w)
    near = render(J, np.zeros((h, w), np.float32), OCEAN_BETA, OCEAN_B)
    np.testing.assert_allclose(near, J, atol=1e-6)  # d = 0: no water
    far = render(J, np.full((h, w), 200.0, np.float32), OCEAN_BETA, OCEAN_B)
    np.testing.assert_allclose(far, np.broadcast_to(OCEAN_B, far.shape), atol=1e-5)  # d -> inf: I -> B
    d = smooth_depth(h, w, far=6.0)
    I = render(J, d, OCEAN_BETA, OCEAN_B)
    t = transmission(d, OCEAN_BETA)
    np.testing.assert_allclose(restore(I, t, OCEAN_B, t_min=1e-3), J, atol=1e-4)


def test_revised_model_reduces_to_simple_when_betas_equal():
    h, w = 8, 9
    J = textured_radiance(h, w)
    d = smooth_depth(h, w)
    np.testing.assert_allclose(render_revised(J, d, OCEAN_BETA, OCEAN_BETA, OCEAN_B),
                               render(J, d, OCEAN_BETA, OCEAN_B), atol=1e-6)
    # backscatter saturating faster than the signal decays brightens the image
    assert render_revised(J, d, OCEAN_BETA, OCEAN_BETA * 3, OCEAN_B).mean() > render(J, d, OCEAN_BETA, OCEAN_B).mean()


def test_dark_pixels_skip_the_darkest():
    img = np.linspace(0.01, 1, 10000, dtype=np.float32).reshape(100, 100)[..., None].repeat(3, 2)
    idx = dark_pixels(img, discard=0.0005, fraction=0.001)
    np.testing.assert_array_equal(np.sort(idx), np.arange(5, 15))  # 5 skipped, next 10 taken


def _shadowed_scene(beta, B, h=96, w=128, seed=0):
    d = smooth_depth(h, w, seed=seed)
    J = textured_radiance(h, w, seed=seed, dark_every=6)
    return render(J, d, beta, B), d


def test_beta_check_ocean_image_and_true_depth():
    I, d = _shadowed_scene(OCEAN_BETA, OCEAN_B)
    bc = beta_check(I, d)
    # B from the farthest 0.1 % (Eq. 8): those pixels still hold some signal at 10 m, hence 0.04
    np.testing.assert_allclose(bc.background, OCEAN_B, atol=0.04)
    assert bc.violation_fraction < 0.05
    # delta beta recovered: beta_G - beta_R and beta_B - beta_R, 1/m
    np.testing.assert_allclose(bc.delta_beta, OCEAN_BETA[1:] - OCEAN_BETA[0], atol=0.06)
    assert bc.depth_agreement > 0.8


def test_beta_check_flags_violating_water():
    # "red water": blue attenuated most, the attenuation ordering of Eq. (8) is broken
    I, d = _shadowed_scene(OCEAN_BETA[::-1].copy(), OCEAN_B[::-1].copy())
    bc = beta_check(I, d)
    assert bc.violation_fraction > 0.9
    assert bc.violation_map.sum() == int(round(bc.violation_fraction * bc.dark_index.size))


def test_beta_check_disagrees_with_inverted_depth():
    I, d = _shadowed_scene(OCEAN_BETA, OCEAN_B)
    good = beta_check(I, d)
    bad = beta_check(I, d.max() + d.min() - d)
    # B taken from the nearest pixels cannot explain the dark pixels: nearly all violate
    assert good.violation_fraction < 0.05 and bad.violation_fraction > 0.9
    assert good.depth_agreement > 0.8 and not bad.depth_agreement > 0.5


def test_beta_check_bad_input():
    I, d = _shadowed_scene(OCEAN_BETA, OCEAN_B, h=20, w=20)
    d2 = d.copy()
    d2[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        beta_check(I, d2)
    with pytest.raises(InputError, match="constant"):
        beta_check(np.zeros_like(I), d)
    with pytest.raises(InputError, match="shape"):
        beta_check(I, d[:10])
    valid = np.zeros(d.shape, bool)
    with pytest.raises(InputError, match="no valid"):
        beta_check(I, d, valid=valid)
