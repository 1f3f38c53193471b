"""Tests for uwdepth.refine.model / config / bins: variants, shapes, parameter counts, gradient
flow, checkpoints (round trip, other config, corrupt file)."""

import numpy as np
import pytest
import torch

from uwprior.errors import InputError
from uwdepth.refine.bins import AdaptiveBins, bin_centers
from uwdepth.refine.config import ModelConfig, config_for
from uwdepth.refine.model import count_parameters, create_model, load_model, prior_stack, save_checkpoint

SMALL = dict(input_size=(64, 96))


def _inputs(cfg, b=2):
    h, w = cfg.input_size
    g = torch.Generator().manual_seed(0)
    rgb = torch.rand(b, 3, h, w, generator=g)
    prior = torch.rand(b, cfg.prior_channels, h, w, generator=g) if cfg.uses_prior else None
    return rgb if cfg.uses_rgb else None, prior


@pytest.mark.parametrize("variant", ["fused", "rgb", "prior"])
def test_variant_shapes_and_range(variant):
    cfg = config_for(variant, **SMALL)
    model, _ = create_model(cfg)
    with torch.no_grad():
        out = model.eval()(*_inputs(cfg))
    assert out["depth"].shape == (2, 1, 64, 96)
    assert out["depth_low"].shape == (2, 1, 16, 24)  # decoder ends at 1/4
    d = out["depth"]
    assert float(d.min()) >= cfg.min_depth - 1e-6 and float(d.max()) <= cfg.max_depth + 1e-6
    assert out["centers"].shape == (2, cfg.bins)


def test_parameter_counts():
    n = {v: count_parameters(create_model(config_for(v))[0]) for v in ("fused", "rgb", "prior", "ulad-paper")}
    assert n["fused"] <= 2_500_000
    assert n["rgb"] < n["fused"] and n["prior"] < n["fused"]
    assert n["ulad-paper"] > 6 * n["fused"]  # built, not run at full resolution
    m = create_model(config_for("fused"))[0]
    assert m.rgb_encoder is not None and m.prior_encoder is not None and "32" in m.fusion
    assert create_model(config_for("rgb"))[0].prior_encoder is None
    assert create_model(config_for("prior"))[0].rgb_encoder is None


def test_ulad_paper_runs_small():
    cfg = config_for("ulad-paper", input_size=(64, 64))
    model, _ = create_model(cfg)
    out = model.eval()(*_inputs(cfg, b=1))
    assert out["depth_low"].shape == (1, 1, 32, 32)  # decoder ends at 1/2
    assert "16" in model.fusion and len(model.fusion["32"]) == 2


