"""The Numba kernels and the estimators on what the other tests leave out.

(a) Every Numba kernel equals its plain NumPy/SciPy twin: here on the inputs ``test_kernels.py``
    does not use -- single-pixel, one-row and one-column images, windows wider than the image,
    regions smaller than the quadtree's stop size, exact ties, +-inf keys, empty index lists -- and
    every prior's public function on the input forms it accepts (float64, non-contiguous views,
    RGBA, uint8/uint16, a patch as large as the image's short side) against its reference.
(b) Every estimator on images rendered with known depth, B and beta, with an assertion that can
    fail: the AIS prior (no rendered test of its own elsewhere), the brightest-pixel background
    light, ULAP/IBLA's nearest point d_0 and the priors' public intermediate maps.
"""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import B_WATER, BETA, SHAPE, depth_map, radiance, scene, spearman
from test_priors_other_water import side_scene

from conftest import OCEAN_B, OCEAN_BETA, smooth_depth, textured_radiance
from uwprior import _kernels as K
from uwprior import background as bg
from uwprior import estimate
from uwprior import reference as R
from uwprior.errors import InputError
from uwprior.formation import render
from uwprior.priors import gdcp, ibla, mip, ulad, ulap

RNG = np.random.default_rng(20240611)
F3 = lambda *v: np.array(v, np.float32)  # noqa: E731
THIN = [(1, 1), (1, 9), (9, 1), (2, 3)]


def _eq(a, b, **tol):
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b)
        for x, y in zip(a, b):
            _eq(x, y, **tol)
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    if tol:
        np.testing.assert_allclose(a, b, **tol)
    else:
        np.testing.assert_array_equal(a, b)


# ============================================================ (a) kernels on edge-case inputs
@pytest.mark.parametrize("hw", THIN)
def test_per_pixel_kernels_on_single_pixel_and_thin_images(hw):
    img = RNG.random(hw + (3,)).astype(np.float32)
    m = RNG.random(hw).astype(np.float32)
    luma = F3(0.299, 0.587, 0.114)
    cases = {
        "channel_min_scaled": (img, F3(2.0, 1.5, 1.0), np.array([True, False, True])),
        "attenuation_degree": (img,),
        "min_channels_affine": (img, F3(0.0, 2.0, 1.25), F3(np.inf, 0.0, 0.0)),
        "red_and_max_gb": (img,),
        "split_difference": (np.ascontiguousarray(img[..., :2]),),
        "linear_red_maxgb": (img, F3(0.51157954, -0.90511117, 0.50516165)),
        "weighted_channels": (img, luma),
        "rmi_map": (img, luma, F3(0.46353632, 0.49598983, -0.38875134)),
        "affine_clip": (m, np.float32(1.0), np.float32(-0.95), np.float32(0.1), np.float32(0.9)),
        "max_abs_diff_scaled": (img, F3(0.1, 0.6, 0.7), F3(1 / 0.9, 1 / 0.6, 1 / 0.7)),
        "min_abs_affine": (img, F3(1.0, 0.0, 1.0), F3(0.3, 0.0, 0.9), F3(0.7, 1.0, 0.1)),
        "outer_scale": (m, F3(-0.2, -0.05, -0.03)),
        "mean_abs_diff": (m, RNG.random((4,) + hw).astype(np.float32)),
        "ibla_depth": (m, m[::-1].copy(), m[:, ::-1].copy(), F3(0.0, 0.1, 0.2), F3(1.0, 2.0, 0.0), 0.3, 0.8),
        "quantize_u8": (m,),
    }
    for name, args in cases.items():
        tol = {"ibla_depth": dict(atol=1e-6)}.get(name, {})
        _eq(getattr(K, name)(*args), getattr(R, name)(*args), **tol)
    km, ka = K.channel_stats(img, np.float32(0.5))
    rm, ra = R.channel_stats(img, np.float32(0.5))
    np.testing.assert_allclose(km, rm, rtol=1e-12)
    _eq(ka, ra)


