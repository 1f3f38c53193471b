"""End-to-end tests of ``uwdepth train`` on tiny rendered data: run folder, resume after a stop
gives the same weights as an uninterrupted run, 2-process gloo DDP keeps ranks identical, and
bad input is one line with exit 2."""

import json
import os
import subprocess
import sys

import pytest
import torch

from uwdepth.cli.main import main
from uwdepth.refine.model import load_model

from refine_fixtures import write_tiny_dataset

TINY = ["--input-size", "48x64", "--batch", "2", "--threads", "1", "--no-progress", "--warmup", "2"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    return write_tiny_dataset(root / "data", 6), write_tiny_dataset(root / "val", 2, seed=1)


def test_train_writes_run_and_resume_matches(data, tmp_path, capsys):
    train, val = data
    a, b = tmp_path / "a", tmp_path / "b"
    # the attenuation loss picks pixels by rank (a discrete choice that amplifies rounding noise
    # between processes), so the resume comparison runs without it
    no_att = ["--loss-weight", "attenuation=0"]
    assert main(["train", "--data", str(train), "--val", str(val), "--out", str(a), "--epochs", "2",
                 "--keep-every", "1", *no_att, *TINY]) == 0
    for name in ("options.json", "log.jsonl", "last.pt", "model.pt", "epoch_001.pt", "epoch_002.pt"):
        assert (a / name).is_file()
    assert load_model(a / "epoch_001.pt")[0] is not None  # a snapshot is a loadable model file
    log = [json.loads(line) for line in (a / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2] and "val_abs_rel" in log[0] and "train_silog" in log[0]
    # stop after one epoch (as a kill after the checkpoint), then resume
    assert main(["train", "--data", str(train), "--out", str(b), "--epochs", "2", "--stop-after", "1",
                 *no_att, *TINY]) == 0
    assert len((b / "log.jsonl").read_text().splitlines()) == 1
    assert main(["train", "--data", str(train), "--out", str(b), "--epochs", "2", "--resume",
                 *no_att, *TINY]) == 0
    assert len((b / "log.jsonl").read_text().splitlines()) == 2
    la = [json.loads(x) for x in (a / "log.jsonl").read_text().splitlines()]
    lb = [json.loads(x) for x in (b / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in la] == [r["step"] for r in lb]
    assert lb[1]["train_loss"] == pytest.approx(la[1]["train_loss"], rel=1e-3)
    assert lb[1]["lr"] == pytest.approx(la[1]["lr"])
    # same weights up to rounding noise: oneDNN kernels are not bit-reproducible between calls,
    # and Adam turns rounding noise in near-zero gradients into steps of ~lr
    ma, mb = load_model(a / "model.pt")[0], load_model(b / "model.pt")[0]
    with torch.no_grad():
        diffs = torch.cat([(pa - pb).abs().flatten() for pa, pb in zip(ma.parameters(), mb.parameters())])
    assert float(diffs.mean()) < 1e-4
    # resuming a finished run does nothing, and says so
    before = (b / "model.pt").stat().st_mtime_ns
    capsys.readouterr()
    assert main(["train", "--data", str(train), "--out", str(b), "--epochs", "2", "--resume",
                 *no_att, *TINY]) == 0
    assert (b / "model.pt").stat().st_mtime_ns == before and "nothing to do" in capsys.readouterr().err
    assert main(["train", "--data", str(train), "--out", str(b), "--epochs", "3", "--resume", "--overwrite",
                 *no_att, *TINY]) == 2
    assert "exclude each other" in capsys.readouterr().err and (b / "model.pt").stat().st_mtime_ns == before


def test_train_refuses_bad_input(data, tmp_path, capsys):
    train, _ = data
    out = tmp_path / "run"
    assert main(["train", "--data", str(tmp_path / "nope"), "--out", str(out), *TINY]) == 2
    assert "no such dataset folder" in capsys.readouterr().err
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "1", *TINY]) == 0
    # existing run without --resume/--overwrite
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "1", *TINY]) == 2
    assert "--resume" in capsys.readouterr().err
    # resuming with another config is refused with the differing field named
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "2", "--resume",
                 "--variant", "rgb", *TINY]) == 2
    err = capsys.readouterr().err
    assert "another config" in err and "variant" in err and len(err.strip().splitlines()) == 1
    # a resume with another learning rate (which the restored optimiser would silently override)
    # or loss weights is refused, naming them; more epochs are allowed (the test above)
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "2", "--resume", "--lr", "1e-2",
                 "--loss-weight", "ssi=3", *TINY]) == 2
    err = capsys.readouterr().err
    assert "other training options" in err and "--lr" in err and "--loss-weights" in err
    assert len(err.strip().splitlines()) == 1
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "x"), "--resume", *TINY]) == 2
    assert "nothing to resume" in capsys.readouterr().err
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "y"), "--variant", "big", *TINY]) == 2


