"""DCP and UDCP (uwprior.priors.dark) against rendered scenes, their reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import dark

# DCP is a haze model: about equal attenuation in R, G, B (red would saturate its dark channel).
HAZE_BETA = (0.5, 0.35, 0.3)


def _check_transmission(res, depth, max_rho=-0.9):
    t = res.transmission
    assert t.dtype == np.float32 and t.shape == SHAPE
    assert np.all(t > 0) and np.all(t <= 1)
    assert spearman(t, depth) <= max_rho  # high t = near


@pytest.mark.parametrize("seed", [0, 1])
def test_dcp_ranks_depth_and_finds_background(seed):
    img, d, B = scene("dark", beta=HAZE_BETA, seed=seed)
    res = dark.dcp(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    assert spearman(res.depth, d) >= 0.9
    _check_transmission(res, d)
    np.testing.assert_allclose(res.background, B, atol=0.05)
    assert np.isfinite(res.depth).all()


@pytest.mark.parametrize("seed", [0, 1])
def test_udcp_ranks_depth_and_finds_background(seed):
    img, d, B = scene("dark", seed=seed)
    res = dark.udcp(img)
    assert spearman(res.depth, d) >= 0.95
    _check_transmission(res, d)
    np.testing.assert_allclose(res.background, B, atol=0.03)
    # the paper's clip to [0.1, 0.9] keeps the order but ties the nearest pixels
    clipped = dark.udcp(img, t_range=(0.1, 0.9))
    assert clipped.transmission.max() <= 0.9 + 1e-6
    assert spearman(clipped.depth, d) >= 0.9


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
def test_dark_channel_priors_fail_without_dark_pixels(fn):
    # A bright scene (no J ~ 0 anywhere) breaks the assumption: near pixels look hazier than far.
    img, d, _ = scene("bright", beta=HAZE_BETA if fn is dark.dcp else (0.9, 0.45, 0.35))
    assert spearman(fn(img).depth, d) < 0.0


def test_dcp_brightest_pixel_option():
    img, d, B = scene("dark", beta=HAZE_BETA)
    res = dark.dcp(img, select="brightest")
    np.testing.assert_allclose(res.background, B, atol=0.05)
    assert res.params["select"] == "brightest"


@pytest.mark.parametrize("kind", ["dark", "grey"])
@pytest.mark.parametrize("name,opts", [("dcp", {}), ("dcp", {"select": "brightest", "patch": 7}),
                                       ("udcp", {}), ("udcp", {"t_range": (0.1, 0.9)})])
def test_fast_equals_reference(kind, name, opts):
    img, _, _ = scene(kind, seed=3)
    fast = getattr(dark, name)(img, smooth=None, **opts)
    ref = getattr(reference, name)(img, smooth=None, **opts)
    np.testing.assert_allclose(fast.depth, ref.depth, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(fast.transmission, ref.transmission, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(fast.background, ref.background, atol=1e-6)
    for key in ("dark_channel", "dark_channel_normalised"):
        np.testing.assert_allclose(fast.extras[key], ref.extras[key], atol=1e-6)


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
@pytest.mark.parametrize("refine", ["fast", "guided"])
def test_refined_equals_reference_and_keeps_order(fn, refine):
    img, d, _ = scene("dark", seed=2)
    fast = fn(img, smooth=refine)
    ref = getattr(reference, fn.__name__)(img, smooth=refine)
    np.testing.assert_allclose(fast.depth, ref.depth, atol=1e-5)
    assert spearman(fast.depth, d) >= 0.8
    assert fast.params["smooth"] == refine


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
def test_integer_inputs_match_float(fn):
    img, _, _ = scene("dark", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    a = fn(u8)
    b = fn(u8.astype(np.float64) / 255.0)
    assert a.depth.dtype == np.float32 and a.transmission.dtype == np.float32
    assert a.background.dtype == np.float32
    np.testing.assert_allclose(a.depth, b.depth, atol=1e-5)
    u16 = (img * 65535).astype(np.uint16)
    assert fn(u16).depth.dtype == np.float32


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
@pytest.mark.parametrize("bad,needle", [
    (np.zeros((10, 40, 3), np.float32) + 0.5, "smaller than"),
    (np.zeros((32, 32, 3), np.float32), "all black"),
    (np.ones((32, 32, 3), np.float32), "saturated"),
    (np.full((32, 32, 3), (0.1, 0.5, 0.6), np.float32), "one colour"),
    (np.full((32, 32), 0.5, np.float32), "gray"),
])
def test_bad_images(fn, bad, needle):
    with pytest.raises(InputError, match=needle):
        fn(bad)


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
def test_bad_values_and_options(fn):
    img, _, _ = scene("dark")
    nan = img.copy()
    nan[3, 4, 1] = np.nan
    with pytest.raises(InputError, match="NaN"):
        fn(nan)
    with pytest.raises(InputError, match="odd"):
        fn(img, patch=14)
    with pytest.raises(InputError, match="omega"):
        fn(img, omega=1.5)
    with pytest.raises(InputError, match="smooth"):
        fn(img, smooth="bilateral")
    with pytest.raises(InputError, match="fraction"):
        fn(img, fraction=0.0)


def test_udcp_bad_t_range():
    img, _, _ = scene("dark")
    for bad in [(0.0, 0.9), (0.5, 0.4), (0.1,), "x"]:
        with pytest.raises(InputError, match="t_range"):
            dark.udcp(img, t_range=bad)


@pytest.mark.parametrize("fn", [dark.dcp, dark.udcp])
def test_no_nan_on_extreme_images(fn):
    rng = np.random.default_rng(0)
    # one channel without any light (A_c = 0), a nearly black frame, a single bright pixel
    no_blue = rng.random((32, 48, 3)).astype(np.float32)
    no_blue[..., 2] = 0.0
    dim = (1e-3 * rng.random((32, 48, 3))).astype(np.float32)
    spot = np.zeros((32, 48, 3), np.float32)
    spot[5, 7] = 1.0
    for img in (no_blue, dim, spot):
        res = fn(img)
        for m in (res.depth, res.transmission, res.background):
            assert np.isfinite(m).all()