@pytest.mark.parametrize("h,w,k", [(5, 7, 9), (5, 7, 15), (1, 9, 3), (9, 1, 3), (1, 1, 5),
                                   (3, 3, 3), (4, 6, 7), (2, 40, 5), (40, 2, 5)])
def test_median_u8_window_wider_than_the_image_and_thin_images(h, w, k):
    img = RNG.integers(0, 256, (h, w)).astype(np.uint8)
    _eq(K.median_u8(img, k), R.median_u8(img, k))


def test_median_u8_constant_binary_and_saturated_maps():
    for img in (np.full((10, 11), 7, np.uint8),
                (RNG.random((13, 17)) > 0.5).astype(np.uint8) * 255,
                RNG.integers(250, 256, (13, 17)).astype(np.uint8)):
        for k in (3, 7, 21):
            _eq(K.median_u8(img, k), R.median_u8(img, k))


@pytest.mark.parametrize("h,w,min_size", [(33, 47, 4), (31, 64, 8), (7, 9, 4), (100, 3, 1),
                                          (65, 65, 16), (20, 20, 16)])
def test_quadtree_region_odd_sizes_and_regions_below_the_stop_size(h, w, min_size):
    key = RNG.random((h, w)).astype(np.float32)
    for variance in (True, False):
        for largest in (True, False):
            _eq(K.quadtree_region(key, min_size, variance, largest),
                R.quadtree_region(key, min_size, variance, largest))
    if h < 2 * min_size or w < 2 * min_size:  # no split at all: the whole image
        _eq(K.quadtree_region(key, min_size, True, False), [0, h, 0, w])


def test_quadtree_region_tie_chain_kernel_equals_reference():
    """Quadrant means 0, -6e-10, -1.2e-9, 0 (relative to 0.5): q0 ~ q1 and q1 ~ q2 are ties under
    QUADTREE_TIE = 1e-9, q0 ~ q2 is not. The kernel compares with the best so far (q2 wins), the
    reference with the global minimum (q1, the first score within 1e-9 of it, wins)."""
    lo = np.nextafter(np.float32(0.5), np.float32(0.0))
    key = np.full((20, 20), 0.5, np.float32)
    key[0, 10:12] = lo  # top-right quadrant: mean lower by 2 ulp / 100 px
    key[10, 0:4] = lo  # bottom-left quadrant: mean lower by 4 ulp / 100 px
    _eq(K.quadtree_region(key, 10, False, False), R.quadtree_region(key, 10, False, False))


@pytest.mark.parametrize("hw", THIN + [(5, 6)])
def test_bilinear_and_flow_kernels_on_thin_images_and_at_integer_coordinates(hw):
    h, w = hw
    img = RNG.random(hw)
    mx, my = RNG.uniform(-2, w + 1, (4, 6)), RNG.uniform(-2, h + 1, (4, 6))  # map shape != image
    _eq(K.bilinear_clamped(img, mx, my), R.bilinear_clamped(img, mx, my), atol=1e-12)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)  # exactly on pixels, incl. the last row/column
    _eq(K.bilinear_clamped(img, xx, yy), img)
    _eq(R.bilinear_clamped(img, xx, yy), img)
    f = RNG.normal(0.0, 1.0, hw + (2,)).astype(np.float32)
    b = (-f + RNG.normal(0.0, 0.5, f.shape)).astype(np.float32)
    _eq(K.flow_consistency(f, b, 1.0), R.flow_consistency(f, b, 1.0), atol=1e-12)


