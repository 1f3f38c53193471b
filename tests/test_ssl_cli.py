"""``uwdepth train-ssl`` end to end (tiny) and its bad-input errors: one line, exit 2."""

from __future__ import annotations

import json

import pytest

import ssl_scene as sc
from uwdepth.cli.main import main
from uwprior.io import save_image


def _one_line_error(capsys, rc):
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def frames_dir(tmp_path):
    frames, _, K, _ = sc.sequence(4, 64, 96)
    for i, f in enumerate(frames):
        save_image(tmp_path / "plain" / f"{i:04d}.png", f)
    return tmp_path / "plain", f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"


def test_train_ssl_runs_and_refuses_to_overwrite(frames_dir, tmp_path, capsys):
    folder, intr = frames_dir
    out = tmp_path / "run"
    args = ["train-ssl", "--frames", str(folder), "--intrinsics", intr, "--out", str(out), "--size", "64x96",
            "--steps", "2", "--batch-size", "1", "--quiet"]
    assert main(args) == 0
    assert (out / "model.pt").is_file() and (out / "checkpoint.pt").is_file()
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["height"] == 64 and cfg["enh_bp"] and not cfg["enh_fp"]
    assert cfg["lr_schedule"] == "step" and cfg["augment"] and cfg["lambda_s"] == 1e-3
    assert cfg["init_encoder"] is None and cfg["model"]["depth"]["scales"] == 4
    assert cfg["lambda_c"] == 0.05 and cfg["precise_bn"] == 256
    assert len((out / "log.jsonl").read_text().splitlines()) == 1
    capsys.readouterr()
    err = _one_line_error(capsys, main(args))
    assert "--resume" in err and "--overwrite" in err
    assert main(args[:-4] + ["4", "--batch-size", "1", "--quiet", "--resume"]) == 0
    assert json.loads((out / "log.jsonl").read_text().splitlines()[-1])["step"] == 4


def test_missing_intrinsics(frames_dir, tmp_path, capsys):
    folder, _ = frames_dir
    err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--out", str(tmp_path / "r")]))
    assert "intrinsics are required" in err
    err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--intrinsics", "1,2",
                                        "--out", str(tmp_path / "r")]))
    assert "fx,fy,cx,cy" in err


def test_unreadable_video(tmp_path, capsys):
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(b"\x00garbage" * 50)
    err = _one_line_error(capsys, main(["train-ssl", "--video", str(bad), "--intrinsics", "80,80,47.5,31.5",
                                        "--out", str(tmp_path / "r")]))
    assert "clip.mp4" in err
    assert not (tmp_path / "r" / "model.pt").exists()


def test_bad_size(frames_dir, tmp_path, capsys):
    folder, intr = frames_dir
    err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--intrinsics", intr,
                                        "--out", str(tmp_path / "r"), "--size", "60x96"]))
    assert "multiples of 32" in err


def test_negative_weights_are_refused(frames_dir, tmp_path, capsys):
    folder, intr = frames_dir
    for opt in ("--lambda-c", "--precise-bn"):
        err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--intrinsics", intr,
                                            "--out", str(tmp_path / "r"), opt, "-1"]))
        assert ">= 0" in err
    assert not (tmp_path / "r" / "model.pt").exists()


def test_train_ssl_init_encoder(frames_dir, tmp_path, capsys):
    folder, intr = frames_dir
    base = ["train-ssl", "--frames", str(folder), "--intrinsics", intr, "--size", "64x96", "--steps", "1",
            "--batch-size", "1", "--quiet"]
    assert main(base + ["--out", str(tmp_path / "r"), "--init-encoder", "shipped:rgb"]) == 0
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["init_encoder"] == "shipped:rgb" and cfg["model"]["depth"]["width"] == 0.75
    capsys.readouterr()
    err = _one_line_error(capsys, main(base + ["--out", str(tmp_path / "s"), "--init-encoder", str(tmp_path / "no.pt")]))
    assert "no such refine checkpoint" in err


def _stop_at_triplets(monkeypatch):
    """Replace TripletSet by a stub that records the sequences it gets and stops the run (exit 2)."""
    import uwdepth.refine.ssl.data as ssl_data
    from uwprior.errors import InputError

    got = []

    def stub(seqs, size, **kw):
        got.append((size, seqs))
        raise InputError("stopped before the flow")
    monkeypatch.setattr(ssl_data, "TripletSet", stub)
    return got


def test_frames_are_held_at_the_training_size(frames_dir, tmp_path, capsys, monkeypatch):
    # the 64x96 frames are shrunk to --size 32x64 as they are read (not kept at full size until the flow)
    folder, intr = frames_dir
    got = _stop_at_triplets(monkeypatch)
    main(["train-ssl", "--frames", str(folder), "--intrinsics", intr, "--out", str(tmp_path / "r"),
          "--size", "32x64", "--quiet"])
    (size, seqs), = got
    assert size == (32, 64) and {f.shape for f in seqs[0].frames} == {(32, 64, 3)}
    assert seqs[0].orig_size == (64, 96)


def test_implausible_intrinsics(frames_dir, tmp_path, capsys, monkeypatch):
    folder, _ = frames_dir
    err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--intrinsics", "100,100,-5000,60",
                                        "--out", str(tmp_path / "r"), "--size", "64x96", "--steps", "1",
                                        "--batch-size", "1", "--quiet"]))
    assert "principal point" in err and "outside the 96x64 (width x height) frame" in err
    assert not (tmp_path / "r").exists()
    _stop_at_triplets(monkeypatch)
    main(["train-ssl", "--frames", str(folder), "--intrinsics", "1e9,1e9,47.5,31.5", "--out", str(tmp_path / "r"),
          "--quiet"])
    warned = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert len(warned) == 1 and "field of view" in warned[0] and "uwdepth train-ssl: warning:" in warned[0]


def test_frames_that_would_not_fit_in_memory_are_refused(frames_dir, tmp_path, capsys, monkeypatch):
    import uwdepth.refine.ssl.data as ssl_data

    folder, intr = frames_dir
    got = _stop_at_triplets(monkeypatch)
    monkeypatch.setattr(ssl_data, "available_memory", lambda: 1 << 20)
    err = _one_line_error(capsys, main(["train-ssl", "--frames", str(folder), "--intrinsics", intr,
                                        "--out", str(tmp_path / "r"), "--size", "64x96", "--quiet"]))
    assert err.startswith("uwdepth train-ssl: error: 4 frames at 64x96 need about") and "--max-frames" in err
    assert not got and not (tmp_path / "r").exists()
