"""Tests for uwdepth.refine.fusion: the stated CD-Depth-style rule, on maps with known answers and
on a scene rendered with the image formation model."""

import numpy as np
import pytest

from uwdepth.refine.fusion import (CUES, DELTA, align_to, cue_score, hard_fusion, infer_with_spread,
                                   prior_spread, prior_transmission, soft_fusion)

from prior_scenes import B_WATER, BETA, depth_map, radiance, smooth_field


def _maps():
    h, w = 20, 30
    true = np.linspace(10.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, 1)  # top far
    net = true.copy()
    # the network is noisy (zero mean) in the far half
    net[:10] += np.random.default_rng(0).normal(0.0, 1.5, (10, w)).astype(np.float32)
    prior = 0.5 * true + 2.0  # right up to scale/shift everywhere
    t = np.linspace(0.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, 1)  # prior transmission, high = near
    return true, net, prior, t


def test_transmission_cue_takes_prior_where_far_and_network_where_near():
    true, net, prior, t = _maps()
    fused, conf = hard_fusion(net, prior, cue="transmission", transmission=t)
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
    fused, w = soft_fusion(net, prior, cue="transmission", transmission=t)
    assert w.min() >= 0 and w.max() <= 1
    assert w[t < DELTA - 0.25].min() > 0.99 and w[t > DELTA + 0.25].max() < 0.01
    hard, _ = hard_fusion(net, prior, cue="transmission", transmission=t)
    assert np.abs(fused - hard).mean() < np.abs(net - hard).mean() + 1e-6


def test_inverted_prior_is_not_used():
    true, net, prior, t = _maps()
    for cue in CUES:
        fused, conf = hard_fusion(net, -prior, cue=cue, transmission=t, net_spread=np.ones_like(net),
                                  others=[prior + 1.0])
        assert conf.sum() == 0 and np.array_equal(fused, net), cue


def test_cue_scores_follow_their_definitions():
    rng = np.random.default_rng(1)
    s_net = rng.uniform(0.1, 1.0, (8, 9)).astype(np.float32)
    s_pri = rng.uniform(0.1, 1.0, (8, 9)).astype(np.float32)
    np.testing.assert_allclose(cue_score("ratio", threshold=2.0, net_spread=s_net, prior_spread=s_pri),
                               np.log(s_net / s_pri) - np.log(2.0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cue_score("bins", threshold=1.5, net_spread=s_net),
                               np.log(s_net / np.median(s_net) / 1.5), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(cue_score("agreement", threshold=0.5, prior_spread=s_pri),
                               np.log(0.5 / (s_pri / np.median(s_pri))), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="needs net_spread"):
        cue_score("ratio", prior_spread=s_pri)
    with pytest.raises(ValueError, match="unknown fusion cue"):
        cue_score("oracle", net_spread=s_net)
    with pytest.raises(ValueError, match="> 0"):
        cue_score("bins", threshold=0.0, net_spread=s_net)


def test_alignment_and_prior_spread():
    true, net, prior, _ = _maps()
    a, s = align_to(true, prior)
    assert s == pytest.approx(2.0) and np.allclose(a, true, atol=1e-4)
    # 40 % of the prior is garbage: the trimmed fit stays exact on the rest, lstsq does not
    bad = prior.copy()
    bad[:, 18:] = 3.0 + np.random.default_rng(2).normal(0.0, 3.0, (20, 12))
    a_l, _ = align_to(true, bad)
    a_t, _ = align_to(true, bad, align="trimmed")
    assert np.abs(a_t - true)[:, :18].max() < 1e-3 < np.abs(a_l - true)[:, :18].mean()
    # agreeing priors have zero spread; one ordered against the network is left out
    assert np.allclose(prior_spread(true, a, [3.0 * prior - 1.0, -prior]), 0.0, atol=1e-4)
    # with nothing to agree with, the prior is never taken
    assert np.all(np.isinf(prior_spread(true, a, [-prior])))
    for cue in ("agreement", "ratio"):
        fused, conf = hard_fusion(net, prior, cue=cue, net_spread=np.ones_like(net), others=[-prior])
        assert conf.sum() == 0 and np.array_equal(fused, net)
        _, w = soft_fusion(net, prior, cue=cue, net_spread=np.ones_like(net), others=[-prior])
        assert w.max() == 0.0


def test_transmission_from_depth_and_errors():
    d = np.array([[0.0, 1.0], [2.0, 4.0]], np.float32)
    t = prior_transmission(d)
    assert t[0, 0] == 1.0 and t[1, 1] == 0.0
    assert prior_transmission(d, np.full((2, 2, 3), 0.5, np.float32)).shape == (2, 2)
    with pytest.raises(ValueError):
        hard_fusion(np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="align"):
        align_to(d, d, align="median")


def _split_scene():
    """A rendered scene (I = J t + B (1 - t)) whose left half has a dark-pixel texture (the
    colour cue works: the ULAD prior is right there) and whose right half has the water's own
    colour (no cue: the prior fails); the stand-in network is exact on the right and wrong on the
    left, with a large bin spread there."""
    import uwprior
    from uwprior.formation import render

    shape = (96, 128)
    depth = depth_map(shape, seed=3, near=1.0, far=10.0)
    left = np.zeros(shape, bool)
    left[:, : shape[1] // 2] = True
    J = np.where(left[..., None], radiance("dark", shape, seed=1), radiance("like_water", shape, seed=2))
    image = render(J, depth, BETA, B_WATER)
    rng = np.random.default_rng(0)
    net = np.where(left, depth + 12.0 * (smooth_field(shape, rng, 5.0) - 0.5), depth).astype(np.float32)
    spread = np.where(left, 1.0, 0.1).astype(np.float32)
    prior = uwprior.estimate(image, "ulad")
    others = [uwprior.estimate(image, m).depth for m in ("udcp", "mip", "ulap")]
    return depth, left, net, spread, prior, others


@pytest.mark.parametrize("cue, threshold", [("bins", 1.5), ("ratio", 2.0)])
def test_fusion_takes_each_region_from_the_right_estimate(cue, threshold):
    depth, left, net, spread, prior, others = _split_scene()
    aligned, s = align_to(net, prior.depth, align="trimmed")
    err_prior, err_net = np.abs(aligned - depth), np.abs(net - depth)
    # the premise: after alignment the prior is the better estimate on the left, the network on the right
    assert s > 0 and err_prior[left].mean() < 0.7 * err_net[left].mean()
    assert err_net[~left].max() == 0.0 < err_prior[~left].mean()
    fused, conf = hard_fusion(net, prior.depth, cue=cue, threshold=threshold, net_spread=spread,
                              others=others, align="trimmed")
    assert conf[~left].mean() < 0.02 and conf[left].mean() > 0.6
    np.testing.assert_array_equal(fused[conf == 0], net[conf == 0])
    np.testing.assert_allclose(fused[conf == 1], aligned[conf == 1], rtol=1e-6)
    err = np.abs(fused - depth)
    assert err[left].mean() < 0.85 * err_net[left].mean()
    assert err[~left].mean() < 0.1 * err_prior[~left].mean()


def test_network_spread_matches_infer():
    from uwdepth.refine.methods import _model

    model = _model("rgb")
    rgb = np.random.default_rng(0).uniform(0, 1, (48, 64, 3)).astype(np.float32)
    depth, spread = infer_with_spread(model, rgb)
    np.testing.assert_array_equal(depth, model.infer(rgb).depth)
    assert spread.shape == depth.shape and spread.dtype == np.float32
    assert np.all(spread >= 0) and np.all(spread <= model.config.max_depth - model.config.min_depth)
