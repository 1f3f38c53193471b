"""The SSL objective and loop: training reduces the loss, checkpoints load, resume is exact."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import ssl_scene as sc
from uwdepth.refine.ssl import is_ssl_checkpoint, load_depthnet
from uwdepth.refine.ssl.data import Sequence, TripletSet
from uwdepth.refine.ssl.nets import DepthNetConfig, ModelConfig, PoseNetConfig
from uwdepth.refine.ssl.train import TrainConfig, build_models, compute_losses, mean_loss, train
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
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    d.load_state_dict(ck["depth_state"])
    p.load_state_dict(ck["pose_state"])
    after = mean_loss(triplets, cfg, d, p)
    assert after < 0.9 * before, (before, after)


def test_resume_equals_uninterrupted_run(triplets, tmp_path):
    train(triplets, _cfg(steps=4), tmp_path / "straight", progress=False)
    train(triplets, _cfg(steps=2), tmp_path / "split", progress=False)
    train(triplets, _cfg(steps=4), tmp_path / "split", progress=False, resume=True)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=False)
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
    depth = fn(rgb)
    assert depth.shape == (50, 70) and depth.dtype == np.float32 and (depth > 0).all()
    with pytest.raises(InputError, match="not a ssl-depthnet"):
        torch.save({"kind": "other"}, tmp_path / "x.pt")
        load_depthnet(tmp_path / "x.pt")
