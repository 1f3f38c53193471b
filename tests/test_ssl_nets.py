"""DepthNet / PoseNet shapes, output ranges and the disparity-to-depth mapping."""

from __future__ import annotations

import pytest
import torch

from uwdepth.refine.ssl.nets import (DepthNet, DepthNetConfig, ModelConfig, PoseNet, PoseNetConfig,
                                     disp_to_depth)


def test_depthnet_four_scales_in_unit_interval():
    torch.manual_seed(0)
    net = DepthNet().eval()
    out = net(torch.rand(2, 3, 64, 96))
    assert [tuple(d.shape) for d in out] == [(2, 1, 64, 96), (2, 1, 32, 48), (2, 1, 16, 24), (2, 1, 8, 12)]
    assert all(((d > 0) & (d < 1)).all() for d in out)
    depth = net.depth(torch.rand(1, 3, 64, 96))
    c = net.config
    assert depth.shape == (1, 1, 64, 96)
    assert (depth >= c.min_depth).all() and (depth <= c.max_depth).all()


def test_disp_to_depth_bounds_and_order():
    d = disp_to_depth(torch.tensor([0.0, 0.5, 1.0]), min_depth=0.1, max_depth=100.0)
    assert torch.allclose(d[[0, 2]], torch.tensor([100.0, 0.1]))
    assert d[0] > d[1] > d[2]  # larger disparity = nearer


def test_posenet_outputs_small_motion_at_init():
    torch.manual_seed(0)
    aa, t = PoseNet()(torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64))
    assert aa.shape == (2, 3) and t.shape == (2, 3)
    assert aa.abs().max() < 0.1 and t.abs().max() < 0.1


def test_resnet18_option_builds_and_runs():
    net = DepthNet(DepthNetConfig(encoder="resnet18", decoder_channels=(16, 32, 64, 128, 256)))
    n = sum(p.numel() for p in net.encoder.parameters())
    assert 10e6 < n < 12.5e6  # ResNet-18 without its classifier has 11.2 M parameters
    assert net(torch.rand(1, 3, 64, 64))[0].shape == (1, 1, 64, 64)
    assert PoseNet(PoseNetConfig(encoder="resnet18"))(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64))[0].shape == (1, 3)


def test_config_round_trip_and_errors():
    cfg = ModelConfig(depth=DepthNetConfig(width=0.5), pose=PoseNetConfig(head_channels=64))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="encoder"):
        DepthNetConfig(encoder="vgg19")
    with pytest.raises(ValueError, match="multiples of 32"):
        DepthNet()(torch.rand(1, 3, 60, 64))
    with pytest.raises(ValueError, match="PoseNet"):
        PoseNet()(torch.rand(1, 3, 64, 64), torch.rand(1, 3, 32, 64))


def test_init_depth_sets_the_untrained_prediction():
    torch.manual_seed(0)
    net = DepthNet(DepthNetConfig(init_depth=3.0)).eval()
    d = net.depth(torch.rand(1, 3, 64, 64)).detach()
    assert 1.5 < float(d.median()) < 6.0  # zero-bias default: ~0.2
    with pytest.raises(ValueError, match="init_depth"):
        DepthNetConfig(init_depth=500.0)
