"""``uwdepth adapt`` (refine/ssl/adapt.py, cli/adapt.py): the objective is wired to every part of the
network, the keep-close term holds the adapted network to the shipped one, the run folder is what
``predict --model`` and ``--resume`` need, and bad input is one line, exit 2.

Everything runs on one tiny rendered sequence (6 frames, 64x96) and a few optimiser steps.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uwdepth.cli.main import main
from uwprior.errors import InputError
from uwdepth.refine.ssl.adapt import (DEFAULT_AVERAGE, DEFAULT_GEOMETRY, GEOMETRY_PARALLAX, DEFAULT_KEEP_CLOSE, KEEP_EPS, AdaptConfig, AdaptData, adapt, adapt_losses,
                                      keep_close_loss, keep_close_terms, load_base, mean_adapt_loss,
                                      median_scaled, network_depth, pnp_motion)
from uwdepth.refine.ssl.data import TripletSet, default_intrinsics, load_sequences
from uwdepth.refine.ssl.nets import PoseNet

SIZE = (64, 96)


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from uwprior.synth import write_dataset

    # 0.4 m between frames: enough parallax at 64x96 for view synthesis to move the network
    return write_dataset(tmp_path_factory.mktemp("adapt") / "seq", kind="sequence", n=6, seed=3, size=SIZE,
                         effects="none", speed_m=0.4)


@pytest.fixture(scope="module")
def data(seq):
    triplets = TripletSet(load_sequences(frames=seq), SIZE)
    return AdaptData(triplets, load_base())


def _cfg(**kw):
    return AdaptConfig(height=SIZE[0], width=SIZE[1], batch_size=2, save_every=1000, **kw)


def _one_line_error(capsys, rc):
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_keep_close_loss_and_median_scale():
    rng = np.random.default_rng(0)
    ref = torch.from_numpy(rng.uniform(0.1, 1.0, (2, 1, 8, 12)).astype(np.float32))
    assert float(keep_close_loss(ref, ref)) == pytest.approx(0.0, abs=1e-7)
    # a pure scale costs |log s|; a change of shape on top of it costs more
    assert float(keep_close_loss(0.5 * ref, ref)) == pytest.approx(np.log(2.0), abs=KEEP_EPS)
    assert float(keep_close_loss(0.5 * ref ** 1.5, ref)) > np.log(2.0) + 0.05
    shape, scale = keep_close_terms(0.5 * ref, ref)
    assert float(shape) == pytest.approx(0.0, abs=1e-6) and float(scale) == pytest.approx(np.log(2.0), abs=KEEP_EPS)
    # smoothed near 0 (quadratic below KEEP_EPS), |x| beyond
    small = keep_close_terms(ref * np.exp(0.001), ref)[1]
    assert 0 < float(small) < 0.001
    # the warp depth ignores the network's scale (every view-synthesis term then does too)
    torch.testing.assert_close(median_scaled(3.0 * ref), median_scaled(ref))
    assert torch.allclose(median_scaled(ref).flatten(1).median(1).values, torch.ones(2))


def test_default_intrinsics_centred_60_degrees():
    K = default_intrinsics(64, 96, fov_deg=60.0)
    assert K[0, 0] == pytest.approx(48 / np.tan(np.radians(30))) and K[0, 0] == K[1, 1]
    assert (K[0, 2], K[1, 2]) == (47.5, 31.5)


def test_reference_is_the_shipped_networks_depth(data):
    base = load_base()
    b = data.batch([0, 1])
    with torch.no_grad():
        d = network_depth(base, b["raw"][:, 1], b["prior"])
    torch.testing.assert_close(d, b["ref"], atol=1e-5, rtol=1e-4)
    assert float(b["ref"].min()) >= base.config.min_depth and float(b["ref"].max()) <= base.config.max_depth


def test_objective_reaches_every_part_of_the_network(data):
    """Without the keep-close term, the view-synthesis loss alone sends gradient into both
    encoders, the fusion, the decoder, the bins head and PoseNet (the objective is no stub)."""
    model = load_base()
    torch.manual_seed(0)
    pose = PoseNet()
    terms = adapt_losses(model, pose, data.batch([0, 1]), _cfg(keep_close=0.0))
    assert terms.keep == pytest.approx(0.0, abs=1e-5)
    assert terms.ssl.photometric > 0 and terms.ssl.consistency > 0 and terms.ssl.gradient > 0
    terms.total.backward()
    for part in ("rgb_encoder", "prior_encoder", "fusion", "decoder", "head"):
        grads = [p.grad for p in getattr(model, part).parameters()]
        assert any(g is not None and float(g.abs().sum()) > 0 for g in grads), part
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in pose.parameters())


def test_pose_warmup_lowers_the_loss(data, tmp_path):
    """PoseNet trained against the shipped depth (warm-up only) explains the frames better than a
    fresh one: the objective's loss on fixed triplets goes down."""
    cfg = _cfg(steps=12, pose_warmup=12, pose_lr=1e-3)
    torch.manual_seed(cfg.seed)
    before = mean_adapt_loss(data, cfg, load_base(), PoseNet())
    adapt(data.triplets, cfg, tmp_path / "run", progress=False, data=data)
    ck = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    pose = PoseNet()
    pose.load_state_dict(ck["pose_state"])
    after = mean_adapt_loss(data, cfg, load_base(tmp_path / "run" / "model.pt"), pose)
    assert after < before - 0.01, (before, after)


