"""Tests for uwdepth.refine.fusion: the stated CD-Depth-style rule, on maps with known answers."""

import numpy as np
import pytest

from uwdepth.refine.fusion import DELTA, hard_fusion, prior_transmission, soft_fusion


def _maps():
    h, w = 20, 30
    true = np.linspace(10.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, 1)  # top far
    net = true.copy()
    # the network is noisy (zero mean) in the far half
    net[:10] += np.random.default_rng(0).normal(0.0, 1.5, (10, w)).astype(np.float32)
    prior = 0.5 * true + 2.0  # right up to scale/shift everywhere
    t = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, 1)  # prior transmission, high = near
    return true, net, prior, t


def test_hard_fusion_takes_prior_where_far_and_network_where_near():
    true, net, prior, t = _maps()
    fused, conf = hard_fusion(net, prior, transmission=t)
    assert conf.dtype == np.uint8 and set(np.unique(conf)) <= {0, 1}
    np.testing.assert_array_equal(conf, (t < DELTA).astype(np.uint8))
    near = conf == 0
    np.testing.assert_array_equal(fused[near], net[near])
    # far pixels hold the prior aligned to the network by least squares (reference: np.polyfit)
    far = conf == 1
    s, t0 = np.polyfit(prior.ravel().astype(np.float64), net.ravel().astype(np.float64), 1)
    np.testing.assert_allclose(fused[far], (s * prior + t0)[far], rtol=1e-4)
    assert np.abs(fused[far] - true[far]).mean() < np.abs(net[far] - true[far]).mean()


def test_soft_fusion_weights_and_limits():
    true, net, prior, t = _maps()
    fused, w = soft_fusion(net, prior, transmission=t)
    assert w.min() >= 0 and w.max() <= 1
    assert w[t < DELTA - 0.25].min() > 0.99 and w[t > DELTA + 0.25].max() < 0.01
    hard, _ = hard_fusion(net, prior, transmission=t)
    assert np.abs(fused - hard).mean() < np.abs(net - hard).mean() + 1e-6


def test_inverted_prior_is_not_used():
    true, net, prior, t = _maps()
    fused, conf = hard_fusion(net, -prior, transmission=t)
    assert conf.sum() == 0 and np.array_equal(fused, net)


def test_transmission_from_depth_and_errors():
    d = np.array([[0.0, 1.0], [2.0, 4.0]], np.float32)
    t = prior_transmission(d)
    assert t[0, 0] == 1.0 and t[1, 1] == 0.0
    assert prior_transmission(d, np.full((2, 2, 3), 0.5, np.float32)).shape == (2, 2)
    with pytest.raises(ValueError):
        hard_fusion(np.zeros((2, 2)), np.zeros((3, 2)))
