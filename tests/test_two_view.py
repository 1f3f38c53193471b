"""Depth from a video's own two-view geometry (uwprior.temporal.two_view_depth, triangulated_depth)
and the ``uwdepth adapt --geometry`` term built on it (refine/ssl/adapt.py), on rendered sequences
with exact depth and poses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uwprior.errors import InputError
from uwprior.metrics import pose_correspondence, spearman
from uwprior.temporal import MIN_PARALLAX_DEG, triangulated_depth, two_view_depth


@pytest.fixture(scope="module")
def lateral():
    """A camera moving sideways past rocks (much parallax), 120x160, no haze effects."""
    from uwprior.synth.sequence import render_sequence

    fr = list(render_sequence(3, 5, (120, 160), water="IB", effects="none", kind="rocks", mode="lateral",
                              speed_m=0.3))
    return {"gt": [f["depth"] for f in fr], "rgb": [f["rgb"] for f in fr],
            "poses": np.stack([f["pose"] for f in fr]), "K": fr[0]["camera"].K}


def _motion(P, a, b):
    T = np.linalg.inv(P[b]) @ P[a]  # camera a -> camera b
    return T[:3, :3], T[:3, 3]


def test_exact_correspondences_give_the_rendered_depth_up_to_the_baseline(lateral):
    # frame 0's pixels where the truth says they land in frame 2: the essential matrix gives the
    # rendered motion (t of unit length) and triangulation the rendered depth / |t|
    g, P, K = lateral["gt"], lateral["poses"], lateral["K"]
    px, py, _, valid = pose_correspondence(g[0], g[2], K, P[0], P[2])
    R_true, t_true = _motion(P, 0, 2)
    z, R, t, par = two_view_depth(px, py, valid, K)
    np.testing.assert_allclose(R, R_true, atol=2e-3)
    np.testing.assert_allclose(t, t_true / np.linalg.norm(t_true), atol=5e-3)
    ok = np.isfinite(z)
    assert ok.sum() > 0.5 * valid.sum() and not (ok & ~valid).any()
    rel = np.abs(z[ok] * np.linalg.norm(t_true) - g[0][ok]) / g[0][ok]
    assert np.median(rel) < 5e-3 and np.percentile(rel, 95) < 0.03
    # the parallax is the angle at the rendered point between the rays to the two true camera centres
    assert np.array_equal(np.isfinite(par), ok)
    v, u = np.nonzero(ok)
    X = np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)]).astype(float) * g[0][ok]  # camera 0 frame
    c = -R_true.T @ t_true
    a, b = -X, c[:, None] - X
    true_deg = np.degrees(np.arccos((a * b).sum(0) / np.linalg.norm(a, axis=0) / np.linalg.norm(b, axis=0)))
    assert np.median(np.abs(par[ok] - true_deg) / true_deg) < 0.01


def test_small_parallax_is_dropped_and_no_correspondence_is_none(lateral):
    g, P, K = lateral["gt"], lateral["poses"], lateral["K"]
    px, py, _, valid = pose_correspondence(g[0], g[1], K, P[0], P[1])
    n_default = np.isfinite(two_view_depth(px, py, valid, K)[0]).sum()
    n_strict = np.isfinite(two_view_depth(px, py, valid, K, min_parallax_deg=8 * MIN_PARALLAX_DEG)[0]).sum()
    assert n_strict < n_default  # the far pixels have less parallax
    assert two_view_depth(px, py, np.zeros_like(valid), K) is None
    # no motion at all: every pixel stays where it is, nothing to triangulate
    jj, ii = np.meshgrid(np.arange(160.0), np.arange(120.0))
    still = two_view_depth(jj, ii, np.ones((120, 160), bool), K)
    assert still is None or not np.isfinite(still[0]).any()


def test_triangulated_depth_from_real_flow_ranks_the_scene(lateral):
    # DIS flow of frame 2 against frames 1 and 3: depth of median 1 that ranks the rendered depth
    # (measured: Spearman 0.992 on 56 % of the frame, 72 % is scene); one pair alone ranks it too
    g, rgb, K = lateral["gt"], lateral["rgb"], lateral["K"]
    z = triangulated_depth(rgb[2], [rgb[1], rgb[3]], K)
    ok = np.isfinite(z) & (g[2] > 0)
    assert ok.mean() > 0.4
    assert np.median(z[np.isfinite(z)]) == pytest.approx(1.0)
    assert spearman(z[ok], g[2][ok]) > 0.97
    z2, par = triangulated_depth(rgb[2], [rgb[1], rgb[3]], K, return_parallax=True)
    np.testing.assert_array_equal(z2, z)
    assert np.array_equal(np.isfinite(par), np.isfinite(z)) and np.nanmin(par) >= MIN_PARALLAX_DEG
    # farther pixels have less parallax (the relative error of their depth is larger)
    near, far = ok & (g[2] < np.median(g[2][ok])), ok & (g[2] >= np.median(g[2][ok]))
    assert np.median(par[near]) > 1.5 * np.median(par[far])
    assert triangulated_depth(rgb[2], [rgb[3]], K) is None  # one pair cannot be checked
    one = triangulated_depth(rgb[2], [rgb[3]], K, min_pairs=1)
    ok1 = np.isfinite(one) & (g[2] > 0)
    assert ok1.mean() > 0.4 and spearman(one[ok1], g[2][ok1]) > 0.95
    assert triangulated_depth(rgb[2], [rgb[2]], K, min_pairs=1) is None  # the same frame: no motion
    # two pairs that rank the pixels differently (frame 3's view of frame 2 mirrored): no depth
    assert triangulated_depth(rgb[2], [rgb[3], rgb[1][:, ::-1]], K, min_pairs=1) is None


def test_geometry_loss_is_scale_free_and_skips_uncovered_frames():
    from uwdepth.refine.ssl.adapt import geometry_loss

    rng = np.random.default_rng(0)
    d = torch.from_numpy(rng.uniform(0.1, 1.0, (2, 1, 8, 12)).astype(np.float32))
    m = torch.ones_like(d, dtype=torch.bool)
    assert float(geometry_loss(d, 3.0 * d, m)) == pytest.approx(0.0, abs=1e-6)
    assert float(geometry_loss(d, d ** 2, m)) > 0.1
    # frame 1's target is wrong but not covered: only frame 0 (exact) counts
    z = torch.cat([5.0 * d[:1], d[1:] ** 3])
    m[1] = False
    assert float(geometry_loss(d, z, m)) == pytest.approx(0.0, abs=1e-6)
    assert float(geometry_loss(d, z, torch.zeros_like(m))) == 0.0


def test_geometry_loss_weights_pixels_and_takes_the_weighted_median():
    from uwdepth.refine.ssl.adapt import KEEP_EPS, _weighted_median, geometry_loss

    rng = np.random.default_rng(1)
    x = rng.normal(size=101)
    w = rng.uniform(0.1, 1.0, 101)
    # reference: the smallest x whose cumulative weight reaches half the total
    order = np.argsort(x)
    ref = x[order][np.searchsorted(np.cumsum(w[order]), 0.5 * w.sum())]
    assert float(_weighted_median(torch.from_numpy(x), torch.from_numpy(w))) == ref
    assert float(_weighted_median(torch.from_numpy(x), torch.ones(101, dtype=torch.float64))) == np.median(x)
    # a frame whose geometry is exact on a third of its pixels and 40 % off elsewhere: weights that
    # favour the exact third lower the term in proportion to the weight left on the rest
    d = torch.from_numpy(rng.uniform(0.1, 1.0, (1, 1, 9, 12)))
    good = torch.zeros_like(d, dtype=torch.bool)
    good[..., :4] = True
    z = torch.where(good, 2.0 * d, 2.8 * d)
    plain = float(geometry_loss(d, z, torch.ones_like(d)))
    weighted = float(geometry_loss(d, z, torch.where(good, 1.0, 0.1).to(d.dtype)))
    share_bad = 0.1 * 72 / (36 + 0.1 * 72)  # the bad pixels' share of the weight
    off = np.hypot(np.log(1.4), KEEP_EPS) - KEEP_EPS  # the term's soft |log 1.4|
    assert plain == pytest.approx(off * 36 / 108, rel=1e-3)  # plain median: the bad log ratio
    assert weighted == pytest.approx(off * share_bad, rel=1e-3)  # weighted median: the good one
    assert weighted < 0.6 * plain


def test_adapt_with_geometry_moves_the_network_towards_the_triangulated_depth(tmp_path):
    """A few steps of --geometry lower the geometry term on the triplets the network trained on;
    the term and its targets are in the run's log, and a config without targets is refused."""
    from uwdepth.refine.ssl.adapt import AdaptConfig, AdaptData, adapt, adapt_losses, geometry_targets, load_base
    from uwdepth.refine.ssl.data import TripletSet, load_sequences
    from uwdepth.refine.ssl.nets import PoseNet
    from uwprior.synth import write_dataset

    size = (96, 128)
    seq = write_dataset(tmp_path / "seq", kind="sequence", n=7, seed=3, size=size, effects="none",
                        speed_m=0.3, scene_kind="rocks", mode="lateral")
    triplets = TripletSet(load_sequences(frames=seq), size, multiple=8)
    data = AdaptData(triplets, load_base(), geometry_gap=2)  # default: every determined pixel weighs 1
    assert data.geo.shape == data.ref.shape and (data.geo_weight > 0).float().mean() > 0.3
    assert set(data.geo_weight.unique().tolist()) == {0.0, 1.0}
    assert list(data.geo_cover) == [0] and data.geo_cover[0] == pytest.approx(float((data.geo_weight > 0).float().mean()))
    # a video whose targets cover less than the gate asks: no targets at all, its cover still reported
    geo, weight, cover = geometry_targets(triplets, gap=2, min_cover=data.geo_cover[0] + 0.01)
    assert torch.equal(geo, data.geo) and not weight.any() and cover == data.geo_cover
    weighted = AdaptData(triplets, load_base(), geometry_gap=2, geometry_parallax=5.0)
    assert torch.equal(weighted.geo_weight > 0, data.geo_weight > 0) and torch.equal(weighted.geo, data.geo)
    w = weighted.geo_weight[weighted.geo_weight > 0]
    assert float(w.max()) < 1.0 and float(w.min()) > 0.0 and float(w.std()) > 0.01  # parallax weights
    # --geometry-far 0.75: each frame keeps its nearer three quarters of the targets, same depths,
    # same cover (the gate per video does not move)
    near = AdaptData(triplets, load_base(), geometry_gap=2, geometry_far=0.75)
    assert torch.equal(near.geo, data.geo) and near.geo_cover == data.geo_cover
    for k in range(len(data)):
        full, kept = data.geo_weight[k] > 0, near.geo_weight[k] > 0
        if not full.any():
            continue
        assert bool((kept <= full).all()) and 0.70 < float(kept.sum() / full.sum()) <= 0.76
        z = data.geo[k][full]
        assert float(data.geo[k][kept].max()) <= float(torch.quantile(z.double(), 0.75)) + 1e-6
    # targets from the full-resolution DIS preset: other depths, about the same cover
    fine = AdaptData(triplets, load_base(), geometry_gap=2, geometry_flow="full")
    assert not torch.equal(fine.geo, data.geo) and abs(fine.geo_cover[0] - data.geo_cover[0]) < 0.2
    with pytest.raises(InputError, match="geometry-flow"):
        AdaptConfig(geometry_flow="fast")
    cfg = AdaptConfig(height=size[0], width=size[1], batch_size=2, save_every=1000, steps=30, lr=2e-4,
                      lr_warmup=2, poses="pnp", geometry=5.0, keep_close=0.1)
    all_ = np.arange(len(data))
    with torch.no_grad():
        before = adapt_losses(load_base(), PoseNet(), data.batch(all_), cfg).geometry
    adapt(triplets, cfg, tmp_path / "run", progress=False, data=data)
    with torch.no_grad():
        after = adapt_losses(load_base(str(tmp_path / "run" / "model.pt")), PoseNet(), data.batch(all_), cfg).geometry
    assert after < before - 0.005, (before, after)
    with pytest.raises(ValueError, match="geometry"):
        adapt_losses(load_base(), PoseNet(), AdaptData(triplets, load_base()).batch([0]), cfg)


