"""uwprior.seathru: restoration from depth, checked on images rendered with the revised model
from known J, depth, beta_D, beta_B and B_inf (conftest scenes; the bench uses other scenes)."""

import numpy as np
import pytest

from uwprior import seathru as st
from uwprior.errors import InputError
from uwprior.formation import render_revised
from uwprior.water import jerlov

from conftest import smooth_depth, textured_radiance

H, W = 96, 128


def _scene(water="II", near=1.0, far=12.0, seed=3):
    w = jerlov(water)
    depth = smooth_depth(H, W, near=near, far=far, seed=seed)
    J = textured_radiance(H, W, seed=seed, dark_every=6)
    I = render_revised(J, depth, w.beta, w.beta_b, w.B_inf)
    return J, depth, I, w


def _psnr(a, b):
    return float(10 * np.log10(1.0 / np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


@pytest.fixture(scope="module")
def scene():
    return _scene()


def test_restores_rendered_scene_and_backscatter(scene):
    J, depth, I, w = scene
    res = st.seathru(I, depth, encoding="linear", white_balance_method="none", gain_cap=1e4)
    # the restoration must beat the input by far
    assert _psnr(np.clip(res.J, 0, 1), J) > _psnr(I, J) + 8
    coef = res.coefficients.to_dict()
    np.testing.assert_allclose(coef["B_inf"], w.B_inf, rtol=0.1)
    # backscatter curve close to the truth over the range seen
    z = np.linspace(1, 12, 30)
    true_b = w.B_inf * (1 - np.exp(-np.outer(z, w.beta_b)))
    fit_b = res.coefficients.backscatter(res.coefficients.normalise(z))
    assert np.abs(fit_b - true_b).max() < 0.02
    assert res.stats["jerlov"]["nearest_jerlov"] is not None
    assert res.coefficients.warnings == []


def test_constant_fallback_recovers_beta_d(scene):
    J, depth, I, w = scene
    c = st.fit(I, depth, attenuation="constant")
    beta = c.attenuation.beta(np.float32(1.0)) / c.scale
    assert c.attenuation.model == "constant"
    np.testing.assert_allclose(beta, w.beta, rtol=0.25, atol=0.02)
    # red attenuated most, as in Jerlov II
    assert beta[0] > beta[1] and beta[0] > beta[2]


def test_scale_invariance(scene):
    """depth x 0.2 restores the same image: the scale is absorbed by the coefficients."""
    _, depth, I, _ = scene
    a = st.seathru(I, depth, encoding="linear")
    b = st.seathru(I, depth * np.float32(0.2), encoding="linear")
    np.testing.assert_allclose(a.output, b.output, atol=2e-3)
    np.testing.assert_allclose(np.asarray(b.coefficients.to_dict()["beta_B"]),
                               5 * np.asarray(a.coefficients.to_dict()["beta_B"]), rtol=1e-3)


def test_offset_changes_result_and_is_caught(scene):
    """depth + 3 m does not restore the same image, and the offset check warns about it."""
    J, depth, I, _ = scene
    good = st.seathru(I, depth, encoding="linear", white_balance_method="none", gain_cap=1e4)
    bad = st.seathru(I, depth + np.float32(3.0), encoding="linear", white_balance_method="none",
                     gain_cap=1e4)
    assert _psnr(np.clip(bad.J, 0, 1), J) < _psnr(np.clip(good.J, 0, 1), J) - 3
    assert any("offset" in m and " m (it should vanish" in m for m in bad.coefficients.warnings)
    assert not any("offset" in m for m in good.coefficients.warnings)
    # fitting the offset (what relative depth gets) finds about -3 m and restores like the truth
    fixed = st.fit(I, depth + np.float32(3.0), offset="fit")
    assert fixed.offset == pytest.approx(-3.0, abs=0.6)


def test_relative_depth_gets_offset_removed(scene):
    J, depth, I, _ = scene
    rel = (depth + 2.0) / 20.0  # an unknown scale and offset
    res = st.seathru(I, rel, encoding="linear", depth_kind="relative", white_balance_method="none",
                     gain_cap=1e4)
    good = st.seathru(I, depth, encoding="linear", white_balance_method="none", gain_cap=1e4)
    assert _psnr(np.clip(res.J, 0, 1), J) > _psnr(np.clip(good.J, 0, 1), J) - 3
    assert res.stats["jerlov"]["nearest_jerlov"] is None  # no per-metre claim for relative depth


def test_per_survey_fit_pools_images():
    J1, d1, I1, w = _scene(seed=1)
    J2, d2, I2, _ = _scene(seed=2, near=2.0, far=10.0)
    c = st.fit([I1, I2], [d1, d2])
    np.testing.assert_allclose(c.backscatter.B_inf, w.B_inf, rtol=0.1)
    r1 = st.restore(I1, d1, c, white_balance_method="none", gain_cap=1e4)
    assert _psnr(np.clip(r1.J, 0, 1), J1) > _psnr(I1, J1) + 8


def test_lsac_solver_matches_iteration():
    rng = np.random.default_rng(0)
    z = np.repeat(np.linspace(1, 3, 12)[:, None], 14, axis=1).astype(np.float32)
    z[:, 7:] += 1.0  # a range edge the average must not cross
    valid = np.ones_like(z, bool)
    valid[0, 0] = False
    D = rng.uniform(0.05, 0.5, size=(12, 14, 3)).astype(np.float32)
    fast = st.local_space_average(D, z, valid, p=0.05, eps=0.3)
    ref = st.local_space_average_reference(D, z, valid, p=0.05, eps=0.3)
    np.testing.assert_allclose(fast, ref, atol=1e-5)
    # nothing crosses the edge: the right half's average ignores the left half entirely
    D2 = D.copy()
    D2[:, :7] = 0.9
    right = st.local_space_average(D2, z, valid, p=0.05, eps=0.3)[:, 7:]
    np.testing.assert_allclose(right, fast[:, 7:], atol=1e-5)


def test_white_balance_and_srgb_round_trip():
    tex = np.random.default_rng(0).uniform(0.3, 1.0, size=(16, 16, 1)).astype(np.float32)
    img = tex * np.array([0.2, 0.4, 0.8], np.float32)
    gw = st.white_balance(img, "grey-world")
    m = gw.reshape(-1, 3).mean(0)
    np.testing.assert_allclose(m, m.mean(), rtol=1e-5)
    ge = st.white_balance(img, "grey-edge")
    assert np.ptp(ge[1, 1]) < np.ptp(img[1, 1])
    x = np.linspace(0, 1, 50, dtype=np.float32).reshape(-1, 1, 1).repeat(3, 2)
    np.testing.assert_allclose(st.encode(st.linearize(x, "srgb"), "srgb"), x, atol=1e-5)


def test_gain_cap_and_clipping_reported(scene):
    _, depth, I, _ = scene
    res = st.seathru(I, depth, encoding="linear", gain_cap=2.0)
    assert res.gain.max() <= 2.0 + 1e-6
    assert max(res.stats["gain_capped"]) > 0.1
    assert set(res.stats) >= {"clipped_low", "clipped_high", "gain_capped", "filled_fraction"}


def test_flat_depth_warns_and_bad_input_refused(scene):
    _, depth, I, _ = scene
    near_flat = (5.0 + 0.05 * (depth - depth.mean()) / depth.std()).astype(np.float32)
    c = st.fit(I, near_flat)
    assert any("flat" in m for m in c.warnings) and c.attenuation.model == "constant"
    with pytest.raises(InputError, match="differ in size"):
        st.fit(I, depth[:-1])
    with pytest.raises(InputError, match="NaN"):
        bad = depth.copy()
        bad[0, 0] = np.nan
        st.fit(I, bad)
    with pytest.raises(InputError, match="gray"):
        st.fit(I[..., 0], depth)
    with pytest.raises(InputError, match="range bins"):
        st.fit(I, np.where(np.arange(W) < W // 2, 2.0, 4.0)[None].repeat(H, 0).astype(np.float32))
    with pytest.raises(InputError, match="valid"):
        st.fit(I, np.zeros_like(depth))


def test_teaching_restoration_panel(tmp_path):
    from uwprior.io import read_rgb
    from uwprior.teaching import restoration_panel

    J, depth, _, _ = _scene(water="I")
    out = restoration_panel(J, depth, tmp_path / "panel.png", network_depth=depth / 10, dpi=40)
    assert read_rgb(out).std() > 0.05
    with pytest.raises(InputError):
        restoration_panel(J, depth, out)  # exists
    with pytest.raises(InputError):
        restoration_panel(J, depth[:10], tmp_path / "b.png")
    assert not (tmp_path / "b.png").exists()


def test_denoise_helps_noisy_render(scene):
    from uwprior.synth.render import quantize8, sensor_noise

    J, depth, I, _ = scene
    noisy = quantize8(sensor_noise(I, np.random.default_rng(0), shot=2e-3, read=5e-3))
    c = st.fit(noisy, depth)
    plain = st.restore(noisy, depth, c, white_balance_method="none")
    damped = st.restore(noisy, depth, c, white_balance_method="none", denoise=True)
    assert damped.stats["denoise"] and not plain.stats["denoise"]
    assert _psnr(np.clip(damped.J, 0, 1), J) > _psnr(np.clip(plain.J, 0, 1), J) + 0.5


def _shadow_scene(water, seed, far=12.0):
    """Like :func:`_scene`, but the dark pixels are shadows that keep 3 % of their light (a dark
    residual that Sea-thru's J' term must model, not J = 0)."""
    w = jerlov(water)
    depth = smooth_depth(H, W, near=1.0, far=far, seed=seed)
    J = textured_radiance(H, W, seed=seed, dark_every=6)
    base = textured_radiance(H, W, seed=seed + 100, dark_every=1000)
    J[::6, ::6] = 0.03 * base[::6, ::6]
    return J, depth, render_revised(J, depth, w.beta, w.beta_b, w.B_inf), w


@pytest.mark.parametrize("water", ["1C", "5C"])
def test_backscatter_accurate_relative_to_direct_signal_at_every_range(water):
    """With shadows that are not black, the backscatter must still be right to a few % of the
    direct signal at every range, far range included (where D ~ 1e-4 and an error of 1e-4 doubles
    J): the level-weighted fit with the residual tied to beta_D. The unweighted fit with a free
    beta' was off by 11-22 % of D at the far end of these scenes."""
    J, depth, I, w = _shadow_scene(water, seed=5)
    c = st.fit(I, depth, attenuation="constant")
    zz = np.linspace(1.5, 11.5, 11)
    true_b = w.B_inf * (1 - np.exp(-np.outer(zz, w.beta_b)))
    direct = np.array([np.median((J * np.exp(-w.beta * depth[..., None]))[np.abs(depth - q) < 0.5], axis=0)
                       for q in zz])
    err = np.abs(c.backscatter(c.normalise(zz)) - true_b) / direct
    assert err.max() < 0.03, err.max(axis=0)
    d = c.to_dict()
    np.testing.assert_allclose(d["B_inf"], w.B_inf, rtol=0.03)
    np.testing.assert_allclose(d["beta_B"], w.beta_b, rtol=0.1)
    beta = c.attenuation.beta(np.float32(1.0)) / c.scale
    np.testing.assert_allclose(beta, w.beta, rtol=0.03)
    res = st.restore(I, depth, c, white_balance_method="none", gain_cap=1e6)
    assert _psnr(np.clip(res.J, 0, 1), J) > 45  # was 29-30 dB


@pytest.mark.parametrize("water", ["II", "3C"])
def test_beta_d_unbiased_when_the_scene_average_is_range_free(water):
    """Black dark pixels (the backscatter is exact) and a scene whose average does not change with
    range: beta_D within 1 %. Pairing each local average with the range it was averaged over (the
    same LSAC applied to z) matters: with the pixel's own range, beta_D came out ~2 % low."""
    J, depth, I, w = _scene(water=water, seed=4)
    c = st.fit(I, depth, attenuation="constant")
    beta = c.attenuation.beta(np.float32(1.0)) / c.scale
    np.testing.assert_allclose(beta, w.beta, rtol=0.01)


def test_lsac_of_several_channels_and_of_the_range():
    """local_space_average takes any number of channels (the range itself, for the range each
    average is taken over) and agrees with the iteration; at the far edge of a ramp the average's
    range is nearer than the pixel's (one-sided neighbours)."""
    rng = np.random.default_rng(1)
    z = np.repeat(np.linspace(3, 1, 12)[:, None], 10, axis=1).astype(np.float32)  # far at the top
    valid = np.ones_like(z, bool)
    D = rng.uniform(0.05, 0.5, size=(12, 10, 1)).astype(np.float32)
    np.testing.assert_allclose(st.local_space_average(D, z, valid, p=0.05, eps=0.5),
                               st.local_space_average_reference(np.repeat(D, 3, 2), z, valid, p=0.05,
                                                                eps=0.5)[..., :1], atol=1e-5)
    zbar = st.local_space_average(z[..., None], z, valid, p=0.05, eps=0.5)[..., 0]
    assert (zbar[0] < z[0] - 0.02).all() and (zbar[-1] > z[-1] + 0.02).all()
    np.testing.assert_allclose(zbar[5:7], z[5:7], atol=0.02)  # symmetric in the middle


def test_tied_dark_residual_recovers_the_backscatter():
    """Dark points = B_inf (1 - exp(-beta_B z)) + J' exp(-beta_D z) exactly: with the residual
    tied to that beta_D, fit_backscatter recovers B_inf, beta_B and J'; the uncertainty profile
    follows where the points scatter."""
    z = np.repeat(np.linspace(0.2, 2.0, 10), 40)
    beta_d, beta_b = np.array([2.0, 0.8, 1.2]), np.array([1.5, 0.9, 1.0])
    B_inf, Jr = np.array([0.1, 0.4, 0.3]), np.array([0.02, 0.03, 0.01])
    pts = B_inf * (1 - np.exp(-np.outer(z, beta_b))) + Jr * np.exp(-np.outer(z, beta_d))
    att = st.Attenuation(np.stack([beta_d, np.zeros(3), np.zeros(3), np.zeros(3)], 1), np.zeros(3), "constant")
    bs = st.fit_backscatter(z, pts, attenuation=att)
    np.testing.assert_allclose(bs.B_inf, B_inf, rtol=1e-3)
    np.testing.assert_allclose(bs.beta_b, beta_b, rtol=1e-3)
    np.testing.assert_allclose(bs.J_res, Jr, rtol=1e-2)
    noisy = pts + np.where(z > 1.5, 1.0, 0.0)[:, None] * np.random.default_rng(0).normal(0, 0.01, pts.shape)
    bs = st.fit_backscatter(z, noisy, attenuation=att)
    assert (bs.uncertainty(1.9) > 5 * bs.uncertainty(0.3)).all()


def test_range_from_z_matches_the_renderers_range():
    """The renderer ray-casts range along each ray (uwprior.synth); z-depth times the ray factor
    of the intrinsics it records gives it back, with open water (0) left at 0."""
    from uwprior.synth.procedural import render_procedural

    v = render_procedural(5, (60, 80), effects="none")
    k = v["meta"]["intrinsics"]
    r = st.range_from_z(v["depth"], k["fx"], k["fy"], k["cx"], k["cy"])
    valid = v["depth"] > 0
    assert valid.mean() > 0.3 and np.all(r[~valid] == v["depth"][~valid])
    np.testing.assert_allclose(r[valid], v["range"][valid], rtol=1e-5)
    assert (r[valid] / v["depth"][valid]).max() > 1.1  # the corners are farther along their rays
    # the optical axis: range = z
    z = np.full((3, 5), 2.0, np.float32)
    assert st.range_from_z(z, 10.0, 10.0, 2.0, 1.0)[1, 2] == 2.0
    assert st.range_from_z(z, 10.0, 10.0, 2.0, 1.0)[0, 0] == pytest.approx(2.0 * np.sqrt(1 + 0.04 + 0.01))