def test_selection_kernels_on_ties_infinities_and_empty_input():
    key = RNG.random(50).astype(np.float32)
    key[::7] = -np.inf  # never taken with largest=True while enough others remain
    for k in (1, 5, 42, 43, 50):
        _eq(K.top_k_indices(key, k, True), R.top_k_indices(key, k, True))
        _eq(K.top_k_indices(-key, k, False), R.top_k_indices(-key, k, False))
    flat0 = np.zeros(30, np.float32)
    _eq(K.top_k_indices(flat0, 4, False), [0, 1, 2, 3])
    _eq(K.top_k_indices(flat0, 4, False), R.top_k_indices(flat0, 4, False))
    rows = RNG.random((5, 3)).astype(np.float32)
    _eq(K.mean_at(rows, np.zeros(0, np.int64)), R.mean_at(rows, np.zeros(0, np.int64)))
    tied = np.array([[0.1, 0.2, 0.3], [0.3, 0.2, 0.1], [0.2, 0.2, 0.2], [0.0, 0.0, 0.1]], np.float32)
    for power in (1, 2):
        assert K.argmax_power_at(tied, np.array([3, 2, 1, 0]), power) == \
            R.argmax_power_at(tied, np.array([3, 2, 1, 0]), power)
    # beta ratios: I == B exactly (zero denominator), I on the other side of B (negative ratio)
    Bv = F3(0.1, 0.5, 0.6)
    px = np.array([[0.1, 0.5, 0.6], [0.05, 0.5, 0.3], [0.05, 0.7, 0.3], [0.0, 0.2, 0.3]], np.float32)
    idx = np.arange(4, dtype=np.int64)
    _eq(K.beta_ratio_maps(px, idx, Bv, np.float32(1e-6)), R.beta_ratio_maps(px, idx, Bv, np.float32(1e-6)),
        rtol=1e-6, atol=1e-6)


def test_linear_fit_on_a_full_size_image_and_an_offset_x():
    big = RNG.random((240, 320, 3)).astype(np.float32)
    x = RNG.random((240, 320)).astype(np.float32)
    np.testing.assert_allclose(K.linear_fit_channels(x, big), R.linear_fit_channels(x, big), atol=1e-10)
    xo = (1000 + RNG.random((60, 70))).astype(np.float32)  # E[x^2] - E[x]^2 cancels 6 digits
    y = np.repeat((0.3 + 0.2 * (xo - 1000))[..., None], 3, axis=2).astype(np.float32)
    np.testing.assert_allclose(K.linear_fit_channels(xo, y), R.linear_fit_channels(xo, y), rtol=1e-5)


# ======================================== (a) public priors on every input form they accept
METHODS = ["dcp", "udcp", "mip", "ulap", "ibla", "gdcp", "rmi", "ulad", "ais"]
IMG37, _, _ = scene("dark", shape=(37, 53), seed=4)


def _forms(img):
    f64 = img.astype(np.float64)
    rgba = np.concatenate([img, np.ones(img.shape[:2] + (1,), np.float32)], axis=2)
    return {
        "float64 transposed view": np.ascontiguousarray(f64.transpose(1, 0, 2)).transpose(1, 0, 2),
        "float64 flipped view": np.ascontiguousarray(f64[:, ::-1])[:, ::-1],
        "float32 RGBA": rgba,
        "float32 strided": np.repeat(img, 2, axis=1)[:, ::2],
    }


def _close(a, b, atol=1e-6):  # the priors' own fast == reference tests allow 1e-6 to 2e-6
    for k in ("depth", "transmission", "background"):
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None), k
        if x is not None:
            np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), atol=atol,
                                       err_msg=k)


@pytest.mark.parametrize("method", METHODS)
def test_prior_on_float64_views_and_rgba_equals_reference_on_float32(method):
    ref = R.PRIORS[method](IMG37)
    for name, form in _forms(IMG37).items():
        assert np.array_equal(np.asarray(form, np.float32)[..., :3], IMG37), name
        _close(estimate(form, method), ref)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_prior_on_integer_input_equals_reference(method, dtype):
    q = np.round(IMG37 * np.iinfo(dtype).max).astype(dtype)
    _close(estimate(q, method), R.PRIORS[method](q))


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("patch", [1, 7, 37])  # 37: the image's short side, the widest allowed
def test_prior_with_patch_up_to_the_image_side_equals_reference(method, patch):
    _close(estimate(IMG37, method, patch=patch), R.PRIORS[method](IMG37, patch=patch))