def test_pnp_motion_recovers_the_rendered_motion(tmp_path):
    """--poses pnp: PnP of the rendered depth (median-scaled, as the warp uses it) against the
    DIS flow of the triplets gives the rendered camera motion, translation in the unit of the
    target's median depth; a pair without enough consistent flow is reported, not guessed.
    At 120x160 (DIS on 64x96 frames is too coarse for a tight bound), open water left out;
    measured: rotation within 0.32-0.48 deg, translation within 4-9 % of its length."""
    from uwprior.io import open_dataset
    from uwprior.synth import write_dataset
    from uwprior.synth.camera import read_poses
    from uwprior.temporal import MIN_POSE_POINTS

    seq = write_dataset(tmp_path / "seq", kind="sequence", n=4, seed=3, size=(120, 160), effects="none",
                        speed_m=0.3, scene_kind="rocks", mode="lateral")
    triplets = TripletSet(load_sequences(frames=seq), (120, 160), multiple=8)
    ds = open_dataset(seq)
    P = read_poses(seq / "poses.txt")
    b = triplets.batch(np.arange(len(triplets)))
    gt = np.stack([ds.load(ds.stems[t]).depth for _, t in triplets.index])
    fill = np.where(gt > 0, gt, gt.max() * 2)[:, None].astype(np.float32)
    wd = median_scaled(torch.from_numpy(fill))
    # open water (no depth: its stand-in value is no geometry) is left out here
    b["mask"] &= torch.from_numpy(gt > 0)[:, None, None]
    motion, ok = pnp_motion(wd, b)
    assert bool(ok.all())
    for i, (_, t) in enumerate(triplets.index):
        unit = float(np.median(fill[i]))
        for s, j in enumerate((t - 1, t + 1)):
            true = np.linalg.inv(P[j]) @ P[t]
            got = motion[s][i].double().numpy()
            angle = np.degrees(np.arccos(np.clip((np.trace(got[:3, :3].T @ true[:3, :3]) - 1) / 2, -1, 1)))
            t_true = true[:3, 3] / unit
            err = np.linalg.norm(got[:3, 3] - t_true) / np.linalg.norm(t_true)
            assert angle < 1.0 and err < 0.15, (angle, err)
    none = {**b, "mask": torch.zeros_like(b["mask"])}
    assert (none["mask"].flatten(2).sum(2) < MIN_POSE_POINTS).all()
    motion, ok = pnp_motion(wd, none)
    assert not bool(ok.any()) and torch.equal(motion[0], torch.eye(4).expand(len(triplets), 4, 4))


