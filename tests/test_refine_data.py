"""Tests for uwdepth.refine.data: physics-respecting augmentation and dataset items."""

import numpy as np
import pytest

from uwprior.errors import InputError
from uwdepth.refine.config import config_for
from uwdepth.refine.data import Augment, DepthFolders, augment_sample, collate
from uwdepth.refine.model import Preprocess

from refine_fixtures import write_tiny_dataset


def test_augment_keeps_channel_order_and_invalid_depth():
    rng = np.random.default_rng(0)
    h, w = 60, 80
    rgb = np.stack([np.full((h, w), 0.1), np.full((h, w), 0.4), np.full((h, w), 0.6)], 2).astype(np.float32)
    rgb *= rng.uniform(0.5, 1.0, (h, w, 1)).astype(np.float32)
    depth = np.ones((h, w), np.float32)
    depth[:, :20] = 0.0
    for seed in range(10):
        a, d = augment_sample(rgb, depth, (30, 40), np.random.default_rng(seed), Augment(noise=(0.0, 0.0)))
        assert a.shape == (30, 40, 3) and d.shape == (30, 40)
        # red stays the weakest channel everywhere: no hue or per-channel jitter
        assert np.all(a[..., 0] <= a[..., 1] + 1e-6) and np.all(a[..., 1] <= a[..., 2] + 1e-6)
        assert set(np.unique(d)) <= {0.0, 1.0}  # nearest-neighbour resize: no blended depths


def test_dataset_items_reproducible(tmp_path):
    root = write_tiny_dataset(tmp_path / "d", 3)
    pre = Preprocess(config_for("fused", input_size=(32, 48)))
    ds = DepthFolders([root], pre, size=(32, 48), seed=3)
    a, b = ds[1], ds[1]
    assert np.array_equal(a["rgb"].numpy(), b["rgb"].numpy())
    ds.set_epoch(1)
    assert not np.array_equal(a["rgb"].numpy(), ds[1]["rgb"].numpy())
    batch = collate([ds[0], ds[1]])
    assert batch["rgb"].shape == (2, 3, 32, 48) and batch["prior"].shape == (2, 3, 32, 48)
    assert batch["depth"].shape == (2, 1, 32, 48)
    rgb_only = DepthFolders([root], Preprocess(config_for("rgb", input_size=(32, 48))), size=(32, 48))
    assert "prior" not in rgb_only[0]


def test_dataset_errors(tmp_path):
    with pytest.raises(InputError):
        DepthFolders([tmp_path / "missing"], Preprocess(config_for("rgb")))


def test_camera_degradations_blur_compress_and_leave_the_geometry():
    from uwdepth.refine.data import camera_blur, jpeg_roundtrip, motion_kernel

    k = motion_kernel(7, 0.0)
    assert k.shape == (7, 7) and k.sum() == pytest.approx(1.0) and np.count_nonzero(k) == 7
    assert np.count_nonzero(motion_kernel(7, 90.0)[:, 3]) == 7  # vertical line
    rng = np.random.default_rng(0)
    h, w = 64, 96
    rgb = rng.random((h, w, 3)).astype(np.float32)  # white noise: all high frequency
    for seed in range(4):
        b = camera_blur(rgb, np.random.default_rng(seed))
        assert b.shape == rgb.shape and b.dtype == np.float32
        assert np.abs(np.diff(b, axis=1)).mean() < 0.7 * np.abs(np.diff(rgb, axis=1)).mean()
    smooth = np.repeat(np.linspace(0.1, 0.9, w, dtype=np.float32)[None, :, None], h, 0).repeat(3, 2)
    err = [np.abs(jpeg_roundtrip(rgb, q) - rgb).mean() for q in (95, 25)]
    assert err[0] < err[1]  # lower quality, larger error
    assert np.abs(jpeg_roundtrip(smooth, 90) - smooth).max() < 0.03
    depth = rng.uniform(1, 5, (h, w)).astype(np.float32)
    for seed in range(6):
        a0, d0 = augment_sample(rgb, depth, (32, 48), np.random.default_rng(seed), Augment())
        a1, d1 = augment_sample(rgb, depth, (32, 48), np.random.default_rng(seed), Augment(camera=1.0))
        # same crop and flip (the depth), another image; camera=0 draws nothing extra
        np.testing.assert_array_equal(d0, d1)
        assert np.abs(a1 - a0).mean() > 0.02 and a1.min() >= 0 and a1.max() <= 1
        r0, r1 = np.random.default_rng(seed), np.random.default_rng(seed)
        augment_sample(rgb, depth, (32, 48), r0, Augment())
        augment_sample(rgb, depth, (32, 48), r1, Augment(camera=0.0, jpeg=(10, 20)))
        assert r0.random() == r1.random()
