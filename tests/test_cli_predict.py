"""End-to-end tests of ``uwdepth predict`` with the shipped model (in-process CLI)."""

import json
import shutil

import cv2
import numpy as np
import pytest

from uwdepth.cli.main import main

from conftest import SAMPLES

IMAGE = SAMPLES / "underwater" / "rgb" / "0000.png"
SPARSE = SAMPLES / "underwater" / "sparse" / "0000.csv"


def test_predict_default_model_writes_relative_depth(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["predict", str(IMAGE), "--out", str(out), "--no-progress"]) == 0
    d = np.load(out / "0000_depth.npy")
    h, w = cv2.imread(str(IMAGE)).shape[:2]
    assert d.shape == (h, w) and d.dtype == np.float32
    assert d.min() >= 1e-4 - 1e-6 and d.max() <= 1.0 + 1e-6 and d.std() > 0
    png = cv2.imread(str(out / "0000_depth.png"))
    assert png is not None and png.shape[0] == h
    assert '"kind": "relative"' in (out / "0000_depth.json").read_text()
    assert np.isfinite(d).all() and d.min() > 0  # dense, as the JSON says
    note = json.loads((out / "0000_depth.json").read_text())["npy"]
    assert "dense: every pixel finite and > 0 (in [1e-4, 1], relative), no invalid marker" in note
    # refusing to overwrite, then overwriting on request
    assert main(["predict", str(IMAGE), "--out", str(out), "--no-progress"]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["predict", str(IMAGE), "--out", str(out), "--overwrite", "--no-progress"]) == 0


def test_predict_folder_frames_in_threads_equal_one_thread(tmp_path):
    """``--threads 2`` over a folder runs two frames at once (one torch thread each): the same
    depth as ``--threads 1``, to float rounding of the thread count inside torch."""
    outs = {}
    for t in (1, 2):
        outs[t] = tmp_path / f"t{t}"
        assert main(["predict", str(SAMPLES / "underwater" / "rgb"), "--out", str(outs[t]),
                     "--threads", str(t), "--no-progress"]) == 0
    names = sorted(p.name for p in outs[1].glob("*_depth.npy"))
    assert len(names) >= 3 and names == sorted(p.name for p in outs[2].glob("*_depth.npy"))
    for n in names:
        np.testing.assert_allclose(np.load(outs[2] / n), np.load(outs[1] / n), atol=1e-5)


def test_predict_sparse_metric_and_ply(tmp_path):
    out = tmp_path / "m"
    assert main(["predict", str(IMAGE), "--out", str(out), "--sparse", str(SPARSE),
                 "--intrinsics", "400,400,242,152", "--ply", "--no-progress"]) == 0
    d = np.load(out / "0000_depth.npy")
    mm = cv2.imread(str(out / "0000_depth_mm.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16
    np.testing.assert_allclose(mm.astype(np.float64) / 1000.0, d, atol=1e-3)
    assert '"kind": "metric"' in (out / "0000_depth.json").read_text()
    assert np.isfinite(d).all() and d.min() > 0  # the completion is dense, as the JSON says
    assert "dense: every pixel finite and > 0 (metres, > 0)" in json.loads((out / "0000_depth.json").read_text())["npy"]
    data = (out / "0000.ply").read_bytes()
    assert data.startswith(b"ply\n")
    head, _, body = data.partition(b"end_header\n")
    lines = head.decode("ascii").splitlines()
    comments = [ln[len("comment "):] for ln in lines if ln.startswith("comment ")]
    assert "units: metres (metric depth)" in comments and "uwdepth point cloud, metric depth" in comments
    assert any("x right, y down, z forward" in c for c in comments)
    n = int(next(ln for ln in lines if ln.startswith("element vertex")).split()[-1])
    assert n > 0 and len(body) == n * 15
    xyz = np.frombuffer(body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "u1", 3)])
    assert d.min() - 1e-3 <= xyz["z"].min() and xyz["z"].max() <= d.max() + 1e-3  # z: the metric depth


def test_predict_help_states_sparse_and_intrinsics_units(capsys):
    """--sparse: z-depth in metres (not ranges); --intrinsics: pixels of the input image, with
    the pixel-centre convention of uwdepth simulate's dataset.json."""
    assert main(["predict", "-h"]) == 0
    text = "".join(capsys.readouterr().out.split())  # argparse's wrapping (also at hyphens) undone

    def says(phrase):
        return "".join(phrase.split()) in text
    assert says("--sparse CSV|DIR known depths (z-depth along the optical axis, m;")
    assert not says("known ranges")
    assert says("pinhole intrinsics in pixels of the input image")
    assert says("pixel (row i, col j) is centred at (u, v) = (j, i)")