def test_train_network_sizes(data, tmp_path, capsys):
    """--rgb-width / --prior-width / --decoder-channels reach the stored config; bad sizes exit 2
    with a short message, no traceback."""
    train, _ = data
    out = tmp_path / "wide"
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "1", "--rgb-width", "1.0",
                 "--prior-width", "0.75", "--decoder-channels", "64,48,32,24", *TINY]) == 0
    cfg = load_model(out / "model.pt")[0].config
    assert (cfg.rgb_width, cfg.prior_width, tuple(cfg.decoder_channels)) == (1.0, 0.75, (64, 48, 32, 24))
    for bad in (["--decoder-channels", "64,48"], ["--decoder-channels", "a,b,c,d"], ["--rgb-width", "0"]):
        try:
            rc = main(["train", "--data", str(train), "--out", str(tmp_path / "bad"), *bad, *TINY])
        except SystemExit as exc:  # argparse's own type check
            rc = exc.code
        assert rc == 2
        err = capsys.readouterr().err
        assert bad[0] in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


def test_train_scale_shift_invariant_terms(data, tmp_path, capsys):
    """--loss-weight ssi=W grad=W switches the MiDaS terms on (logged per epoch, stored in
    options.json); an unknown name is one line, exit 2, no run folder. --camera-aug likewise."""
    train, _ = data
    out = tmp_path / "ssi"
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "1",
                 "--loss-weight", "ssi=30", "--loss-weight", "grad=15", *TINY]) == 0
    log = json.loads((out / "log.jsonl").read_text().splitlines()[0])
    assert log["train_ssi"] > 0 and log["train_grad"] > 0
    opts = json.loads((out / "options.json").read_text())["options"]
    assert opts["loss_weights"] == {"ssi": 30.0, "grad": 15.0}
    capsys.readouterr()
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "bad"),
                 "--loss-weight", "ssim=1", *TINY]) == 2
    err = capsys.readouterr().err
    assert "unknown loss weights" in err and "ssi" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()
    cam = tmp_path / "cam"
    assert main(["train", "--data", str(train), "--out", str(cam), "--epochs", "1", "--camera-aug", "0.5", *TINY]) == 0
    assert json.loads((cam / "options.json").read_text())["options"]["camera_aug"] == 0.5
    capsys.readouterr()
    assert main(["train", "--data", str(train), "--out", str(tmp_path / "bad"), "--camera-aug", "1.5", *TINY]) == 2
    err = capsys.readouterr().err
    assert "--camera-aug" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()
    roll = tmp_path / "roll"
    assert main(["train", "--data", str(train), "--out", str(roll), "--epochs", "1", "--roll", "0.5:90", *TINY]) == 0
    assert json.loads((roll / "options.json").read_text())["options"]["roll"] == [0.5, 90.0]
    for bad in ("0.5", "2:30", "0.5:200", "a:b"):
        capsys.readouterr()
        assert main(["train", "--data", str(train), "--out", str(tmp_path / "bad"), "--roll", bad, *TINY]) == 2
        err = capsys.readouterr().err
        assert "--roll" in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert not (tmp_path / "bad").exists()