@pytest.mark.parametrize("method", [m for m in METHODS if m != "rmi"])  # rmi: patch unused, unchecked
def test_prior_refuses_a_patch_wider_than_the_image(method):
    with pytest.raises(InputError, match="smaller than"):
        estimate(IMG37, method, patch=39)


@pytest.mark.parametrize("variant", ["paper", "released"])
def test_ais_map_on_rgba_and_views_equals_reference(variant):
    ref = R.ais(IMG37, variant=variant)
    ad = 0 if variant == "paper" else 1
    for name, form in _forms(IMG37).items():
        got = ulad.ais(form, variant=variant)
        assert got.dtype == np.float32, name
        _eq(got[..., ad], ref[..., ad])
        np.testing.assert_allclose(got, ref, atol=5e-3)  # L*: OpenCV's tabulated gamma


def test_gdcp_median_transmission_filter_wider_than_the_map():
    raw = RNG.random((6, 9)).astype(np.float32)
    for patch in (11, 15):
        np.testing.assert_allclose(gdcp.transmission_filter(raw, patch),
                                   R.median_u8(R.quantize_u8(raw), patch) / np.float32(255), rtol=1e-6)
    np.testing.assert_allclose(gdcp.transmission_filter(raw.T, 3),
                               R.median_u8(R.quantize_u8(np.ascontiguousarray(raw.T)), 3) / np.float32(255),
                               rtol=1e-6)


# ====================================================== synthetic-scene kernels, edge cases
def test_rasterize_tiny_odd_camera_and_fbm_views_match_references():
    from uwprior.synth import noise
    from uwprior.synth import raycast as rc
    from uwprior.synth import reference as sref
    from uwprior.synth.camera import Camera

    cam = Camera.from_fov((5, 7), 70)
    v = RNG.uniform([-2, -2, 0.5], [2, 2, 5], (30, 3))
    f = RNG.integers(0, 30, (20, 3))
    d1, f1, b1 = rc.rasterize(v, f, cam)
    d2, f2, b2 = sref.rasterize_reference(v, f, cam)
    same = f1 == f2
    assert same.mean() >= 0.97  # a centre exactly on a shared edge may pick either triangle
    hit = same & (f1 >= 0)
    np.testing.assert_allclose(d1[hit], d2[hit], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b1[hit], b2[hit], atol=1e-4)
    xy = RNG.uniform(-50, 50, (2, 12, 20))
    x, y = xy[0].T, xy[1][:, ::-1].T  # non-contiguous 2-D views
    for mw in (None, 1.0):
        np.testing.assert_allclose(noise.fbm(x, y, seed=3, min_wavelength_m=mw),
                                   sref.fbm_reference(x, y, seed=3, min_wavelength_m=mw), atol=1e-12)


# ============================================== (b) estimators on rendered scenes (could fail)
@pytest.mark.parametrize("water", ["green", "dim_blue"])
@pytest.mark.parametrize("kind,bound", [("dark", 0.95), ("grey", 0.8)])
def test_ais_prior_ranks_depth_in_rendered_water_far_to_the_side(water, kind, bound):
    img, d, _ = side_scene(kind, water)
    res = estimate(img, "ais")
    assert res.extras["ais"].shape == img.shape
    assert spearman(res.depth, d) >= bound


def test_ais_prior_both_variants_in_ocean_water_and_no_cue_in_grey_water():
    h, w = 64, 96
    d, J = smooth_depth(h, w), textured_radiance(h, w)
    I = render(J, d, OCEAN_BETA, OCEAN_B)
    assert spearman(estimate(I, "ais").depth, d) >= 0.95
    # the released code's per-pixel AD (no patch minima) reads J's tint too: weaker, still a cue
    assert spearman(estimate(I, "ais", variant="released").depth, d) >= 0.5
    grey = render(J, d, [0.2, 0.2, 0.2], [0.4, 0.4, 0.4])
    assert np.ptp(estimate(grey, "ais").depth) < 1e-6  # equal beta, grey B: AD carries nothing