def test_pnp_poses_train_the_network_without_posenet(data, tmp_path):
    """--poses pnp: the objective with PnP motion still reaches the network, the run moves it,
    and PoseNet gets no gradient (it is not used)."""
    model = load_base()
    pose = PoseNet()
    terms = adapt_losses(model, pose, data.batch([0, 1]), _cfg(keep_close=0.0, poses="pnp"))
    assert terms.ssl.photometric > 0
    terms.total.backward()
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in model.decoder.parameters())
    assert all(p.grad is None for p in pose.parameters())
    # a step where PnP finds no triplet's motion: no view synthesis, but the keep-close term still holds
    b = data.batch([0, 1])
    b = {**b, "mask": torch.zeros_like(b["mask"]), "ref": b["ref"] * torch.linspace(1.0, 1.5, b["ref"].shape[-1])}
    model.zero_grad()
    terms = adapt_losses(model, pose, b, _cfg(keep_close=1.0, poses="pnp"))
    assert terms.ssl.photometric == 0 and terms.keep > 0 and float(terms.total.detach()) > 0
    terms.total.backward()
    assert any(p.grad is not None and float(p.grad.abs().sum()) > 0 for p in model.decoder.parameters())
    cfg = _cfg(steps=16, lr_warmup=4, keep_close=0.0, poses="pnp")
    res = adapt(data.triplets, cfg, tmp_path / "pnp", progress=False, data=data)
    assert res["step"] == 16 and np.isfinite(res["loss"])
    assert _drift(data, tmp_path / "pnp" / "model.pt")[0] > 0.002
    with pytest.raises(Exception, match="--poses"):
        _cfg(poses="colmap")


def _drift(data, path) -> tuple[float, float]:
    """(shape, scale) keep-close distance of a saved model to the shipped network over every triplet."""
    model = load_base(str(path))
    b = data.batch(np.arange(len(data)))
    with torch.no_grad():
        shape, scale = keep_close_terms(network_depth(model, b["raw"][:, 1], b["prior"]), b["ref"])
    return float(shape), float(scale)


def test_large_keep_close_weight_holds_the_shipped_predictions(data, tmp_path):
    """The guarantee: with a large keep-close weight the adapted network stays at the shipped
    network's predictions, where the same steps without it move them. At the default lr; the scale
    part is held in both runs. ``model.pt`` holds the moving average of the weights (default
    --average 0.9), which cancels Adam's step-to-step jitter (about one lr per weight whatever
    the loss's size)."""
    drift = {}
    for w in (0.0, 1000.0):
        cfg = _cfg(steps=40, pose_warmup=0, lr_warmup=4, keep_close=w)
        adapt(data.triplets, cfg, tmp_path / f"w{w:g}", progress=False, data=data)
        drift[w] = _drift(data, tmp_path / f"w{w:g}" / "model.pt")
    # measured (the roll-trained fused, one thread): free shape 0.026 with the average (0.031 with
    # the last step's weights, checkpoint.pt); held shape / scale 0.0022 / 0.0024 (last step's:
    # 0.0053 / 0.0208 -- the jitter that made the bounds of the version before loosen)
    assert drift[0.0][0] > 0.005, drift
    assert drift[1000.0][0] < 0.35 * drift[0.0][0], drift
    assert drift[1000.0][0] + drift[1000.0][1] < 0.015, drift


