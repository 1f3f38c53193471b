"""Losses of Yang et al. 2022 (Eqs. 2-7): photometric/SSIM, auto-masking, smoothness, gradient,
depth/flow consistency and the occlusion mask M."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import ndimage

import ssl_scene as sc
from uwdepth.refine.ssl import geometry as G
from uwdepth.refine.ssl import losses as L
from uwdepth.refine.ssl.flow import flow_pair

H, W = 64, 96


def _t(img):
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float()


def test_photometric_zero_for_identical_and_positive_otherwise():
    x = torch.rand(2, 3, 16, 20)
    assert torch.allclose(L.ssim(x, x), torch.ones_like(x), atol=1e-5)
    assert L.photometric_error(x, x).abs().max() < 1e-5
    y = torch.roll(x, 1, dims=3)
    e = L.photometric_error(y, x)
    assert e.shape == (2, 1, 16, 20) and e.mean() > 0.1


def test_photometric_is_alpha_blend_of_ssim_and_l1():
    x, y = torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)
    e = L.photometric_error(y, x, alpha=0.85)
    ref = 0.425 * (1 - L.ssim(y, x)).mean(1, keepdim=True) + 0.15 * (y - x).abs().mean(1, keepdim=True)
    assert torch.allclose(e, ref, atol=1e-6)
    assert torch.allclose(L.photometric_error(y, x, alpha=0.0), (y - x).abs().mean(1, keepdim=True))


def test_min_reprojection_and_auto_mask():
    e1 = torch.tensor([[[[0.1, 0.5, 0.3]]]])
    e2 = torch.tensor([[[[0.2, 0.4, 0.9]]]])
    i1 = torch.tensor([[[[0.5, 0.5, 0.05]]]])  # third pixel: unwarped source already matches
    best, idx, keep = L.min_reprojection([e1, e2], [i1, i1])
    assert torch.allclose(best, torch.tensor([[[[0.1, 0.4, 0.3]]]]))
    assert idx.flatten().tolist() == [0, 1, 0]
    assert keep.flatten().tolist() == [True, True, False]
    m1 = torch.tensor([[[[False, True, True]]]])
    best, idx, keep = L.min_reprojection([e1, e2], None, [m1, torch.ones_like(m1)])
    assert idx.flatten().tolist() == [1, 1, 0] and keep.all()


def test_smoothness_zero_for_constant_and_scale_invariant():
    img = torch.rand(1, 3, 16, 16)
    assert L.smoothness(torch.full((1, 1, 16, 16), 0.3), img) == 0
    d = torch.rand(1, 1, 16, 16) + 0.1
    assert torch.isclose(L.smoothness(d, img), L.smoothness(5 * d, img), rtol=1e-5)
    # an edge in the image discounts a disparity edge at the same place
    d = torch.zeros(1, 1, 16, 16)
    d[..., 8:] = 1.0
    flat = torch.zeros(1, 3, 16, 16)
    edge = flat.clone()
    edge[..., 8:] = 1.0
    assert L.smoothness(d + 0.5, edge) < 0.5 * L.smoothness(d + 0.5, flat)


def test_sobel_gradient_of_a_ramp():
    ramp = torch.arange(20, dtype=torch.float32).repeat(10, 1)[None, None] * 0.01
    g = L.sobel_gradient(ramp)
    # Sobel x of a slope a per pixel is 8a; /4 -> 2a = 0.02 (interior)
    assert torch.allclose(g[..., 1:-1, 1:-1], torch.full_like(g[..., 1:-1, 1:-1], 0.02), atol=1e-5)
    assert L.sobel_gradient(torch.ones(1, 3, 8, 8)).max() < 1e-5


@pytest.fixture(scope="module")
def pair():
    It, Dt, Is, K, T = sc.warp_pair(H, W)
    return It, Dt, Is, torch.from_numpy(K).float()[None], torch.from_numpy(T).float()[None]


def test_consistency_zero_when_flow_and_depth_pose_agree(pair):
    It, Dt, Is, K, T = pair
    depth = torch.from_numpy(Dt)[None, None]
    uv, pts, valid = G.rigid_correspondence(depth, T, K)
    rigid_flow = (uv - G.pixel_grid(H, W)[None, :2]).reshape(1, 2, H, W)
    l_ci, l_cc = L.consistency(uv, pts, rigid_flow, K, valid)
    assert l_ci < 1e-4 and l_cc < 1e-5
    # a 2-pixel flow error shows up as ~2 px in pixel space
    l_ci2, l_cc2 = L.consistency(uv, pts, rigid_flow + torch.tensor([2.0, 0.0])[None, :, None, None], K, valid)
    assert abs(float(l_ci2) - 2.0) < 1e-3 and l_cc2 > 1e-3
    # camera-space term is in units of the mean depth: joint rescaling of depth and pose is free
    T3 = T.clone()
    T3[:, :3, 3] *= 3
    uv3, pts3, _ = G.rigid_correspondence(depth * 3, T3, K)
    _, l_cc3 = L.consistency(uv3, pts3, rigid_flow + torch.tensor([2.0, 0.0])[None, :, None, None], K, valid)
    assert torch.isclose(l_cc3, l_cc2, rtol=1e-3)


def test_consistency_with_opencv_flow_is_small_for_true_depth(pair):
    It, Dt, Is, K, T = pair
    fw, _ = flow_pair(It, Is)
    uv, pts, valid = G.rigid_correspondence(torch.from_numpy(Dt)[None, None], T, K)
    l_ci, _ = L.consistency(uv, pts, torch.from_numpy(fw.transpose(2, 0, 1))[None], K, valid)
    wrong = G.rigid_correspondence(torch.from_numpy(Dt * 0.5)[None, None], T, K)
    l_ci_wrong, _ = L.consistency(wrong[0], wrong[1], torch.from_numpy(fw.transpose(2, 0, 1))[None], K, valid)
    assert l_ci < 0.5 and l_ci_wrong > 3 * l_ci


def _mask(I1, I2):
    fw, bw = flow_pair(I1, I2)
    f = lambda a: torch.from_numpy(a.transpose(2, 0, 1))[None]  # noqa: E731
    return L.occlusion_mask(_t(I1), _t(I2), f(fw), f(bw))[0, 0].numpy()


def test_occlusion_mask_excludes_a_moving_object():
    """A textured disc (the "fish") moves 0.25 m sideways between the frames while the camera moves.

    M must drop the fish and the background it covers in the source frame, and keep the static
    background away from it; the same pixels without the fish are kept.
    """
    K = sc.intrinsics(H, W)
    T = sc.pose([0.01, 0.03, -0.01], [0.05, -0.02, 0.15])
    c0 = np.array([0.0, 0.0, 1.5])
    It, Dt, fish_t = sc.render(K, H, W, fish=(c0, 0.25))
    Is, _, fish_s = sc.render(K, H, W, T, fish=(c0 + np.array([0.25, 0.05, 0.0]), 0.25))
    # background pixels of the target that the fish hides in the source view
    _, D_bg, _ = sc.render(K, H, W)
    uv, _, _ = G.rigid_correspondence(torch.from_numpy(D_bg)[None, None], torch.from_numpy(T).float()[None],
                                      torch.from_numpy(K).float()[None])
    uv = uv[0].numpy().reshape(2, H, W)
    rows = np.clip(np.round(uv[1]).astype(int), 0, H - 1)
    cols = np.clip(np.round(uv[0]).astype(int), 0, W - 1)
    covered = fish_s[rows, cols] & ~fish_t
    moving = fish_t | covered
    far = ~ndimage.binary_dilation(moving, iterations=4)
    M = _mask(It, Is)
    assert moving.sum() > 500
    assert M[moving].mean() < 0.5
    assert M[far].mean() > 0.9
    M_static = _mask(sc.render(K, H, W)[0], sc.render(K, H, W, T)[0])
    assert M_static[moving].mean() > 0.9


def test_occlusion_mask_forward_backward_check():
    img = torch.rand(1, 3, 12, 16)
    fw = torch.zeros(1, 2, 12, 16)
    fw[:, 0] = 1.0
    good = L.occlusion_mask(img, torch.roll(img, 1, dims=3), fw, -fw)
    assert good[..., :-1].all() and not good[..., -1].any()  # last column leaves the image
    bad = L.occlusion_mask(img, torch.roll(img, 1, dims=3), fw, fw)  # |w_f + w_b| = 2 px > Th
    assert not bad.any()
