"""The SSL objective and loop: training reduces the loss, checkpoints load, resume is exact."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import ssl_scene as sc
from uwdepth.refine.ssl import is_ssl_checkpoint, load_depthnet
from uwdepth.refine.ssl.data import Sequence, TripletSet
from uwdepth.refine.ssl.nets import DepthNetConfig, ModelConfig, PoseNetConfig
from uwdepth.refine.ssl.geometry import pose_to_matrix, rigid_correspondence, sample
from uwdepth.refine.ssl.train import (TrainConfig, augment_batch, build_models, compute_losses, lr_at, predict_poses,
                                      mean_loss, precise_bn, train)
from uwprior.errors import InputError

H, W = 64, 96


@pytest.fixture(scope="module")
def triplets():
    frames, _, K, _ = sc.sequence(6, H, W, step=(0.02, 0.0, 0.1))
    return TripletSet([Sequence("s", frames, K)], (H, W))


def _cfg(**kw):
    small = ModelConfig(depth=DepthNetConfig(width=0.5, decoder_channels=(8, 16, 16, 32, 32)),
                        pose=PoseNetConfig(width=0.5, head_channels=32))
    base = dict(height=H, width=W, batch_size=2, steps=4, lr=1e-3, save_every=2, model=small)
    base.update(kw)
    return TrainConfig(**base)


def test_loss_terms_finite_and_switches(triplets):
    cfg = _cfg()
    d, p = build_models(cfg)
    b = triplets.batch([0, 1])
    full = compute_losses(d, p, b, cfg)
    assert torch.isfinite(full.total) and full.consistency > 0 and full.gradient > 0
    base = compute_losses(d, p, b, _cfg(consistency=False, gradient=False))
    assert base.consistency == 0 and base.gradient == 0
    assert float(base.total.detach()) < float(full.total.detach())


def test_a_few_steps_reduce_the_loss(triplets, tmp_path):
    cfg = _cfg(steps=25)
    d, p = build_models(cfg)
    before = mean_loss(triplets, cfg, d, p)
    train(triplets, cfg, tmp_path / "run", progress=False)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    d.load_state_dict(ck["depth_state"])
    p.load_state_dict(ck["pose_state"])
    after = mean_loss(triplets, cfg, d, p)
    assert after < 0.9 * before, (before, after)


@pytest.mark.parametrize("extra", [{}, {"augment": True, "lr_schedule": "cosine"}])
def test_resume_equals_uninterrupted_run(triplets, tmp_path, extra):
    # the lr schedule depends on the total steps, so the split run names them from the start
    train(triplets, _cfg(steps=4, **extra), tmp_path / "straight", progress=False)
    train(triplets, _cfg(steps=4, **extra), tmp_path / "split", progress=False, time_limit_s=0.0)
    assert torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)["step"] == 1
    log = tmp_path / "split" / "log.jsonl"
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1]  # the stop is logged
    with open(log, "a") as f:  # a step logged after the checkpoint, then a kill mid-line
        f.write('{"step": 3, "loss": 1.0}\n{"step": 4, "lo')
    train(triplets, _cfg(steps=4, **extra), tmp_path / "split", progress=False, resume=True)
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1, 4]
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert a["step"] == b["step"] == 4
    for k, v in a["depth_state"].items():
        assert torch.allclose(v.float(), b["depth_state"][k].float(), atol=1e-6), k
    with pytest.raises(InputError, match="different configuration"):
        train(triplets, _cfg(steps=6, lr=5e-4), tmp_path / "split", progress=False, resume=True)


def test_model_checkpoint_is_self_describing(triplets, tmp_path):
    train(triplets, _cfg(steps=1), tmp_path / "r", progress=False)
    path = tmp_path / "r" / "model.pt"
    assert is_ssl_checkpoint(path) and not is_ssl_checkpoint(tmp_path / "r" / "config.json")
    fn = load_depthnet(path)
    rgb = np.random.default_rng(0).uniform(size=(50, 70, 3)).astype(np.float32)
    depth = fn(rgb).depth
    assert depth.shape == (50, 70) and depth.dtype == np.float32 and (depth > 0).all()
    with pytest.raises(InputError, match="expected ssl-depthnet"):
        torch.save({"kind": "other"}, tmp_path / "x.pt")
        load_depthnet(tmp_path / "x.pt")


def test_lr_schedules():
    assert lr_at(_cfg(steps=100), 99) == 1e-3
    step = _cfg(steps=100, lr_schedule="step")
    assert lr_at(step, 74) == 1e-3 and lr_at(step, 75) == pytest.approx(1e-4)
    cos = _cfg(steps=100, lr_schedule="cosine")
    assert lr_at(cos, 0) == pytest.approx(1e-3) and lr_at(cos, 100) == pytest.approx(1e-5)
    assert lr_at(cos, 25) > lr_at(cos, 50) > lr_at(cos, 75)
    with pytest.raises(InputError, match="lr schedule"):
        _cfg(lr_schedule="linear")


def test_flip_augmentation_keeps_view_synthesis_exact():
    """A flipped triplet is the mirrored scene: the mirrored true pose still warps source onto target."""
    K = sc.intrinsics(H, W)
    K[0, 2] += 7.0  # off-centre, so that the flip must move cx
    step = np.linalg.inv(sc.pose((0.0, 0.01, 0.0), (0.03, 0.0, 0.1)))
    poses = [np.linalg.matrix_power(step, i) for i in range(3)]
    views = [sc.render(K, H, W, T) for T in poses]
    frames, depths = [v[0] for v in views], [v[1] for v in views]
    ts = TripletSet([Sequence("s", frames, K)], (H, W))
    cfg = _cfg(augment=True)
    gen = torch.Generator()
    batch = ts.batch([0, 0, 0, 0, 0, 0])
    aug = augment_batch(batch, cfg, gen.manual_seed(1))
    flipped = ~(aug["raw"] == batch["raw"]).flatten(1).all(1)
    assert torch.equal(flipped, aug["K"][:, 0, 2] != batch["K"][:, 0, 2])
    assert flipped.any() and (~flipped).any()
    T = torch.from_numpy(poses[2] @ np.linalg.inv(poses[1])).float()
    S = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
    depth = torch.from_numpy(depths[1])[None, None]
    errs = {True: [], False: []}
    for i in range(6):
        f = bool(flipped[i])
        Ti = S @ T @ S if f else T
        d = depth.flip(-1) if f else depth
        uv, _, valid = rigid_correspondence(d, Ti[None], aug["K"][i:i + 1])
        warped = sample(aug["raw"][i:i + 1, 2], uv)
        target = aug["raw"][i:i + 1, 1]
        err = ((warped - target).abs().mean(1, keepdim=True))[valid & aug["mask"][i:i + 1, 1]].mean()
        still = (aug["raw"][i, 2] - target[0]).abs().mean()
        assert err < 0.1 * still, (i, f, float(err), float(still))
        errs[f].append(float(err))
        # the (estimated) flow agrees with the rigid motion as well as it did before flipping
        flow_uv = uv.view(1, 2, H, W) - torch.stack(torch.meshgrid(
            torch.arange(W, dtype=torch.float32).expand(H, W)[0], torch.arange(H, dtype=torch.float32),
            indexing="xy"))[None]
        gap = (flow_uv - aug["flow"][i:i + 1, 1]).abs().mean()
        assert gap < 0.5, (i, f, float(gap))
    # as exact as without the flip (a cx off by one pixel already costs 25 %)
    assert max(errs[True]) < 1.05 * min(errs[False]), errs
    # the network input is jittered, the loss images are not
    assert not torch.allclose(aug["net"], aug["raw"])
    assert torch.equal(aug["raw"][~flipped], batch["raw"][~flipped])


def test_posenet_sees_frames_in_temporal_order():
    """Monodepth2's convention: T_{t->prev} is the inverse of PoseNet(prev, target)."""
    cfg = _cfg()
    _, p = build_models(cfg)
    p.eval()
    frames = torch.rand(2, 3, 3, H, W)
    with torch.no_grad():
        T_prev, T_next = predict_poses(p, frames)
        fwd = pose_to_matrix(*p(frames[:, 0], frames[:, 1]))
        nxt = pose_to_matrix(*p(frames[:, 1], frames[:, 2]))
    assert torch.allclose(T_prev @ fwd, torch.eye(4).expand(2, 4, 4), atol=1e-5)
    assert torch.allclose(T_next, nxt)


