"""Background-light estimators (uwprior.background) on rendered scenes and constructed images."""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import scene

from uwprior import _kernels
from uwprior import background as bg
from uwprior import reference
from uwprior.errors import InputError


def test_top_fraction_matches_kernel_and_reference():
    rng = np.random.default_rng(0)
    key = rng.integers(0, 50, (40, 60)).astype(np.float32)  # heavy ties
    for frac in (1e-3, 0.01, 0.5, 1.0):
        for largest in (True, False):
            idx = bg.top_fraction(key, frac, largest=largest)
            k = max(1, int(round(frac * key.size)))
            np.testing.assert_array_equal(idx, _kernels.top_k_indices(key.ravel(), k, largest))
            np.testing.assert_array_equal(idx, reference.top_fraction(key, frac, largest))
    with pytest.raises(InputError, match="fraction"):
        bg.top_fraction(key, 1.5)


def test_dark_channel_matches_reference():
    img, _, B = scene("dark", seed=1)
    for channels in [(0, 1, 2), (1, 2), (0,)]:
        for background in (None, B):
            np.testing.assert_array_equal(
                bg.dark_channel(img, patch=9, channels=channels, background=background),
                reference.dark_channel(img, 9, channels=channels, background=background))
    with pytest.raises(InputError, match="channels"):
        bg.dark_channel(img, channels=(3,))
    with pytest.raises(InputError, match="channels"):
        bg.dark_channel(img, channels=())
    with pytest.raises(InputError, match="background"):
        bg.dark_channel(img, background=(0.1, 0.2))


@pytest.mark.parametrize("select", ["mean", "brightest"])
def test_dark_channel_top_recovers_water(select):
    img, _, B = scene("dark")
    np.testing.assert_allclose(bg.dark_channel_top(img, channels=(1, 2), select=select), B, atol=0.03)
    dark = bg.dark_channel(img, channels=(1, 2))
    np.testing.assert_array_equal(
        bg.dark_channel_top(img, channels=(1, 2), select=select, dark=dark),
        bg.dark_channel_top(img, channels=(1, 2), select=select))
    with pytest.raises(InputError, match="shape"):
        bg.dark_channel_top(img, dark=dark[1:])
    with pytest.raises(InputError, match="select"):
        bg.dark_channel_top(img, select="median")


def test_brightest_pixel():
    img, d, B = scene("grey")
    flat = img.reshape(-1, 3)
    np.testing.assert_array_equal(bg.brightest_pixel(img), flat[np.argmax(flat.sum(axis=1))])


def _quadrants(values, noise):
    """A 64x64 image whose four 32x32 quadrants have colours ``values`` and texture ``noise``."""
    rng = np.random.default_rng(0)
    img = np.zeros((64, 64, 3), np.float32)
    for q, (col, amp) in enumerate(zip(values, noise)):
        r, c = divmod(q, 2)
        img[32 * r:32 * r + 32, 32 * c:32 * c + 32] = col + amp * rng.standard_normal((32, 32, 3))
    return np.clip(img, 0, 1).astype(np.float32)


def test_quadtree_finds_flattest_and_selected_regions():
    cols = [(0.6, 0.6, 0.6), (0.1, 0.5, 0.6), (0.5, 0.4, 0.3), (0.8, 0.2, 0.2)]
    img = _quadrants(cols, noise=[0.2, 0.0, 0.2, 0.2])  # top-right is flat: the water
    np.testing.assert_allclose(bg.quadtree(img, min_size=8), cols[1], atol=1e-6)
    key = np.zeros((64, 64), np.float32)
    key[32:, :32] = 1.0  # bottom-left has the largest mean key; inside it all tie: top-left
    np.testing.assert_allclose(bg.quadtree(img, key, statistic="mean", select="max", min_size=8),
                               img[32:40, :8].reshape(-1, 3).mean(axis=0), atol=1e-6)
    # fast == reference
    r = reference.quadtree_region(key, 8, False, True)
    np.testing.assert_array_equal(_kernels.quadtree_region(key, 8, False, True), r)
    with pytest.raises(InputError, match="statistic"):
        bg.quadtree(img, statistic="median")
    with pytest.raises(InputError, match="shape"):
        bg.quadtree(img, key[1:])
    with pytest.raises(InputError, match="min_size"):
        bg.quadtree(img, min_size=0)


def test_quadtree_on_rendered_scene_finds_water():
    img, _, B = scene("grey")
    np.testing.assert_allclose(bg.quadtree(img), B, atol=0.03)


def test_ibla_fusion_follows_the_image_brightness():
    cands = np.array([[0.1, 0.2, 0.3], [0.3, 0.6, 0.9], [0.2, 0.4, 0.5]], np.float32)
    bright = np.full((16, 16, 3), 0.9, np.float32)
    dark = np.full((16, 16, 3), 0.1, np.float32)
    # all pixels above 0.5: alpha = S(1, 0.2) ~ 1; none: S(0, 0.2) = 0.0017
    np.testing.assert_allclose(bg.ibla_fusion(bright, cands), cands.max(axis=0), atol=1e-6)
    np.testing.assert_allclose(bg.ibla_fusion(dark, cands), cands.min(axis=0), atol=2e-3)
    # 20 % of the pixels above 0.5 is the sigmoid's midpoint: the average of max and min
    mid = dark.copy()
    mid[:, :4] = 0.9
    mid[:3, 4] = 0.9  # 67 of 256 = 26 %: not quite the midpoint, so compute S exactly
    a = 1 / (1 + np.exp(-32 * (67 / 256 - 0.2)))
    np.testing.assert_allclose(bg.ibla_fusion(mid, cands),
                               a * cands.max(axis=0) + (1 - a) * cands.min(axis=0), atol=1e-6)
    with pytest.raises(InputError, match="candidates"):
        bg.ibla_fusion(bright, cands[:, :2])


def test_mean_of():
    img, _, _ = scene("dark")
    idx = np.array([0, 10, 500], np.int64)
    np.testing.assert_allclose(bg.mean_of(img, idx), img.reshape(-1, 3)[idx].mean(axis=0), atol=1e-7)