def test_model_holds_the_weight_average_and_checkpoint_the_last_step(data, tmp_path):
    """--average: model.pt is the moving average of the weights, checkpoint.pt the last step's
    (what --resume continues); with --average 0 the two are the same weights. A resumed run
    continues the average: 3 + 2 steps give the model.pt of 5 uninterrupted steps."""
    def params(path):
        ck = torch.load(path, weights_only=True)
        return {k: v.float() for k, v in ck["state_dict"].items() if v.is_floating_point()}

    for avg in (0.0, 0.5):
        out = tmp_path / f"a{avg:g}"
        adapt(data.triplets, _cfg(steps=3, pose_warmup=0, lr_warmup=1, average=avg), out, progress=False, data=data)
        m, c = params(out / "model.pt"), params(out / "checkpoint.pt")
        diff = max(float((m[k] - c[k]).abs().max()) for k in m)
        assert (diff == 0) if avg == 0 else (diff > 0), (avg, diff)
        ck = torch.load(out / "model.pt", weights_only=True)
        assert ck["adapt"]["weights"] == ("last step" if avg == 0 else "moving average, decay 0.5")
    full, split = tmp_path / "full", tmp_path / "split"
    adapt(data.triplets, _cfg(steps=5, pose_warmup=0, lr_warmup=1, average=0.5), full, progress=False, data=data)
    adapt(data.triplets, _cfg(steps=3, pose_warmup=0, lr_warmup=1, average=0.5), split, progress=False, data=data)
    adapt(data.triplets, _cfg(steps=5, pose_warmup=0, lr_warmup=1, average=0.5), split, resume=True,
          progress=False, data=data)
    a, b, last = params(full / "model.pt"), params(split / "model.pt"), params(full / "checkpoint.pt")
    gap = max(float((a[k] - last[k]).abs().max()) for k in a)  # average vs last step: ~ one lr
    same = max(float((a[k] - b[k]).abs().max()) for k in a)
    assert same < 0.01 * gap, (same, gap)
    with pytest.raises(InputError, match="average"):
        AdaptConfig(average=1.0)


def test_time_limit_stop_is_logged_and_resume_mends_the_log(data, tmp_path):
    """The step a time limit stops at is in log.jsonl (lines are written every 10 steps); lines
    logged after the checkpoint a resume starts from (and a half line) are dropped, not repeated."""
    out = tmp_path / "run"
    cfg = _cfg(steps=3, pose_warmup=0, lr_warmup=1)
    assert adapt(data.triplets, cfg, out, progress=False, data=data, time_limit_s=0.0)["step"] == 1
    log = out / "log.jsonl"
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1]
    with open(log, "a") as f:
        f.write('{"step": 2, "loss": 1.0}\n{"step": 3, "lo')
    adapt(data.triplets, cfg, out, resume=True, progress=False, data=data)
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1, 3]


