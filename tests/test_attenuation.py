"""ULAD-Depth Eq. 6-8 (uwprior.attenuation): dark pixels, far-pixel background light, beta-ratio
maps and the check, on images rendered with known depth, B and beta; and the torch twins of the
training loss (uwdepth.refine.losses) against them."""

import numpy as np
import pytest
import torch
from prior_scenes import scene

from conftest import OCEAN_B, OCEAN_BETA, smooth_depth, textured_radiance
from uwprior import reference
from uwprior.attenuation import (DARK_DISCARD, DARK_FRACTION, FAR_FRACTION, beta_check, beta_ratio_maps,
                                 dark_pixels, far_pixels)
from uwprior.errors import InputError
from uwprior.formation import render


def test_far_pixels_recover_background():
    img, d, B = scene("grey")
    np.testing.assert_allclose(far_pixels(img, d), B, atol=0.02)
    valid = d < 2.0  # only the near range is valid: B cannot be found there
    assert np.abs(far_pixels(img, d, valid=valid) - B).max() > 0.05


def test_beta_ratio_maps_recover_beta_differences_and_match_reference():
    h, w = 24, 30
    d = smooth_depth(h, w, far=8.0)
    I = render(np.zeros((h, w, 3), np.float32), d, OCEAN_BETA, OCEAN_B)  # J = 0 everywhere
    maps = beta_ratio_maps(I, OCEAN_B)
    np.testing.assert_allclose(maps / d.reshape(-1, 1), np.broadcast_to(OCEAN_BETA[1:] - OCEAN_BETA[0], maps.shape),
                               atol=2e-3)
    flat = I.reshape(-1, 3)
    idx = np.arange(flat.shape[0], dtype=np.int64)
    np.testing.assert_allclose(maps, reference.beta_ratio_maps(flat, idx, OCEAN_B.astype(np.float32),
                                                               np.float32(1e-6)), rtol=1e-6, atol=1e-6)


def test_dark_pixels_skip_the_darkest():
    img = np.linspace(0.01, 1, 10000, dtype=np.float32).reshape(100, 100)[..., None].repeat(3, 2)
    idx = dark_pixels(img, discard=0.0005, fraction=0.001)
    np.testing.assert_array_equal(np.sort(idx), np.arange(5, 15))  # 5 skipped, next 10 taken
    # invalid (non-finite) pixels are never dark pixels, even when too few valid ones remain
    sparse = img.copy()
    sparse[:, 50:] = np.inf
    sparse[10:, :50] = np.inf  # 500 valid pixels of 10 000: the fractions are of those
    idx = dark_pixels(sparse, discard=0.0005, fraction=0.001)
    assert np.isfinite(sparse.reshape(-1, 3)[idx]).all() and len(idx) == 10
    few = np.full_like(img, np.inf)
    few.reshape(-1, 3)[[7, 70, 700]] = 0.5  # 3 valid pixels: one taken (the darkest 0.05 % of 3 is none)
    assert np.isfinite(few.reshape(-1, 3)[dark_pixels(few)]).all()
    with pytest.raises(InputError, match="no valid pixel"):
        dark_pixels(np.full_like(img, np.inf))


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
    with pytest.raises(InputError, match="all black"):
        beta_check(np.zeros_like(I), d)
    with pytest.raises(InputError, match="shape"):
        beta_check(I, d[:10])
    valid = np.zeros(d.shape, bool)
    with pytest.raises(InputError, match="no valid"):
        beta_check(I, d, valid=valid)


# ------------------------------------------------------------------ torch twins (training loss)
def _image_and_depth(seed=0, h=40, w=50):
    d = smooth_depth(h, w, seed=seed, far=8.0)
    J = textured_radiance(h, w, seed=seed, dark_every=6)
    I = render(J, d, OCEAN_BETA, OCEAN_B)
    I = I + np.random.default_rng(seed).uniform(0, 1e-4, I.shape).astype(np.float32)  # no ties
    return I.astype(np.float32), d.astype(np.float32)


def test_loss_uses_the_paper_fractions():
    from uwdepth.refine import losses

    assert (losses.DARK_DISCARD, losses.DARK_FRACTION, losses.FAR_FRACTION) == (
        DARK_DISCARD, DARK_FRACTION, FAR_FRACTION) == (0.0005, 0.001, 0.001)


def test_torch_dark_indices_equal_numpy_dark_pixels():
    from uwdepth.refine.losses import dark_indices

    I, _ = _image_and_depth()
    want = dark_pixels(I)
    got = dark_indices(torch.from_numpy(I.mean(axis=2)).flatten(), DARK_DISCARD, DARK_FRACTION).numpy()
    np.testing.assert_array_equal(np.sort(got), np.sort(want))


def test_torch_soft_background_tends_to_far_pixels():
    from uwdepth.refine.losses import soft_far_background

    I, d = _image_and_depth(seed=1, h=100, w=120)
    d = d + np.random.default_rng(1).permutation(d.size).reshape(d.shape).astype(np.float32) * 1e-6  # no ties
    flat = I.reshape(-1, 3)
    img = torch.from_numpy(flat.T.copy())
    got = soft_far_background(img, torch.from_numpy(d).flatten(), temperature=1e-7).numpy()
    # as temperature -> 0 the k farthest pixels weigh 1, except the k-th itself (d = q): 1/2
    k = max(1, round(FAR_FRACTION * d.size))
    order = np.argsort(-d.ravel(), kind="stable")[:k]
    w = np.ones(k)
    w[-1] = 0.5
    np.testing.assert_allclose(got, (flat[order] * w[:, None]).sum(0) / w.sum(), atol=1e-5)
    # ... which is the hard mean of Eq. 8 up to that half weight
    np.testing.assert_allclose(got, far_pixels(I, d), atol=1.0 / k)


def test_torch_beta_maps_equal_numpy_where_both_are_defined():
    """Where B - I > eps in every channel both give ln(...) of Eq. 8; elsewhere NumPy gives NaN
    and torch a clamped, finite value (stated in uwprior.attenuation)."""
    from uwdepth.refine.losses import beta_maps

    I, d = _image_and_depth(seed=2)
    B = far_pixels(I, d)
    flat = I.reshape(-1, 3)
    eps = 1e-3
    want = beta_ratio_maps(I, B)
    got = beta_maps(torch.from_numpy(flat.T.copy()), torch.from_numpy(B), eps=eps).numpy().T
    both = np.all(B[None] - flat > eps, axis=1)
    assert both.sum() > 30 and (~both).sum() > 30
    np.testing.assert_allclose(got[both], want[both], rtol=1e-4, atol=1e-4)
    brighter = np.all(flat > B[None] + eps, axis=1)
    if brighter.any():
        assert np.all(np.isfinite(got[brighter]))


def test_beta_check_counts_a_gray_image_as_no_cue_not_as_obeying():
    # R = G = B everywhere: every ratio is exactly 0 (equal attenuation), which is no evidence for
    # the ordering beta_R > beta_G, beta_B
    rng = np.random.default_rng(0)
    g = rng.random((48, 64)).astype(np.float32) * 0.8 + 0.1
    gray = np.repeat(g[..., None], 3, axis=2)
    d = np.linspace(1, 5, 48 * 64, dtype=np.float32).reshape(48, 64)
    bc = beta_check(gray, d)
    assert bc.violation_fraction == 1.0 and bc.violation_map.sum() == bc.dark_index.size
