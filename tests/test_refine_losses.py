"""Tests for uwdepth.refine.losses (ULAD-Depth, Sec. III-C, Eq. 4-11)."""

import cv2
import numpy as np
import pytest
import torch

from uwprior.formation import render
from uwdepth.refine.losses import (LOSS_WEIGHTS, attenuation_prior_loss, beta_maps, edge_loss,
                                   edge_weights, l2_loss, relative_target, silog_loss,
                                   soft_far_background, total_loss)

# Ocean-like water (Jerlov type I-II order of magnitude): red attenuates fastest, B blue-green.
OCEAN_BETA = (0.5, 0.1, 0.07)
OCEAN_B = (0.05, 0.35, 0.45)


def _scene(h=96, w=128, seed=0):
    rng = np.random.default_rng(seed)
    J = cv2.resize(rng.random((h // 8, w // 8, 3)).astype(np.float32), (w, h),
                   interpolation=cv2.INTER_NEAREST) * 0.9
    depth = np.linspace(8.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, 1)  # top = far
    image = render(J, depth, OCEAN_BETA, OCEAN_B)
    return (torch.from_numpy(image.transpose(2, 0, 1))[None],
            torch.from_numpy(depth)[None, None])


def test_attenuation_loss_zero_for_true_depth_and_grows_when_inverted():
    img, d = _scene()
    true = float(attenuation_prior_loss(img, d))
    inverted = float(attenuation_prior_loss(img, d.max() + d.min() - d))
    assert true < 1e-3
    assert inverted > 0.05
    assert float(attenuation_prior_loss(img, d / 8.0)) < 1e-3  # only the order matters


def test_attenuation_loss_has_gradient_wrt_depth():
    img, d = _scene()
    d = (d.max() + d.min() - d).requires_grad_(True)
    attenuation_prior_loss(img, d).backward()
    assert d.grad is not None and float(d.grad.abs().sum()) > 0


def test_beta_maps_negative_under_model():
    # a dark pixel J = 0 at 5 m: I = B (1 - t)
    B = torch.tensor(OCEAN_B)
    t = torch.exp(-5.0 * torch.tensor(OCEAN_BETA))
    I = (B * (1 - t))[:, None]
    beta = beta_maps(I, B)
    # beta^{c,R} = d (beta_c - beta_R)
    expect = torch.tensor([5.0 * (OCEAN_BETA[1] - OCEAN_BETA[0]), 5.0 * (OCEAN_BETA[2] - OCEAN_BETA[0])])
    assert torch.allclose(beta[:, 0], expect, atol=1e-4)


def test_soft_background_is_far_mean():
    img, d = _scene()
    B = soft_far_background(img[0].flatten(1), d.flatten(), temperature=1e-4)
    top = img[0, :, :1, :].flatten(1).mean(1)  # the farthest row holds 128 px > 0.1 % of 12288
    assert torch.allclose(B, top, atol=0.05)


def test_silog_scale_invariant_for_lambda_one():
    g = torch.Generator().manual_seed(0)
    t = torch.rand(2, 1, 16, 16, generator=g) + 0.1
    p = t * (1 + 0.2 * torch.rand(2, 1, 16, 16, generator=g))
    m = torch.ones_like(t, dtype=torch.bool)
    a = silog_loss(p, t, m, lam=1.0)
    b = silog_loss(p * 3.7, t, m, lam=1.0)
    assert torch.allclose(a, b, atol=1e-4)
    assert not torch.allclose(silog_loss(p, t, m), silog_loss(p * 3.7, t, m), atol=1e-3)
    assert float(silog_loss(t, t, m)) < 1e-4


def test_l2_and_mask():
    t = torch.ones(1, 1, 4, 4)
    p = t.clone()
    p[0, 0, 0, 0] = 3.0
    m = torch.ones_like(t, dtype=torch.bool)
    assert float(l2_loss(p, t, m)) == pytest.approx(4.0 / 16)
    m[0, 0, 0, 0] = False
    assert float(l2_loss(p, t, m)) == 0.0


def test_relative_target_range():
    d = torch.tensor([[[[0.0, 2.0], [4.0, 8.0]]]])
    m = d > 0
    r = relative_target(d, m)
    assert float(r[m].max()) == 1.0 and float(r[0, 0, 0, 1]) == pytest.approx(0.25)


def test_edge_weights_on_boundaries():
    img = torch.zeros(1, 3, 32, 32)
    img[..., 16:] = 1.0
    w = edge_weights(img)
    assert float(w[0, 0, 8, 15:17].min()) == pytest.approx(1.0)
    assert float(w[0, 0, 8, :14].max()) == 0.0 and float(w[0, 0, 8, 18:].max()) == 0.0
    p, t = torch.zeros(1, 1, 32, 32), torch.ones(1, 1, 32, 32)
    assert float(edge_loss(img, p, t, t > 0)) > 0


def test_total_loss_weights_and_shape_errors():
    img, d = _scene(64, 64)
    m = d > 0
    t = relative_target(d, m)
    p = (t * 0.9).requires_grad_(True)
    total, parts = total_loss(img, p, t, m)
    assert set(parts) == set(LOSS_WEIGHTS)
    assert float(total.detach()) == pytest.approx(sum(LOSS_WEIGHTS[k] * parts[k] for k in parts), rel=1e-5)
    total.backward()
    assert p.grad is not None
    with pytest.raises(ValueError):
        l2_loss(p[0], t[0], m[0])


def test_box_max_equals_max_pool():
    import torch.nn.functional as F

    from uwdepth.refine.losses import _box_max

    x = torch.randn(2, 1, 19, 27, generator=torch.Generator().manual_seed(0))
    for size in (1, 3, 5):
        assert torch.equal(_box_max(x, size), F.max_pool2d(x, size, stride=1))


def test_align_scale_shift_matches_numpy_least_squares():
    from uwdepth.refine.losses import align_scale_shift

    rng = np.random.default_rng(3)
    pred = torch.from_numpy(rng.random((3, 1, 12, 16)).astype(np.float64))
    target = torch.from_numpy(rng.random((3, 1, 12, 16)).astype(np.float64))
    mask = torch.from_numpy(rng.random((3, 1, 12, 16)) > 0.3)
    mask[2] = False
    mask[2, 0, 0, 0] = True  # one valid pixel: no fit, s = 1, t = 0
    out = align_scale_shift(pred, target, mask)
    for b in range(2):
        m = mask[b, 0].numpy()
        s, t = np.polyfit(pred[b, 0].numpy()[m], target[b, 0].numpy()[m], 1)
        np.testing.assert_allclose(out[b, 0].numpy(), s * pred[b, 0].numpy() + t, rtol=1e-9, atol=1e-12)
    assert torch.equal(out[2], pred[2])
    const = torch.full((1, 1, 8, 8), 0.5, dtype=torch.float64)  # constant prediction: no fit
    assert torch.equal(align_scale_shift(const, target[:1, :, :8, :8], mask[:1, :, :8, :8]), const)


def test_ssi_and_gradient_matching_zero_for_affine_prediction_and_grow_with_error():
    from uwdepth.refine.losses import gradient_matching_loss, ssi_loss

    img, d = _scene(64, 64)
    d = d + torch.from_numpy(cv2.resize(np.random.default_rng(1).random((8, 8)).astype(np.float32),
                                        (64, 64), interpolation=cv2.INTER_NEAREST))[None, None]
    m = d > 0
    t = relative_target(d, m)
    affine = (0.3 * t + 0.2).requires_grad_(True)
    assert float(ssi_loss(affine.detach(), t, m)) < 1e-6
    assert float(gradient_matching_loss(affine.detach(), t, m)) < 1e-6
    # blurring the depth edges is what gradient matching is for; a wrong layout costs both (an
    # inverted order, 1 - t, is affine too: s may be negative, the order comes from Eq. 11's terms)
    assert float(ssi_loss(1.0 - t, t, m)) < 1e-6
    blurred = torch.from_numpy(cv2.GaussianBlur(t[0, 0].numpy(), (0, 0), 2.0))[None, None]
    inverted = torch.roll(t, 32, dims=2)
    assert float(gradient_matching_loss(blurred, t, m)) > 0.002
    assert float(ssi_loss(inverted, t, m)) > float(ssi_loss(blurred, t, m)) > 1e-3
    # the gradient flows through the alignment
    loss = ssi_loss(affine * 1.0 + 0.05 * torch.sin(40 * t), t, m) + gradient_matching_loss(affine, t, m)
    loss.backward()
    assert affine.grad is not None and torch.isfinite(affine.grad).all()


def test_total_loss_extra_terms_off_by_default_and_on_by_weight():
    from uwdepth.refine.losses import ALL_LOSS_WEIGHTS, EXTRA_LOSS_WEIGHTS, gradient_matching_loss, ssi_loss

    assert set(EXTRA_LOSS_WEIGHTS) == {"ssi", "grad"} and not any(EXTRA_LOSS_WEIGHTS.values())
    assert set(ALL_LOSS_WEIGHTS) == set(LOSS_WEIGHTS) | set(EXTRA_LOSS_WEIGHTS)
    img, d = _scene(64, 64)
    m = d > 0
    t = relative_target(d, m)
    p = t * 0.9 + 0.01 * torch.cos(30 * t)
    base, parts = total_loss(img, p, t, m)
    assert "ssi" not in parts and "grad" not in parts
    total, parts = total_loss(img, p, t, m, weights={"ssi": 30.0, "grad": 15.0})
    assert parts["ssi"] == pytest.approx(float(ssi_loss(p, t, m)))
    assert parts["grad"] == pytest.approx(float(gradient_matching_loss(p, t, m)))
    assert float(total) == pytest.approx(float(base) + 30 * parts["ssi"] + 15 * parts["grad"], rel=1e-5)