def test_gradients_reach_both_encoders_and_fusion():
    cfg = config_for("fused", **SMALL)
    model, _ = create_model(cfg)
    out = model.train()(*_inputs(cfg))
    out["depth"].mean().backward()
    for name in ("rgb_encoder", "prior_encoder", "fusion", "decoder", "head"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    # both cross blocks of the fusion layer get a gradient
    fl = model.fusion["32"][0]
    for blk in (fl.cross_ab, fl.cross_ba):
        assert float(blk.x_proj.grad.abs().sum()) > 0


def test_forward_rejects_wrong_inputs():
    cfg = config_for("fused", **SMALL)
    model, _ = create_model(cfg)
    rgb, prior = _inputs(cfg)
    with pytest.raises(ValueError, match="prior"):
        model(rgb, None)
    with pytest.raises(ValueError, match="prior"):
        model(rgb, prior[:, :1])


def test_preprocess_and_infer_shapes():
    cfg = config_for("fused", **SMALL)
    model, pre = create_model(cfg)
    rgb = np.random.default_rng(0).random((50, 70, 3)).astype(np.float32)
    x = pre(rgb)
    assert x["rgb"].shape == (3, 64, 96) and x["prior"].shape == (3, 64, 96)
    out = model.infer(rgb)
    assert out.depth.shape == (50, 70) and out.depth.dtype == np.float32
    assert out.kind == "relative" and out.info["variant"] == "fused"
    with pytest.raises(InputError, match="gray"):
        model.infer(rgb[..., 0])


def test_prior_stack_other_methods():
    rgb = np.random.default_rng(0).random((32, 40, 3)).astype(np.float32)
    s = prior_stack(rgb, ("ais", "ulad"), patch=3)
    assert s.shape == (4, 32, 40) and s.dtype == np.float32
    assert ModelConfig(prior_maps=("ais", "ulad")).prior_channels == 4


def test_config_roundtrip_and_errors():
    cfg = config_for("fused", fusion=((16, 1), (32, 1)))
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        ModelConfig(variant="nope")
    with pytest.raises(ValueError):
        ModelConfig(fusion=((8, 1),))
    with pytest.raises(ValueError):
        ModelConfig.from_dict({"variant": "fused", "bogus": 1})


def test_checkpoint_roundtrip_mismatch_and_corrupt(tmp_path):
    cfg = config_for("fused", **SMALL)
    model, _ = create_model(cfg)
    p = save_checkpoint(tmp_path / "m.pt", model)
    loaded, _ = load_model(p, config=cfg)
    x = _inputs(cfg)
    with torch.no_grad():
        assert torch.allclose(model.eval()(*x)["depth"], loaded(*x)["depth"], atol=1e-6)
    with pytest.raises(InputError, match="another config"):
        load_model(p, config=config_for("rgb", **SMALL))
    half = save_checkpoint(tmp_path / "h.pt", model, half=True)
    assert half.stat().st_size < 0.6 * p.stat().st_size
    load_model(half)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(p.read_bytes()[:1000])
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_model(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(InputError, match="not a uwdepth refine checkpoint"):
        load_model(other)
    # config and weights that disagree (edited file) are refused too
    obj = torch.load(p, weights_only=True)
    obj["config"] = config_for("rgb", **SMALL).to_dict()
    torch.save(obj, tmp_path / "edited.pt")
    with pytest.raises(InputError, match="do not match"):
        load_model(tmp_path / "edited.pt")
    with pytest.raises(InputError, match="no such"):
        load_model(tmp_path / "missing.pt")


def test_bins_centres_and_head():
    w = torch.full((1, 4), 0.25)
    c = bin_centers(w, 0.0, 1.0)
    assert torch.allclose(c, torch.tensor([[0.125, 0.375, 0.625, 0.875]]))
    head = AdaptiveBins(8, bins=16, embed=16, queries=8, patch=4, layers=1)
    d, cent = head(torch.randn(2, 8, 6, 10))
    assert d.shape == (2, 1, 6, 10) and cent.shape == (2, 16)
    assert torch.all(cent[:, 1:] > cent[:, :-1])
    assert head(torch.randn(1, 8, 3, 3))[0].shape == (1, 1, 3, 3)  # smaller than one patch


def test_variants_are_presets_of_explicit_fields():
    from uwdepth.refine.config import PRESETS, ModelConfig

    assert (config_for("rgb").rgb_branch, config_for("rgb").prior_branch) == (True, False)
    assert (config_for("prior").rgb_branch, config_for("prior").prior_branch) == (False, True)
    assert config_for("fused").cross_fusion and not config_for("rgb").cross_fusion
    assert ModelConfig(variant="prior") == config_for("prior")  # branch fields come from the preset
    # a config stored before the branch fields existed (the shipped weights) loads unchanged
    old = {k: v for k, v in config_for("rgb").to_dict().items() if k not in ("rgb_branch", "prior_branch")}
    assert ModelConfig.from_dict(old) == config_for("rgb")
    with pytest.raises(ValueError, match="rgb_branch or prior_branch"):
        config_for("fused", rgb_branch=False, prior_branch=False)
    assert set(PRESETS) == {"fused", "rgb", "prior", "ulad-paper"}


def _plain_eval_depth(model, rgb):
    """Reference of DepthNet.infer: preprocessing, eval-mode forward of the network itself
    (unfolded BatchNorm, default memory format), the head's depth resized once, bilinearly, to the
    input's size."""
    x = model.preprocess(rgb)
    was = model.training
    model.eval()
    with torch.no_grad():
        out = model(x["rgb"][None] if model.config.uses_rgb else None,
                    x["prior"][None] if "prior" in x else None)["depth_low"]
        out = torch.nn.functional.interpolate(out, size=rgb.shape[:2], mode="bilinear", align_corners=False)
    model.train(was)
    return out[0, 0].numpy()


def _randomise_batchnorm(model, seed=0):
    # non-trivial running statistics and affine parameters, so that folding them is exercised
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=g) * 0.2)
                m.running_var.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.weight.copy_(torch.rand(m.num_features, generator=g) + 0.5)
                m.bias.copy_(torch.randn(m.num_features, generator=g) * 0.1)


@pytest.mark.parametrize("variant", ["fused", "rgb", "prior"])
def test_infer_folded_copy_equals_plain_network_and_follows_training(variant):
    torch.manual_seed(0)
    model, _ = create_model(config_for(variant, **SMALL))
    _randomise_batchnorm(model)
    rgb = np.random.default_rng(1).random((50, 70, 3)).astype(np.float32)
    model.train()
    np.testing.assert_allclose(model.infer(rgb).depth, _plain_eval_depth(model, rgb), atol=1e-5)
    assert model.training  # infer leaves the network's own mode and layers alone
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert not any(k.startswith("_inference") for k in model.state_dict())
    # a training step changes weights and BatchNorm statistics: infer must see the new network
    before = model.infer(rgb).depth
    opt = torch.optim.SGD(model.parameters(), lr=0.5)
    rgb_t, prior_t = _inputs(model.config)
    model(rgb_t, prior_t)["depth"].mean().backward()
    opt.step()
    after = model.infer(rgb).depth
    assert np.abs(after - before).max() > 1e-4
    np.testing.assert_allclose(after, _plain_eval_depth(model, rgb), atol=1e-5)
    # loading other weights in place is seen as well
    other, _ = create_model(config_for(variant, **SMALL))
    model.load_state_dict(other.state_dict())
    np.testing.assert_allclose(model.infer(rgb).depth, _plain_eval_depth(other, rgb), atol=1e-5)