def test_init_encoder_from_shipped_refine_weights():
    from uwdepth.refine.model import WEIGHTS_DIR

    if not (WEIGHTS_DIR / "rgb.pt").is_file():
        pytest.skip("no shipped rgb weights")
    ck = torch.load(WEIGHTS_DIR / "rgb.pt", weights_only=True)
    state = ck["state_dict"]
    cfg = _cfg(init_encoder="shipped:rgb", model=ModelConfig(depth=DepthNetConfig(width=0.75)))
    d, _ = build_models(cfg)
    first = next(k for k, v in d.encoder.state_dict().items() if v.ndim == 4)
    for k, v in d.encoder.state_dict().items():
        w = state["rgb_encoder." + k].float()
        if k == first and ck["config"].get("coords"):
            # the refine stem also reads the row/column channels after RGB; DepthNet keeps the RGB part
            assert w.shape[1] == 5 and v.shape[1] == 3
            w = w[:, :3]
        assert torch.equal(v, w), k
    with pytest.raises(InputError, match="x0.75"):
        build_models(_cfg(init_encoder="shipped:rgb"))
    with pytest.raises(InputError, match="no such refine checkpoint"):
        build_models(_cfg(init_encoder="shipped:nothing"))


def test_precise_bn_is_the_exact_mean_over_training_frames(triplets):
    cfg = _cfg(precise_bn=3)
    d, _ = build_models(cfg)
    d.train()
    with torch.no_grad():  # a few forward passes give running stats that differ from the exact ones
        for i in range(3):
            d(torch.rand(2, 3, H, W))
    before = {k: v.clone() for k, v in d.state_dict().items()}
    net = precise_bn(d, triplets, cfg)
    for k, v in d.state_dict().items():  # the training copy is not touched
        assert torch.equal(v, before[k]), k
    assert not net.training
    # the first BatchNorm follows the first convolution: its mean is that conv's output mean
    conv = next(m for m in d.modules() if isinstance(m, torch.nn.Conv2d))
    bn = next(m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d))
    idx = np.linspace(0, len(triplets) - 1, 3).round().astype(int)
    x = torch.stack([triplets[int(j)]["raw"][1] for j in idx])
    with torch.no_grad():
        y = conv((x - 0.45) / 0.225)
    assert torch.allclose(bn.running_mean, y.mean((0, 2, 3)), atol=1e-5)
    again = precise_bn(d, triplets, cfg)
    for k, v in net.state_dict().items():
        assert torch.equal(v, again.state_dict()[k]), k
    off = precise_bn(d, triplets, _cfg(precise_bn=0))
    for k, v in d.state_dict().items():
        assert torch.equal(v, off.state_dict()[k]), k
