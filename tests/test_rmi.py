"""UDepth RMI (uwprior.priors.rmi) against rendered scenes, its reference, and bad input."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import SHAPE, scene, spearman

from uwprior import reference
from uwprior.errors import InputError
from uwprior.priors import rmi


def test_rmi_map_channels():
    img, _, _ = scene("dark")
    m = rmi.rmi_map(img)
    assert m.shape == SHAPE + (3,) and m.dtype == np.float32
    np.testing.assert_array_equal(m[..., 0], img[..., 0])
    np.testing.assert_array_equal(m[..., 1], np.maximum(img[..., 1], img[..., 2]))
    np.testing.assert_allclose(m[..., 2], img @ np.array([0.299, 0.587, 0.114]), atol=1e-6)


@pytest.mark.parametrize("kind,seed", [("grey", 0), ("grey", 1), ("dark", 0)])
def test_rmi_depth_is_larger_farther(kind, seed):
    img, d, _ = scene(kind, seed=seed)
    res = rmi.rmi(img)
    assert res.depth.dtype == np.float32 and res.depth.shape == SHAPE
    assert spearman(res.depth, d) >= 0.85
    # UDepth's own projection is high = near; depth is its complement
    p = res.extras["projection"]
    assert spearman(p, d) <= -0.85
    np.testing.assert_allclose(res.depth, 1.0 - p, atol=1e-6)
    p_ref = 0.46353632 + 0.49598983 * img[..., 0] - 0.38875134 * img[..., 1:].max(axis=2)
    np.testing.assert_allclose(p, p_ref, atol=1e-6)
    assert res.transmission is None and res.background is None


def test_rmi_degrades_without_red():
    img, d, _ = scene("no_red")
    assert spearman(rmi.rmi(img).depth, d) < 0.7


@pytest.mark.parametrize("refine", [None, "fast"])
def test_fast_equals_reference(refine):
    img, _, _ = scene("grey", seed=3)
    fast, ref = rmi.rmi(img, smooth=refine), reference.rmi(img, smooth=refine)
    np.testing.assert_allclose(fast.depth, ref.depth, atol=1e-6)
    np.testing.assert_array_equal(fast.extras["rmi"], ref.extras["rmi"])


def test_integer_input_and_bad_input():
    img, _, _ = scene("grey", seed=4)
    u8 = np.round(img * 255).astype(np.uint8)
    assert rmi.rmi(u8).depth.dtype == np.float32
    # per pixel: any size works, the patch option is accepted but unused
    assert rmi.rmi(u8[:5, :5], patch=15).depth.shape == (5, 5)
    for bad, needle in [(np.zeros((8, 8, 3), np.float32), "all black"),
                        (np.full((8, 8, 3), 0.4, np.float32), "one colour"),
                        (np.zeros((8, 8, 2), np.float32), "RGB")]:
        with pytest.raises(InputError, match=needle):
            rmi.rmi(bad)
    with pytest.raises(InputError, match="smooth"):
        rmi.rmi(img, smooth="x")