def _write_video(path, n, size=(48, 64)):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (size[1], size[0]))
    rgb = cv2.imread(str(IMAGE))
    for i in range(n):
        frame = cv2.resize(np.roll(rgb, 4 * i, axis=1), (size[1], size[0]))
        vw.write(frame)
    vw.release()


def test_predict_video_and_truncated_video(tmp_path, capsys):
    vid = tmp_path / "clip.avi"
    _write_video(vid, 4)
    out = tmp_path / "v"
    assert main(["predict", str(vid), "--out", str(out), "--frames", "--no-progress"]) == 0
    cap = cv2.VideoCapture(str(out / "clip_depth.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    assert n == 4 and len(list((out / "clip_depth").glob("*.npy"))) == 4
    meta = json.loads((out / "clip_depth.json").read_text())
    assert "whole video" in meta["unit"] and "per-image" not in meta["unit"] and meta["npy"].startswith("<stem>_depth/")
    assert "dense: every pixel finite and > 0 (>= 1e-4, relative)" in meta["npy"]
    frames = np.stack([np.load(p) for p in sorted((out / "clip_depth").glob("*.npy"))])
    assert np.isfinite(frames).all() and frames.min() >= 1e-4 - 1e-7
    # the mp4 is for viewing; png_range (its colour range) is kept for readers of the old key
    assert "colour-mapped 8-bit" in meta["mp4"] and "lossy" in meta["mp4"] and "for viewing only" in meta["mp4"]
    assert "png_range" in meta["mp4"] and len(meta["png_range"]) == 2
    assert main(["predict", str(vid), "--out", str(tmp_path / "nof"), "--no-progress"]) == 0
    nof = json.loads((tmp_path / "nof" / "clip_depth.json").read_text())
    assert "npy" not in nof  # no frames written
    assert "only in the .npy frames that --frames writes" in nof["mp4"] and "png_range" in nof
    # a video cut short: the frames that could be read are all written
    cut = tmp_path / "cut.avi"
    _write_video(cut, 8)
    data = cut.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    assert main(["predict", str(cut), "--out", str(out), "--frames", "--no-progress"]) == 0
    written = len(list((out / "cut_depth").glob("*.npy")))
    assert 1 <= written < 8
    assert (out / "cut_depth.mp4").is_file()
    assert not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("case", ["missing", "gray", "checkpoint", "video", "notimage"])
def test_predict_bad_input_one_line(tmp_path, capsys, case):
    args = ["predict", "--out", str(tmp_path / "o"), "--no-progress"]
    if case == "missing":
        args.append(str(tmp_path / "nope.png"))
    elif case == "gray":
        g = tmp_path / "g.png"
        cv2.imwrite(str(g), np.full((20, 30), 128, np.uint8))
        args.append(str(g))
    elif case == "checkpoint":
        bad = tmp_path / "bad.pt"
        bad.write_bytes(b"\x00garbage" * 100)
        args += [str(IMAGE), "--model", str(bad)]
    elif case == "video":
        v = tmp_path / "broken.mp4"
        v.write_bytes(b"not a video" * 50)
        args.append(str(v))
    else:
        t = tmp_path / "x.txt"
        t.write_text("hello")
        args.append(str(t))
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("uwdepth predict: error:") and len(err.splitlines()) == 1
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_predict_flip_tta_is_recorded_and_changes_little(tmp_path):
    plain, flip = tmp_path / "plain", tmp_path / "flip"
    assert main(["predict", str(IMAGE), "--out", str(plain), "--no-progress"]) == 0
    assert main(["predict", str(IMAGE), "--out", str(flip), "--flip-tta", "--no-progress"]) == 0
    a, b = np.load(plain / "0000_depth.npy"), np.load(flip / "0000_depth.npy")
    assert a.shape == b.shape and 0 < np.abs(a - b).max() < 0.5
    assert '"flip_tta": true' in (flip / "0000_depth.json").read_text()
    assert "flip_tta" not in (plain / "0000_depth.json").read_text()
