import numpy as np
import pytest

from conftest import OCEAN_B, OCEAN_BETA, smooth_depth, textured_radiance
from uwprior.errors import InputError
from uwprior.formation import render, render_revised, restore, transmission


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


def test_check_names_stay_importable_from_formation():
    import uwprior.attenuation as att
    import uwprior.formation as fm

    assert fm.beta_check is att.beta_check and fm.dark_pixels is att.dark_pixels


def test_revised_model_reduces_to_simple_when_betas_equal():
    h, w = 8, 9
    J = textured_radiance(h, w)
    d = smooth_depth(h, w)
    np.testing.assert_allclose(render_revised(J, d, OCEAN_BETA, OCEAN_BETA, OCEAN_B),
                               render(J, d, OCEAN_BETA, OCEAN_B), atol=1e-6)
    # backscatter saturating faster than the signal decays brightens the image
    assert render_revised(J, d, OCEAN_BETA, OCEAN_BETA * 3, OCEAN_B).mean() > render(J, d, OCEAN_BETA, OCEAN_B).mean()