@pytest.mark.parametrize("variant", ["fused", "prior"])
def test_infer_flip_averages_the_mirrored_prediction(variant):
    torch.manual_seed(0)
    model, _ = create_model(config_for(variant, **SMALL))
    _randomise_batchnorm(model, seed=3)
    rgb = np.random.default_rng(2).random((64, 96, 3)).astype(np.float32)
    mirrored = np.ascontiguousarray(rgb[:, ::-1])
    # reference: priors recomputed on the mirror image, not mirrored
    want = 0.5 * (_plain_eval_depth(model, rgb) + _plain_eval_depth(model, mirrored)[:, ::-1])
    got = model.infer(rgb, flip=True).depth
    np.testing.assert_allclose(got, want, atol=1e-5)
    assert np.abs(got - model.infer(rgb).depth).max() > 1e-5  # the network is not mirror-symmetric
    # flip averaging is itself mirror-symmetric
    np.testing.assert_allclose(model.infer(mirrored, flip=True).depth[:, ::-1], got, atol=1e-5)


def test_channels_last_training_gradients_equal_in_float64():
    # uwdepth train runs channels-last; the gradients are the same function (float64: ~1e-9;
    # float32 differs by rounding that this network's gradients amplify to ~1 %)
    grads = []
    for fmt in (torch.contiguous_format, torch.channels_last):
        torch.manual_seed(0)
        model, _ = create_model(config_for("fused", **SMALL))
        model = model.double().to(memory_format=fmt).train()
        rgb, prior = (t.double().contiguous(memory_format=fmt) for t in _inputs(model.config))
        model(rgb, prior)["depth"].square().mean().backward()
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert float((grads[0] - grads[1]).norm() / grads[0].norm()) < 1e-7


@pytest.mark.parametrize("variant", ["fused", "prior"])
def test_coords_channels_reach_the_first_encoder_and_roundtrip(variant, tmp_path):
    """``coords=True``: the first encoder present takes 2 more channels (row, column in [-1, 1]),
    the output depends on where a pattern sits, and the checkpoint reloads to the same function."""
    from uwdepth.refine.model import coord_channels

    xy = coord_channels(torch.zeros(1, 3, 4, 6))
    assert xy.shape == (1, 2, 4, 6)
    np.testing.assert_allclose(xy[0, 0, :, 0].numpy(), [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(xy[0, 1, 0, :].numpy(), (np.arange(6) + 0.5) / 3 - 1, atol=1e-6)
    assert torch.all(xy[0, 0] == xy[0, 0, :, :1]) and torch.all(xy[0, 1] == xy[0, 1, :1])

    cfg = config_for(variant, coords=True, **SMALL)
    model, _ = create_model(cfg)
    first = model.rgb_encoder if cfg.uses_rgb else model.prior_encoder
    plain, _ = create_model(config_for(variant, **SMALL))
    n_in = lambda enc: next(m for m in enc.modules() if isinstance(m, torch.nn.Conv2d)).in_channels
    assert n_in(first) == n_in(plain.rgb_encoder if cfg.uses_rgb else plain.prior_encoder) + 2
    # the first convolution sees the normalised image followed by the row and column channels
    model.eval()
    conv = next(m for m in first.modules() if isinstance(m, torch.nn.Conv2d))
    seen = []
    hook = conv.register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    x = _inputs(cfg)
    with torch.no_grad():
        model(*x)
    hook.remove()
    data = x[0] if cfg.uses_rgb else x[1]
    assert torch.allclose(seen[0][:, :-2], (data - 0.5) / 0.25)
    assert torch.equal(seen[0][:, -2:], coord_channels(data))
    p = save_checkpoint(tmp_path / "c.pt", model)
    loaded, _ = load_model(p)
    assert loaded.config.coords
    x = _inputs(cfg)
    with torch.no_grad():
        assert torch.allclose(model(*x)["depth"], loaded(*x)["depth"], atol=1e-6)
    img = np.random.default_rng(0).random((64, 96, 3)).astype(np.float32)
    np.testing.assert_allclose(model.infer(img).depth, loaded.infer(img).depth, atol=1e-5)


def test_shipped_ablation_files_were_trained_the_same_way():
    """`fused.pt`, `rgb.pt` and `prior.pt` are the ablation at equal budget (README): their
    recorded `uwdepth train` commands, read by the command's own parser, differ only in variant,
    output folder, seed and --resume."""
    import shlex

    from uwdepth.cli.main import build_parser
    from uwdepth.refine.model import WEIGHTS_DIR, read_checkpoint

    def recipe(variant):
        ckpt = read_checkpoint(WEIGHTS_DIR / f"{variant}.pt")
        assert ckpt["config"]["variant"] == variant
        args = vars(build_parser().parse_args(shlex.split(ckpt["trained"]["command"])[1:]))
        assert args.pop("variant") == variant
        for name in ("out", "seed", "resume"):
            args.pop(name)
        return args, ckpt["trained"]["steps"]

    fused, steps = recipe("fused")
    for variant in ("rgb", "prior"):
        assert recipe(variant) == (fused, steps), variant
    assert fused["roll"] == "0.5:30" and fused["coords"] and steps == 6000
