"""View synthesis (Yang et al. 2022, Eq. 1): warping with the true depth and pose reproduces the target."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ssl_scene as sc
from uwdepth.refine.ssl import geometry as G
from uwdepth.refine.ssl.losses import photometric_error

H, W = 64, 96


def _t(img):
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))[None].float()


def _d(depth):
    return torch.from_numpy(depth)[None, None].float()


@pytest.fixture(scope="module")
def pair():
    It, Dt, Is, K, T = sc.warp_pair(H, W)
    return It, Dt, Is, torch.from_numpy(K).float()[None], torch.from_numpy(T).float()[None]


def test_warp_with_true_depth_and_pose_reproduces_target(pair):
    It, Dt, Is, K, T = pair
    warped, valid = G.warp(_t(Is), _d(Dt), T, K)
    err = photometric_error(warped, _t(It))[valid]
    ident = photometric_error(_t(Is), _t(It))
    assert valid.float().mean() > 0.9
    # bilinear resampling of a band-limited texture: error ~1e-3 against ~0.16 for no warp
    assert err.mean() < 0.005
    assert ident.mean() > 20 * err.mean()


@pytest.mark.parametrize("factor", [0.7, 1.4])
def test_wrong_depth_or_pose_does_not(pair, factor):
    It, Dt, Is, K, T = pair
    warped, valid = G.warp(_t(Is), _d(Dt), T, K)
    good = photometric_error(warped, _t(It))[valid].mean()
    bad_depth = photometric_error(G.warp(_t(Is), _d(Dt * factor), T, K)[0], _t(It))[valid].mean()
    T_bad = T.clone()
    T_bad[:, :3, 3] *= factor
    bad_pose = photometric_error(G.warp(_t(Is), _d(Dt), T_bad, K)[0], _t(It))[valid].mean()
    assert bad_depth > 4 * good and bad_pose > 4 * good


def test_scale_ambiguity_depth_and_translation(pair):
    """Monocular view synthesis sees only depth / translation: scaling both changes nothing."""
    It, Dt, Is, K, T = pair
    T2 = T.clone()
    T2[:, :3, 3] *= 3.0
    a = G.warp(_t(Is), _d(Dt), T, K)[0]
    b = G.warp(_t(Is), _d(Dt * 3.0), T2, K)[0]
    assert torch.allclose(a, b, atol=1e-4)


def test_identity_pose_maps_every_pixel_to_itself():
    K = torch.from_numpy(sc.intrinsics(H, W)).float()[None]
    depth = torch.rand(1, 1, H, W) * 5 + 0.5
    uv, pts, valid = G.rigid_correspondence(depth, torch.eye(4)[None], K)
    grid = G.pixel_grid(H, W)[:2]
    assert torch.allclose(uv[0], grid, atol=1e-3)
    assert torch.allclose(pts[0, 2], depth.reshape(-1), atol=1e-5)
    assert valid.all()
    img = torch.rand(1, 3, H, W)
    assert torch.allclose(G.sample(img, uv), img, atol=1e-4)


def test_backproject_project_round_trip():
    K = torch.from_numpy(sc.intrinsics(H, W)).double()[None]
    depth = torch.rand(2, 1, H, W, dtype=torch.float64) + 1.0
    uv, z = G.project(G.backproject(depth, K.expand(2, 3, 3)), K.expand(2, 3, 3))
    assert torch.allclose(uv, G.pixel_grid(H, W, dtype=torch.float64)[None, :2].expand(2, 2, -1), atol=1e-9)
    assert torch.allclose(z.reshape(2, 1, H, W), depth)


def test_axis_angle_matches_rodrigues_and_is_a_rotation():
    rng = np.random.default_rng(0)
    r = rng.normal(size=(5, 3)) * 0.7
    r[0] = 0.0
    r[1] = 1e-6
    R = G.axis_angle_to_matrix(torch.from_numpy(r))
    for i in range(5):
        np.testing.assert_allclose(R[i].numpy(), sc.rodrigues(r[i]), atol=1e-9)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(R @ R.transpose(1, 2), eye.expand(5, 3, 3), atol=1e-9)


def test_axis_angle_gradcheck():
    r = (torch.randn(3, 3, dtype=torch.float64) * 0.5).requires_grad_()
    assert torch.autograd.gradcheck(G.axis_angle_to_matrix, (r,))
    z = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(G.axis_angle_to_matrix, (z,))


def test_scale_intrinsics_matches_resized_camera():
    K0 = sc.intrinsics(64, 96)
    K1 = G.scale_intrinsics(K0, from_size=(64, 96), to_size=(128, 192))
    np.testing.assert_allclose(K1, sc.intrinsics(128, 192), atol=1e-9)
    Kt = G.scale_intrinsics(torch.from_numpy(K0), from_size=(64, 96), to_size=(32, 48))
    np.testing.assert_allclose(Kt.numpy(), sc.intrinsics(32, 48), atol=1e-9)


def test_shape_errors():
    K = torch.eye(3)[None]
    with pytest.raises(ValueError, match="depth"):
        G.backproject(torch.ones(1, 2, 4, 4), K)
    with pytest.raises(ValueError, match="K"):
        G.backproject(torch.ones(1, 1, 4, 4), torch.eye(4)[None])
    with pytest.raises(ValueError, match="axis_angle"):
        G.axis_angle_to_matrix(torch.zeros(3))


def test_invert_pose_matches_matrix_inverse():
    aa = torch.tensor([[0.1, -0.2, 0.05], [0.0, 0.3, 0.0]])
    T = G.pose_to_matrix(aa, torch.tensor([[0.3, -0.1, 1.2], [0.0, 0.0, -0.5]]))
    inv = G.invert_pose(T)
    assert torch.allclose(inv, torch.linalg.inv(T), atol=1e-6)
    assert torch.allclose(inv @ T, torch.eye(4).expand(2, 4, 4), atol=1e-6)


def test_warp_with_the_renderers_depth_and_poses_reconstructs_the_target(tmp_path):
    # across modules: a uwprior.synth sequence (poses.txt camera-to-world, dataset.json K, z-depth)
    # through the SSL warp with T_t2s = inv(P_s) P_t; the inverted pose must do much worse
    import json

    from uwprior.io import open_dataset
    from uwprior.synth import write_dataset
    from uwprior.synth.camera import invert, read_poses

    root = write_dataset(tmp_path / "s", kind="sequence", n=3, seed=0, size=(120, 160), water="I",
                         effects="none")
    ds = open_dataset(root)
    k = json.loads((root / "dataset.json").read_text())["intrinsics"]
    K = torch.tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]], dtype=torch.float32)[None]
    P = read_poses(root / "poses.txt")
    f = [ds.load(s) for s in ds.stems]
    img = [torch.from_numpy(np.ascontiguousarray(x.rgb.transpose(2, 0, 1)))[None] for x in f]
    t, s = 1, 2
    depth = torch.from_numpy(f[t].depth)[None, None]
    errs = []
    for T in (invert(P[s]) @ P[t], invert(P[t]) @ P[s]):
        out, valid = G.warp(img[s], depth, torch.from_numpy(T.astype(np.float32))[None], K)
        m = valid & (depth > 0)
        errs.append(float((out - img[t]).abs().mean(1, keepdim=True)[m].mean()))
    assert errs[0] < 0.01 and errs[0] < 0.3 * errs[1], errs
