"""uwdepth.refine.completion: the learned sparse-completion variant."""

from pathlib import Path

import numpy as np
import pytest
import torch

import uwprior
from uwdepth.refine import completion as RC
from uwprior.errors import InputError
from uwprior.synth.sparse import simulate_sparse

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples" / "synthetic" / "procedural"


@pytest.fixture(scope="module")
def scene():
    rgb = uwprior.read_rgb(SAMPLES / "rgb" / "000002.png")
    depth = uwprior.read_depth(SAMPLES / "depth" / "000002.tif")
    return rgb, np.where(depth > 0, np.minimum(depth, 30.0), 0).astype(np.float32)


def _net(seed=0):
    torch.manual_seed(seed)
    net = RC.CompletionNet(RC.CompletionConfig(input_size=(64, 96)))
    with torch.no_grad():   # a non-zero residual, so that the gate is what keeps the points
        net.head.weight.normal_(0, 0.5)
        net.head.bias.fill_(0.3)
    return net.eval()


def _models():
    yield "random", _net()
    if RC.WEIGHTS.is_file():
        yield "shipped", RC.load_completion()


@pytest.mark.parametrize("which", ["random", "shipped"])
def test_true_depth_at_every_pixel_comes_back(scene, which):
    models = dict(_models())
    if which not in models:
        pytest.skip("no shipped completion checkpoint")
    rgb, depth = scene
    rr, cc = np.nonzero(depth > 0)
    pts = np.column_stack([rr, cc, depth[rr, cc]]).astype(np.float64)
    out = models[which].infer(rgb, pts)
    m = depth > 0
    rel = np.abs(out["depth"][m] - depth[m]) / depth[m]
    assert out["kind"] == "metric" and out["depth"].shape == depth.shape
    assert float(np.mean(rel)) < 0.02


def test_measured_points_are_kept(scene):
    rgb, depth = scene
    pts = simulate_sparse(rgb, depth, np.random.default_rng(0), n=100, noise=0.0, outliers=0.0)
    out = _net().infer(rgb, pts)["depth"]
    r, c = pts[:, 0].astype(int), pts[:, 1].astype(int)
    np.testing.assert_allclose(out[r, c], pts[:, 2], rtol=1e-4)


def test_nearest_point_channels_match_brute_force():
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.integers(0, 30, 12), rng.integers(0, 40, 12), rng.uniform(1, 5, 12)])
    pts = np.unique(pts, axis=0)
    ch, dist, near = RC.sparse_channels(pts, np.full((30, 40), 2.0), (30, 40), (30, 40), full=True)
    rr, cc = np.mgrid[0:30, 0:40]
    d2 = (rr[..., None] - pts[:, 0]) ** 2 + (cc[..., None] - pts[:, 1]) ** 2
    np.testing.assert_allclose(dist, np.sqrt(d2.min(-1)), atol=1e-5)
    # where the nearest point is unique, its depth is the one used
    srt = np.sort(d2, axis=-1)
    uniq = srt[..., 0] < srt[..., 1]
    np.testing.assert_allclose(near[uniq], np.log(pts[d2.argmin(-1), 2])[uniq], rtol=1e-6)
    np.testing.assert_allclose(ch[2], dist / RC.DIST_SCALE)


def test_checkpoint_round_trip_and_foreign_files(tmp_path):
    net = _net()
    path = RC.save_completion(tmp_path / "c.pt", net)
    obj = torch.load(str(path), weights_only=True)
    assert obj["format"] == "uwdepth-refine" and obj["kind"] == RC.CHECKPOINT_KIND
    back = RC.load_completion(path)
    x, s = torch.rand(1, 3, 64, 96), torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(back(x, s), net(x, s))
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        RC.load_completion(tmp_path / "junk.pt")
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not a uwdepth refine checkpoint"):
        RC.load_completion(tmp_path / "other.pt")
    with pytest.raises(InputError, match="expected completion"):   # a depth network is refused
        RC.load_completion(RC.WEIGHTS.parent / "fused.pt")


def test_training_runs_logs_and_resumes(tmp_path):
    roots = [str(SAMPLES)]
    cfg = RC.CompletionConfig(input_size=(64, 96))
    RC.train_completion(roots, roots, tmp_path, steps=2, batch=2, eval_every=1, config=cfg, progress=False)
    assert (tmp_path / "best.pt").is_file() and (tmp_path / "last.pt").is_file()
    lines = (tmp_path / "log.jsonl").read_text().splitlines()
    assert len(lines) == 2
    RC.train_completion(roots, roots, tmp_path, steps=3, batch=2, eval_every=1, config=cfg,
                        resume=True, progress=False)
    assert len((tmp_path / "log.jsonl").read_text().splitlines()) == 3
