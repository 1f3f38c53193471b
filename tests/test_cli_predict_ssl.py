"""``uwdepth predict --model RUN/model.pt`` with a checkpoint from ``uwdepth train-ssl``."""

from __future__ import annotations

import json

import numpy as np

import ssl_scene as sc
from uwdepth.cli.main import main
from uwprior.io import save_image


def test_predict_uses_an_ssl_checkpoint(tmp_path, capsys):
    frames, _, K, _ = sc.sequence(4, 64, 96)
    for i, f in enumerate(frames):
        save_image(tmp_path / "frames" / f"{i:04d}.png", f)
    intr = f"{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}"
    assert main(["train-ssl", "--frames", str(tmp_path / "frames"), "--intrinsics", intr,
                 "--out", str(tmp_path / "run"), "--size", "64x96", "--steps", "2",
                 "--batch-size", "1", "--quiet"]) == 0
    rc = main(["predict", str(tmp_path / "frames" / "0000.png"), "--model", str(tmp_path / "run" / "model.pt"),
               "--out", str(tmp_path / "pred"), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    depth = np.load(tmp_path / "pred" / "0000_depth.npy")
    assert depth.shape == (64, 96) and depth.dtype == np.float32
    assert np.isfinite(depth).all() and 0 < depth.max() <= 1.0 + 1e-6
    meta = json.loads((tmp_path / "pred" / "0000_depth.json").read_text())
    assert meta["kind"] == "relative" and meta["variant"] == "ssl-depthnet"
    # flip averaging works for such a model too (the mirrored prediction averaged, then scaled)
    rc = main(["predict", str(tmp_path / "frames" / "0000.png"), "--model", str(tmp_path / "run" / "model.pt"),
               "--out", str(tmp_path / "flip"), "--flip-tta", "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    flip = np.load(tmp_path / "flip" / "0000_depth.npy")
    assert flip.shape == depth.shape and np.isfinite(flip).all() and 0 < flip.max() <= 1.0 + 1e-6
    assert json.loads((tmp_path / "flip" / "0000_depth.json").read_text())["flip_tta"] is True