def test_cli_adapt_geometry_logs_the_term(tmp_path, capsys):
    import json

    from uwdepth.cli.main import main
    from uwprior.synth import write_dataset

    seq = write_dataset(tmp_path / "seq", kind="sequence", n=6, seed=4, size=(96, 128), effects="none",
                        speed_m=0.3, scene_kind="rocks", mode="lateral")
    run = tmp_path / "run"
    rc = main(["adapt", "--frames", str(seq), "--out", str(run), "--steps", "3", "--pose-warmup", "0",
               "--size", "96x128", "--geometry", "2", "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "two-view geometry determines" in printed and "no geometry term" not in printed
    assert json.loads((run / "config.json").read_text())["geometry"] == 2.0
    last = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines()][-1]
    assert last["geometry"] > 0
    # a run written before the geometry term existed ran without it: it resumes as --geometry 0
    ck = torch.load(run / "checkpoint.pt", weights_only=True)
    del ck["adapt"]["config"]["geometry"]
    torch.save(ck, run / "checkpoint.pt")
    base = ["adapt", "--frames", str(seq), "--out", str(run), "--steps", "4", "--pose-warmup", "0",
            "--size", "96x128", "--quiet", "--resume"]
    capsys.readouterr()
    assert main(base + ["--geometry", "2"]) == 2 and "geometry" in capsys.readouterr().err
    assert main(base) == 0
    capsys.readouterr()
    rc = main(["adapt", "--frames", str(seq), "--out", str(tmp_path / "r2"), "--geometry", "-1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "--geometry" in err


def test_geometry_order_loss_sees_only_the_order_and_skips_uncovered_frames():
    from uwdepth.refine.ssl.adapt import GEOMETRY_MIN_COVER, geometry_loss, geometry_order_loss

    rng = np.random.default_rng(1)
    d = torch.from_numpy(rng.uniform(0.1, 1.0, (2, 1, 16, 20)).astype(np.float32))
    m = torch.ones_like(d, dtype=torch.bool)
    g = torch.Generator().manual_seed(0)
    agree = float(geometry_order_loss(d, d, m, generator=g))
    assert agree < 1e-3  # same order: only the soft hinge's tail
    # a monotone distortion of the targets (far ones compressed) changes the shape term, not this one
    squashed = torch.log1p(5.0 * d)
    assert float(geometry_loss(d, squashed, m)) > 0.05
    assert float(geometry_order_loss(d, squashed, m, generator=g)) == pytest.approx(agree, abs=1e-3)
    # reversed order: about the mean |log D_i - log D_j| of the counted pairs
    assert float(geometry_order_loss(d, 1.0 / d, m, generator=g)) > 0.3
    # the reversed frame not covered: only the agreeing one counts; nothing covered: 0
    z = torch.cat([d[:1], 1.0 / d[1:]])
    m[1] = False
    assert float(geometry_order_loss(d, z, m, generator=g)) < 1e-3
    assert float(geometry_order_loss(d, z, torch.zeros_like(m), generator=g)) == 0.0
    sparse = torch.zeros_like(m)
    sparse.view(2, -1)[:, 0] = True  # one pixel per frame: below GEOMETRY_MIN_COVER
    assert 1 / sparse[0].numel() < GEOMETRY_MIN_COVER
    assert float(geometry_order_loss(d, 1.0 / d, sparse, generator=g)) == 0.0
    # the gradient pushes a wrongly ordered pair apart the right way
    x = d.clone().requires_grad_(True)
    geometry_order_loss(x, 1.0 / d, torch.ones_like(m), generator=g).backward()
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().sum()) > 0