def test_ddp_two_cpu_processes_identical_weights(data, tmp_path):
    train, _ = data
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "uwdepth.cli.main", "train", "--data", str(train), "--out", str(out), "--epochs", "1",
           "--steps-per-epoch", "2", "--save-rank-weights", *TINY]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    w0 = torch.load(out / "rank0.pt", weights_only=True)
    w1 = torch.load(out / "rank1.pt", weights_only=True)
    assert set(w0) == set(w1)
    assert all(torch.equal(w0[k], w1[k]) for k in w0)
    # the ranks trained: weights moved away from the seeded initialisation
    torch.manual_seed(0)
    from uwdepth.refine.model import DepthNet

    init = DepthNet(load_model(out / "model.pt")[0].config).state_dict()
    assert any(not torch.equal(init[k], w0[k]) for k in w0 if w0[k].is_floating_point())
    log = json.loads((out / "options.json").read_text())
    assert log["world_size"] == 2


def test_train_low_res_epochs(data, tmp_path, capsys, monkeypatch):
    """--low-res HxW:N: the first N epochs see crops of HxW (priors with a scaled patch), the rest
    the model's input size; the model and its config stay at --input-size; bad values exit 2."""
    from uwdepth.refine import data as data_mod
    from uwdepth.refine.config import config_for
    from uwdepth.refine.train import low_res_preprocess

    train, _ = data
    seen = []
    real = data_mod.DepthFolders.__getitem__

    def spy(self, i):
        item = real(self, i)
        seen.append((tuple(item["rgb"].shape[1:]), tuple(item["prior"].shape[1:])))
        return item

    monkeypatch.setattr(data_mod.DepthFolders, "__getitem__", spy)
    out = tmp_path / "low"
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "3", "--steps-per-epoch", "1",
                 "--low-res", "32x48:2", *TINY]) == 0
    # batch 2, one step per epoch: two epochs at 32x48, then one at 48x64
    assert seen == [((32, 48), (32, 48))] * 4 + [((48, 64), (48, 64))] * 2
    assert tuple(load_model(out / "model.pt")[0].config.input_size) == (48, 64)
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["size"] for r in log] == ["32x48", "32x48", "48x64"]
    cfg = config_for("fused")  # 240x320, patch 7: half the rows -> patch 3, same -> 7
    assert low_res_preprocess(cfg, (120, 160)).config.prior_patch == 3
    assert low_res_preprocess(cfg, (240, 320)).config.prior_patch == 7
    assert low_res_preprocess(cfg, (160, 224)).config.prior_patch == 5
    for bad in ("32x48", "32x48:x", "axb:1", "32x48:3"):
        assert main(["train", "--data", str(train), "--out", str(tmp_path / "bad"), "--epochs", "3",
                     "--low-res", bad, *TINY]) == 2
        err = capsys.readouterr().err
        assert "--low-res" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


def test_ema_model_follows_the_update_rule():
    """ema_model: after n updates each float tensor is the warmed-up exponential average
    (decay min(d, n / (n + 1)) with n updates before: the plain mean, then the EMA; the first
    update a copy), computed here by
    hand; integer buffers are copied."""
    from uwdepth.refine.train import ema_model

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 4, 3), torch.nn.BatchNorm2d(4))
    avg = ema_model(net, 0.8)
    ref = {k: None for k in net.state_dict()}
    for k_upd in range(8):
        with torch.no_grad():
            for p in net.parameters():
                p.add_(torch.randn_like(p))
            net[1].running_mean.add_(1.0)
            net[1].num_batches_tracked.add_(3)
        avg.update_parameters(net)
        for name, v in net.state_dict().items():
            if ref[name] is None or not v.is_floating_point():
                ref[name] = v.clone()
            else:
                d = min(0.8, k_upd / (k_upd + 1.0))  # k_upd updates averaged before this one
                ref[name] = d * ref[name] + (1 - d) * v
    got = avg.module.state_dict()
    for name, v in ref.items():
        assert torch.allclose(got[name].double(), v.double(), atol=1e-6), name
    with pytest.raises(Exception, match="decay"):
        ema_model(net, 1.0)