def test_cli_adapt_predict_resume(seq, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["adapt", "--frames", str(seq), "--out", str(out), "--size", "64x96", "--steps", "3",
            "--batch-size", "2", "--pose-warmup", "1", "--quiet"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "assuming" not in printed  # intrinsics came from dataset.json
    from uwdepth.cli import adapt as cli_adapt

    assert cli_adapt.DEFAULT_KEEP_CLOSE == DEFAULT_KEEP_CLOSE == AdaptConfig().keep_close
    assert cli_adapt.DEFAULT_AVERAGE == DEFAULT_AVERAGE == AdaptConfig().average
    assert cli_adapt.DEFAULT_GEOMETRY == DEFAULT_GEOMETRY == AdaptConfig().geometry
    assert cli_adapt.GEOMETRY_PARALLAX == GEOMETRY_PARALLAX == AdaptConfig().geometry_parallax
    assert cli_adapt.GEOMETRY_FAR == AdaptConfig().geometry_far == 1.0
    assert cli_adapt.GEOMETRY_FLOW == AdaptConfig().geometry_flow == "medium"
    from uwdepth.refine.ssl.adapt import GEOMETRY_MODES

    assert cli_adapt.GEOMETRY_MODES == GEOMETRY_MODES and cli_adapt.GEOMETRY_MODE == AdaptConfig().geometry_mode
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["keep_close"] == DEFAULT_KEEP_CLOSE and cfg["base"] == "shipped:fused"
    assert (cfg["height"], cfg["width"]) == SIZE
    ck = torch.load(out / "model.pt", weights_only=True)
    assert ck["kind"] == "refine-depthnet" and ck["adapt"]["step"] == 3 and "pose_state" not in ck
    frame = sorted((seq / "rgb").iterdir())[0]
    assert main(["predict", str(frame), "--model", str(out / "model.pt"), "--out", str(tmp_path / "pred")]) == 0
    depth = np.load(tmp_path / "pred" / f"{frame.stem}_depth.npy")
    assert depth.shape == SIZE and np.isfinite(depth).all() and 0 < depth.min() <= depth.max() <= 1
    capsys.readouterr()
    err = _one_line_error(capsys, main(args))
    assert "--resume" in err and "--overwrite" in err
    assert main(args[:args.index("--steps") + 1] + ["5"] + args[args.index("--steps") + 2:] + ["--resume"]) == 0
    assert json.loads((out / "log.jsonl").read_text().splitlines()[-1])["step"] == 5
    err = _one_line_error(capsys, main(args + ["--resume", "--keep-close", "0.5"]))
    assert "different configuration" in err and "keep_close" in err


def test_cli_default_intrinsics_are_stated(seq, tmp_path, capsys):
    plain = tmp_path / "plain"
    plain.mkdir()
    for f in sorted((seq / "rgb").iterdir())[:3]:
        (plain / f.name).write_bytes(f.read_bytes())
    assert main(["adapt", "--frames", str(plain), "--out", str(tmp_path / "r"), "--size", "64x96",
                 "--steps", "1", "--batch-size", "1", "--pose-warmup", "1", "--quiet"]) == 0
    assert "60 degree" in capsys.readouterr().out


@pytest.mark.parametrize("extra, message", [
    (["--size", "60x96"], "multiples of 8"),
    (["--keep-close", "-1"], ">= 0"),
    (["--base", "nowhere.pt"], "nowhere.pt"),
    (["--resume"], "nothing to resume"),
    (["--resume", "--overwrite"], "exclude each other"),
    (["--intrinsics", "1,2"], "fx,fy,cx,cy"),
    (["--geometry-far", "1.5"], "--geometry-far"),
    (["--geometry-flow", "fast"], "--geometry-flow"),
    (["--average", "1"], "--average must be in [0, 1)"),
])
def test_bad_input_is_one_line(seq, tmp_path, capsys, extra, message):
    err = _one_line_error(capsys, main(["adapt", "--frames", str(seq), "--out", str(tmp_path / "r"), *extra]))
    assert message in err
    assert not (tmp_path / "r" / "model.pt").exists()


def test_missing_or_unreadable_input(tmp_path, capsys):
    err = _one_line_error(capsys, main(["adapt", "--frames", str(tmp_path / "none"), "--out", str(tmp_path / "r")]))
    assert "no such folder" in err
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"\x00garbage" * 50)
    err = _one_line_error(capsys, main(["adapt", "--video", str(bad), "--out", str(tmp_path / "r")]))
    assert "clip.mp4" in err
    assert not (tmp_path / "r" / "model.pt").exists()


def test_cli_adapt_broken_checkpoint_fails_before_the_work_and_unrelated_views_are_flagged(seq, tmp_path, capsys,
                                                                                           monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    (out / "checkpoint.pt").write_bytes(b"PK\x03\x04 cut")
    import uwdepth.refine.ssl.data as ssl_data

    def no_flow(*a, **kw):
        raise AssertionError("the flow was computed before the checkpoint was read")
    monkeypatch.setattr(ssl_data, "TripletSet", no_flow)
    capsys.readouterr()
    err = _one_line_error(capsys, main(["adapt", "--frames", str(seq), "--out", str(out), "--resume", "--quiet"]))
    assert "checkpoint.pt" in err
    from uwdepth.cli.adapt import _dataset_kind

    assert _dataset_kind(seq) == "sequence" and _dataset_kind(tmp_path) is None


def test_cli_adapt_refuses_frames_below_the_minimum_size(tmp_path, capsys):
    # predict refuses a 16x12 video; adapt used to train on it
    import cv2

    tiny = tmp_path / "tiny.avi"
    vw = cv2.VideoWriter(str(tiny), cv2.VideoWriter_fourcc(*"MJPG"), 10, (16, 12))
    for i in range(4):
        vw.write(np.full((12, 16, 3), 40 * (i + 1), np.uint8))
    vw.release()
    err = _one_line_error(capsys, main(["adapt", "--video", str(tiny), "--out", str(tmp_path / "r"), "--size", "64x96",
                                        "--steps", "1", "--batch-size", "1", "--pose-warmup", "1", "--quiet"]))
    assert "16x12" in err and "smaller than the minimum" in err
    assert not (tmp_path / "r" / "model.pt").exists()


def test_cli_adapt_holds_frames_at_its_size_and_checks_intrinsics(seq, tmp_path, capsys, monkeypatch):
    err = _one_line_error(capsys, main(["adapt", "--frames", str(seq), "--out", str(tmp_path / "r"),
                                        "--intrinsics", "100,100,-5000,60", "--size", "64x96", "--steps", "1",
                                        "--batch-size", "1", "--pose-warmup", "1", "--quiet"]))
    assert "principal point" in err and "outside the 96x64 (width x height) frame" in err
    import uwdepth.refine.ssl.data as ssl_data

    got = []

    def stub(seqs, size, **kw):  # stop before the flow: only what was read matters here
        got.append(seqs)
        raise InputError("stopped before the flow")
    monkeypatch.setattr(ssl_data, "TripletSet", stub)
    main(["adapt", "--frames", str(seq), "--out", str(tmp_path / "r2"), "--size", "32x48",
          "--intrinsics", "1e9,1e9,47.5,31.5", "--quiet"])
    assert {f.shape for f in got[0][0].frames} == {(32, 48, 3)} and got[0][0].orig_size == SIZE
    warned = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(warned) == 1 and "field of view" in warned[0]


def test_cli_adapt_refuses_frames_that_would_not_fit_in_memory(seq, tmp_path, capsys, monkeypatch):
    """Before the flow (minutes on a long video) and before the run folder is claimed: one line
    with the estimate, what is available and what to do."""
    import uwdepth.refine.ssl.data as ssl_data
    from uwdepth.refine.ssl.data import FRAME_BYTES_PER_PIXEL, TRIPLET_BYTES_PER_PIXEL, check_memory

    px = SIZE[0] * SIZE[1]
    monkeypatch.setattr(ssl_data, "available_memory", lambda: (1 << 30) + 6 * px * 30)  # the reserve + too little
    got = []
    monkeypatch.setattr(ssl_data, "TripletSet", lambda *a, **k: got.append(a) or (_ for _ in ()).throw(
        InputError("stopped before the flow")))
    err = _one_line_error(capsys, main(["adapt", "--frames", str(seq), "--out", str(tmp_path / "r"),
                                        "--size", "64x96", "--quiet"]))
    assert err.startswith("uwdepth adapt: error: 6 frames at 64x96 need about")
    assert "and the networks about 1.0 GB: more than the 1.0 GB available" in err and "--stride N or --max-frames N" in err and "--size" in err
    assert not got and not (tmp_path / "r").exists()
    # the estimate: the triplets' bytes and the caller's extra per pixel, the loaded frames counted as had
    monkeypatch.setattr(ssl_data, "available_memory", lambda: 1 << 40)
    assert check_memory(6, SIZE, extra_bytes_per_pixel=16) == 6 * px * (TRIPLET_BYTES_PER_PIXEL + 16)
    need = 10 * px * TRIPLET_BYTES_PER_PIXEL
    monkeypatch.setattr(ssl_data, "available_memory", lambda: need - 10 * px * FRAME_BYTES_PER_PIXEL + (1 << 30))
    assert check_memory(10, SIZE) == need  # just fits
    monkeypatch.setattr(ssl_data, "available_memory", lambda: need - 10 * px * FRAME_BYTES_PER_PIXEL + (1 << 30) - 1)
    with pytest.raises(InputError, match="^10 frames at 64x96"):
        check_memory(10, SIZE)
    monkeypatch.setattr(ssl_data, "available_memory", lambda: None)  # unknown: not refused
    assert check_memory(10**6, (4000, 6000)) > 0


def test_available_memory_reads_the_system():
    import sys

    from uwdepth.refine.ssl.data import available_memory

    got = available_memory()
    if sys.platform.startswith("linux"):
        assert isinstance(got, int) and got > 0
    else:
        assert got is None or got > 0
