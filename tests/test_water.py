"""Tests for uwprior.water: the Jerlov table, B_inf, custom water, sampling."""

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.formation import render
from uwprior.water import (JERLOV_TYPES, OCEANIC_TYPES, custom, get_water, jerlov, sample_water)


@pytest.mark.parametrize("name", JERLOV_TYPES)
def test_transmission_in_unit_interval_and_decreasing(name):
    w = jerlov(name)
    d = np.linspace(0.0, 30.0, 61)
    t = w.transmission(d)
    assert t.shape == (61, 3)
    assert np.all(t > 0) and np.all(t <= 1)
    assert np.all(t[0] == 1)
    assert np.all(np.diff(t, axis=0) < 0)


@pytest.mark.parametrize("name", OCEANIC_TYPES + ("1C", "3C"))
def test_red_attenuated_most_in_ocean_types(name):
    b = jerlov(name).beta
    assert b[0] > b[1] and b[0] > b[2]


def test_turbid_coastal_blue_attenuated_most():
    # yellow substance in 5C-9C absorbs blue (Jerlov 1976 Table XXVII at 450 vs 650 nm)
    for name in ("5C", "7C", "9C"):
        b = jerlov(name).beta
        assert b[2] == b.max()


def test_attenuation_grows_with_type_number():
    greens = [jerlov(n).beta[1] for n in JERLOV_TYPES]
    assert np.all(np.diff(greens) > 0)


@pytest.mark.parametrize("name", ["I", "III", "3C", "9C"])
def test_image_tends_to_background_at_infinite_range(name):
    w = jerlov(name)
    J = np.random.default_rng(0).uniform(0, 1, (4, 5, 3)).astype(np.float32)
    far = np.full((4, 5), 200.0 / w.beta.min(), np.float32)
    I = render(J, far, w.beta, w.B_inf)
    np.testing.assert_allclose(I, np.broadcast_to(w.B_inf, I.shape), atol=1e-6)
    near = render(J, np.zeros((4, 5), np.float32), w.beta, w.B_inf)
    np.testing.assert_allclose(near, J, atol=1e-6)


def test_background_colour_and_range():
    for name in JERLOV_TYPES:
        B = jerlov(name, light_depth_m=5.0, brightness=0.6).B_inf
        assert B.max() == pytest.approx(0.6, abs=1e-6) and B.min() > 0
    # the least attenuated channel is the colour of the water
    assert np.argmax(jerlov("I").B_inf) == 2
    assert np.argmax(jerlov("1C").B_inf) == 1


def test_revised_backscatter_flatter():
    w = jerlov("III", flatten=0.5)
    assert np.ptp(w.beta_b) < np.ptp(w.beta)
    assert w.beta_b.mean() == pytest.approx(w.beta.mean(), rel=1e-6)


def test_names_and_errors():
    assert jerlov("c3").name == "3C" and jerlov("ia").name == "IA"
    with pytest.raises(InputError, match="unknown water type"):
        jerlov("IV")
    with pytest.raises(InputError):
        custom([0.1, -0.2, 0.3], 0.3)
    with pytest.raises(InputError):
        custom(0.1, [0.2, 1.5, 0.1])
    with pytest.raises(InputError):
        custom([0.1, 0.2], 0.1)
    w = get_water({"beta": [0.4, 0.1, 0.05], "B_inf": [0.1, 0.3, 0.4]})
    assert w.name == "custom" and np.allclose(w.beta_b, w.beta)


def test_sampling_reproducible_and_scaled_to_scene():
    a = sample_water(np.random.default_rng(3)).to_dict()
    b = sample_water(np.random.default_rng(3)).to_dict()
    assert a == b
    names = {sample_water(np.random.default_rng(s)).name for s in range(60)}
    assert len(names) >= 7
    for s in range(20):
        w = sample_water(np.random.default_rng(s), median_range_m=8.0)
        tau = w.beta.min() * 8.0
        scale = w.params["beta_scale"]
        assert 0.25 <= scale <= 2.0
        if 0.25 < scale < 2.0:
            assert 0.1 - 1e-6 <= tau <= 1.6 + 1e-6
        assert np.all(w.B_inf >= 0) and np.all(w.B_inf <= 1)
        # daylight keeps >= exp(-3) ~ 5 % in every channel (light depth capped at 3 / max beta)
        assert w.B_inf.min() / w.B_inf.max() >= np.exp(-3.0) - 1e-6
    named = sample_water(np.random.default_rng(0), "7C")
    assert named.name == "7C" and np.allclose(named.beta, jerlov("7C").beta)