def test_train_ema_files_and_resume(data, tmp_path, capsys):
    """--ema D,D: ema_<D>.pt beside model.pt (loadable, different weights), snapshots with
    --keep-every, the averages survive a stop + resume; a resume with other decays and bad
    values are one line, exit 2."""
    train, _ = data
    no_att = ["--loss-weight", "attenuation=0"]
    a, b = tmp_path / "a", tmp_path / "b"
    args = ["--data", str(train), "--epochs", "2", "--ema", "0.9,0.5", *no_att, *TINY]
    assert main(["train", "--out", str(a), "--keep-every", "1", *args]) == 0
    for name in ("ema_0.5.pt", "ema_0.9.pt", "epoch_001_ema_0.9.pt", "epoch_002_ema_0.5.pt"):
        assert (a / name).is_file(), name
    m, e = load_model(a / "model.pt")[0], load_model(a / "ema_0.9.pt")[0]
    assert m.config == e.config
    assert any(not torch.equal(p, q) for p, q in zip(m.parameters(), e.parameters()))
    assert main(["train", "--out", str(b), "--stop-after", "1", *args]) == 0
    assert main(["train", "--out", str(b), "--resume", *args]) == 0
    ea, eb = load_model(a / "ema_0.9.pt")[0], load_model(b / "ema_0.9.pt")[0]
    with torch.no_grad():
        diffs = torch.cat([(p - q).abs().flatten() for p, q in zip(ea.parameters(), eb.parameters())])
    assert float(diffs.mean()) < 1e-4
    capsys.readouterr()
    assert main(["train", "--out", str(b), "--resume", "--data", str(train), "--epochs", "3",
                 "--ema", "0.99", *no_att, *TINY]) == 2
    err = capsys.readouterr().err
    assert "--ema" in err and "Traceback" not in err
    for bad in ("1.5", "x", "0", ","):
        assert main(["train", "--out", str(tmp_path / "bad"), "--data", str(train), "--ema", bad, *TINY]) == 2
        err = capsys.readouterr().err
        assert "--ema" in err and "Traceback" not in err
    assert not (tmp_path / "bad").exists()


def test_train_resume_refuses_other_data_and_mends_the_log(data, tmp_path, capsys, monkeypatch):
    """--resume with other --data folders is refused (compared as absolute paths, so the same
    folders typed from another working folder are accepted); a log line lost to a kill between
    the checkpoint and the log (and a half-written line) is mended from the checkpoint."""
    train, val = data
    out = tmp_path / "run"
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "3", "--stop-after", "1",
                 *TINY]) == 0
    capsys.readouterr()
    assert main(["train", "--data", f"{train},{val}", "--out", str(out), "--epochs", "3", "--resume",
                 *TINY]) == 2
    err = capsys.readouterr().err
    assert "--data" in err and "other folders" in err and len(err.strip().splitlines()) == 1
    # the same folder as a relative path from another working folder is the same data
    monkeypatch.chdir(train.parent)
    (out / "log.jsonl").write_text("")  # as a kill after last.pt, before its log line
    with open(out / "log.jsonl", "a") as f:
        f.write('{"epoch": 2, "step"')  # and a half-written line of a later epoch
    assert main(["train", "--data", train.name, "--out", str(out), "--epochs", "3", "--stop-after", "1",
                 "--resume", *TINY]) == 0
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in log] == [1, 2]
    assert "train_loss" in log[0] and log[0]["step"] == 3