@pytest.mark.parametrize("kind", ["dark", "grey", "bright"])
def test_brightest_pixel_finds_the_water_only_in_a_scene_dimmer_than_it(kind):
    d = depth_map(SHAPE, 0)
    dim = render(0.3 * radiance(kind, SHAPE, 1), d, BETA, B_WATER)
    np.testing.assert_allclose(bg.brightest_pixel(dim), B_WATER, atol=0.03)
    lit = render(radiance(kind, SHAPE, 1), d, BETA, B_WATER)  # a near object outshines the water
    assert np.abs(bg.brightest_pixel(lit) - B_WATER).max() > 0.2


@pytest.mark.parametrize("kind", ["grey", "dark"])
def test_nearest_point_d0_grows_with_the_distance_of_the_nearest_scene_point(kind):
    d0 = []
    for near in (0.2, 1.0, 3.0, 6.0):
        d = depth_map(SHAPE, 0, near=near, far=near + 9.5)
        img = render(radiance(kind, SHAPE, 1), d, BETA, B_WATER)
        d0.append(ulap.nearest_point(img, np.asarray(B_WATER, np.float32)))
    assert all(0.0 <= v <= 1.0 for v in d0)
    assert all(b > a + 0.05 for a, b in zip(d0, d0[1:])), d0


def test_public_intermediate_maps_rank_depth_in_a_rendered_scene():
    img, d, _ = scene("grey")
    assert spearman(ulap.linear_depth(img), d) >= 0.85  # larger = farther
    assert spearman(mip.mip_difference(img), d) <= -0.8  # red left = near
    assert spearman(ibla.blurriness(img), d) <= -0.95  # sharp = near
    assert spearman(gdcp.gradient_map(img), d) <= -0.95  # textured = near


def test_bilinear_and_flow_kernels_give_nan_for_nan_coordinates_without_indexing_by_them():
    """A NaN coordinate (a NaN flow vector) samples NaN, as SciPy's reference does; the kernel
    used to cast NaN to an integer index (undefined, out of the image), NaN only by luck."""
    img = RNG.random((40, 50))
    mx = RNG.uniform(0, 49, (6, 7))
    my = RNG.uniform(0, 39, (6, 7))
    mx[1, 2] = np.nan
    my[3, 4] = np.nan
    mx[5, 6] = my[5, 6] = np.nan
    k, r = K.bilinear_clamped(img, mx, my), R.bilinear_clamped(img, mx, my)
    _eq(k, r, atol=1e-12)
    assert np.isnan(k[1, 2]) and np.isnan(k[3, 4]) and np.isnan(k[5, 6]) and np.isfinite(k).sum() == 39
    f = RNG.normal(0.0, 1.0, (40, 50, 2)).astype(np.float32)
    b = (-f + RNG.normal(0.0, 0.5, f.shape)).astype(np.float32)
    f[7, 8, 0] = np.nan
    b[0:20, 0:20] = np.nan  # NaN in the sampled flow, not the coordinate
    kmx, kmy, kv = K.flow_consistency(f, b, 1.0)
    rmx, rmy, rv = R.flow_consistency(f, b, 1.0)
    _eq(kv, rv)
    assert not kv[7, 8]


def test_nan_coordinates_stay_inside_the_image_under_numba_bounds_checking(tmp_path):
    """The same NaN samples with Numba's bounds checking on (fresh compile): the old cast of NaN
    to an index raised IndexError there."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np\nfrom uwprior import _kernels as K\n"
            "img = np.random.default_rng(0).random((30, 40))\n"
            "mx = np.full((3, 3), 5.5); my = np.full((3, 3), 7.25); mx[1, 1] = np.nan; my[2, 0] = np.nan\n"
            "out = K.bilinear_clamped(img, mx, my)\n"
            "assert np.isnan(out[1, 1]) and np.isnan(out[2, 0]) and np.isfinite(out).sum() == 7\n"
            "f = np.zeros((30, 40, 2), np.float32); f[4, 5, 1] = np.nan\n"
            "assert not K.flow_consistency(f, f.copy(), 1.0)[2][4, 5]\n")
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path))
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