def test_train_time_limit_stops_between_epochs(data, tmp_path, capsys, monkeypatch):
    """--time-limit starts no epoch that would end after the limit (the first always runs);
    the stop is a checkpoint a --resume continues."""
    import time as time_mod

    import uwdepth.refine.train as train_mod

    clock = {"t": 1000.0}

    def fake_time():  # every call advances 20 s: an epoch takes several calls, so > 1 minute
        clock["t"] += 20.0
        return clock["t"]

    monkeypatch.setattr(train_mod.time, "time", fake_time)
    train, _ = data
    out = tmp_path / "run"
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "5", "--time-limit", "1.5",
                 *TINY]) == 0
    err = capsys.readouterr().err
    log = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert 1 <= len(log) < 5 and "--time-limit 1.5 min: stopped after epoch" in err and "--resume" in err
    monkeypatch.setattr(train_mod.time, "time", time_mod.time)
    assert main(["train", "--data", str(train), "--out", str(out), "--epochs", "5", "--resume", *TINY]) == 0
    assert [json.loads(x)["epoch"] for x in (out / "log.jsonl").read_text().splitlines()] == [1, 2, 3, 4, 5]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_train_bad_frame_leaves_no_half_made_run(tmp_path, capsys, monkeypatch):
    """Bad input found only during the first epoch (a gray frame that is not the first one) is one
    line and exit 2 and leaves no run folder (no options.json / log.jsonl of a run that never saved
    a checkpoint); a folder that existed before stays, emptied of what the run wrote. A problem of
    the whole folder (here: a gray first frame) and a --val folder without valid depth are refused
    before any training step."""
    import cv2
    import numpy as np

    import uwdepth.refine.train as train_mod

    data = write_tiny_dataset(tmp_path / "data", 4)
    rgb = cv2.imread(str(data / "rgb" / "0002.png"))
    cv2.imwrite(str(data / "rgb" / "0002.png"), cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY))
    args = ["train", "--data", str(data), "--epochs", "1", *TINY]
    args[args.index("--batch") + 1] = "4"  # every frame is loaded in the one step
    out = tmp_path / "run"
    assert main([*args, "--out", str(out)]) == 2
    assert "0002.png: gray image" in _one_line(capsys) and not out.exists()
    (tmp_path / "mine").mkdir()
    assert main([*args, "--out", str(tmp_path / "mine")]) == 2
    _one_line(capsys)
    assert list((tmp_path / "mine").iterdir()) == []

    def never(opts):
        raise AssertionError("training started")
    monkeypatch.setattr(train_mod, "train", never)
    first = write_tiny_dataset(tmp_path / "first", 2)
    rgb = cv2.imread(str(first / "rgb" / "0000.png"))
    cv2.imwrite(str(first / "rgb" / "0000.png"), cv2.cvtColor(rgb, cv2.COLOR_BGR2GRAY))
    assert main(["train", "--data", str(first), "--out", str(out), "--epochs", "1", *TINY]) == 2
    assert "0000.png: gray image" in _one_line(capsys) and not out.exists()
    val = write_tiny_dataset(tmp_path / "val", 2, seed=1)
    for p in (val / "depth").glob("*.npy"):
        np.save(p, np.full((48, 64), np.nan, np.float32))
    good = write_tiny_dataset(tmp_path / "good", 2)
    assert main(["train", "--data", str(good), "--val", str(val), "--out", str(out), "--epochs", "1", *TINY]) == 2
    assert "no image with valid depth" in _one_line(capsys) and not out.exists()


def test_training_data_without_any_valid_depth_is_refused(tmp_path, capsys):
    """Depth maps all NaN (read as invalid) trained with loss 0 and wrote a model.pt, exit 0: now
    one line, exit 2, no run left."""
    import numpy as np

    data = write_tiny_dataset(tmp_path / "data", 2)
    for p in (data / "depth").glob("*.npy"):
        np.save(p, np.full((48, 64), np.nan, np.float32))
    out = tmp_path / "run"
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "1", *TINY]) == 2
    assert "no valid depth pixel (> 0) in any training sample" in _one_line(capsys) and not out.exists()


def test_frames_below_the_minimum_size_are_refused(tmp_path, capsys):
    """8x12 frames were upscaled to the input size and trained on in silence; every other command
    refuses images under 16 px."""
    data = write_tiny_dataset(tmp_path / "data", 2, size=(8, 12))
    out = tmp_path / "run"
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "1", *TINY]) == 2
    assert "12x8 (width x height) is smaller than the minimum 16x16" in _one_line(capsys) and not out.exists()
