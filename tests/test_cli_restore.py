"""End-to-end tests of ``uwdepth restore`` (in-process CLI) on a small revised-model rendering."""

import json

import cv2
import numpy as np
import pytest

from uwdepth.cli.main import main
from uwprior.formation import render_revised
from uwprior.io import save_image, save_tiff
from uwprior.water import jerlov

from conftest import SAMPLES, smooth_depth, textured_radiance, write_dive_video


def _folder(root, n=2, h=72, w=96):
    w3 = jerlov("1C")
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    for i in range(n):
        d = smooth_depth(h, w, near=1.0, far=9.0 + i, seed=i)
        J = textured_radiance(h, w, seed=i, dark_every=6)
        I = render_revised(J, d, w3.beta, w3.beta_b, w3.B_inf)
        save_image(root / "rgb" / f"f{i}.png", I)
        save_tiff(root / "depth" / f"f{i}.tif", d)
    (root / "dataset.json").write_text(json.dumps({"rgb_encoding": "linear", "depth_units": "m"}))
    return root


@pytest.fixture
def data(tmp_path):
    return _folder(tmp_path / "data")


def test_restore_folder_with_depth(data, tmp_path):
    out = tmp_path / "out"
    assert main(["restore", str(data / "rgb"), "--depth", str(data / "depth"), "--out", str(out),
                 "--no-progress"]) == 0
    img = cv2.imread(str(out / "f0_restored.png"))
    assert img is not None and img.shape == (72, 96, 3) and img.dtype == np.uint8
    meta = json.loads((out / "f0_restore.json").read_text())
    assert meta["input_encoding"] == "linear"  # from dataset.json
    assert meta["coefficients"]["coefficient_unit"] == "1/m"
    assert meta["checks"]["jerlov"]["nearest_jerlov"] is not None
    assert cv2.imread(str(out / "f0_restore_figure.png")).shape[1] > 4 * 96
    # refusing to overwrite; per-survey and a float TIFF on request
    assert main(["restore", str(data / "rgb"), "--depth", str(data / "depth"), "--out", str(out),
                 "--no-progress"]) == 2
    assert main(["restore", str(data / "rgb"), "--depth", str(data / "depth"), "--out", str(out),
                 "--per-survey", "--format", "tiff32", "--denoise", "--overwrite", "--no-progress"]) == 0
    import tifffile

    t = tifffile.imread(str(out / "f1_restored.tif"))
    assert t.dtype == np.float32 and t.shape == (72, 96, 3)
    a = json.loads((out / "f0_restore.json").read_text())["coefficients"]
    b = json.loads((out / "f1_restore.json").read_text())["coefficients"]
    assert a["B_inf"] == b["B_inf"] and a["beta_D_params_abcd"] == b["beta_D_params_abcd"]


def test_restore_bad_input_one_line_nothing_written(data, tmp_path, capsys):
    out = tmp_path / "bad"
    small = tmp_path / "small.tif"
    save_tiff(small, np.ones((10, 10), np.float32))
    cases = [
        ["restore", str(data / "rgb" / "f0.png"), "--depth", str(small)],       # another size
        ["restore", str(data / "rgb"), "--depth", str(tmp_path / "nowhere")],    # missing
        ["restore", str(data / "rgb" / "f0.png"), "--depth", str(data / "depth" / "f0.tif"),
         "--gain-cap", "0.5"],
    ]
    nan = tmp_path / "nan.npy"
    np.save(nan, np.full((72, 96), np.nan, np.float32))
    cases.append(["restore", str(data / "rgb" / "f0.png"), "--depth", str(nan)])  # NaN = no depth
    flat = tmp_path / "flat.npy"
    np.save(flat, np.full((72, 96), 4.0, np.float32))
    cases.append(["restore", str(data / "rgb" / "f0.png"), "--depth", str(flat)])  # constant depth
    gray = tmp_path / "gray.png"
    cv2.imwrite(str(gray), np.full((72, 96), 128, np.uint8))
    cases.append(["restore", str(gray), "--depth", str(data / "depth" / "f0.tif")])
    cases.append(["restore", str(data / "rgb"), "--model", str(tmp_path / "x.pt"), "--per-survey"])
    for argv in cases:
        assert main(argv + ["--out", str(out), "--no-progress"]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error" in err and "Traceback" not in err, (argv, err)
    assert not out.exists() or not any(out.iterdir())


def test_restore_with_network_and_sparse(tmp_path):
    out = tmp_path / "net"
    img = SAMPLES / "underwater" / "rgb" / "0000.png"
    assert main(["restore", str(img), "--sparse", str(SAMPLES / "underwater" / "sparse" / "0000.csv"),
                 "--out", str(out), "--no-progress", "--no-figure"]) == 0
    meta = json.loads((out / "0000_restore.json").read_text())
    assert meta["depth"]["kind"] == "metric" and "sparse_fit" in meta["depth"]
    assert meta["depth"]["source"].startswith("network")
    assert not (out / "0000_restore_figure.png").exists()


def test_simulate_teach_restore_panel(tmp_path):
    out = tmp_path / "teach.png"
    assert main(["simulate", "--teach", str(SAMPLES / "inair" / "rgb" / "1.png"), "--depth",
                 str(SAMPLES / "inair" / "depth" / "1.png"), "--water", "III", "--distances", "3",
                 "--out", str(out), "--restore-panel"]) == 0
    panel = cv2.imread(str(tmp_path / "teach_restore.png"))
    assert panel is not None and panel.shape[1] > panel.shape[0]


def test_restore_video_per_survey(tmp_path):
    h, w = 64, 96
    vid = tmp_path / "dive.avi"
    depth_dir = tmp_path / "depth"
    write_dive_video(vid, depth_dir, 4, h, w)
    out = tmp_path / "v"
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--per-survey", "--encoding", "linear",
                 "--out", str(out), "--no-progress"]) == 0
    cap = cv2.VideoCapture(str(out / "dive_restored.mp4"))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    assert n == 4
    meta = json.loads((out / "dive_restore.json").read_text())
    assert meta["frames"] == 4 and meta["per_survey"] and meta["coefficients"]["coefficient_unit"] == "1/m"
    # a rerun with --skip-existing leaves the finished video alone
    mtime = (out / "dive_restored.mp4").stat().st_mtime_ns
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--per-survey", "--encoding", "linear",
                 "--out", str(out), "--no-progress", "--skip-existing"]) == 0
    assert (out / "dive_restored.mp4").stat().st_mtime_ns == mtime
    # a missing frame depth is bad input: exit 2 and no video left behind
    (depth_dir / "000003.tif").unlink()
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--out", str(tmp_path / "w"),
                 "--no-progress"]) == 2
    assert not (tmp_path / "w" / "dive_restored.mp4").exists()


def test_restore_video_edge_cases(tmp_path, capsys):
    """A corrupt dataset.json beside the depth maps and frames below the minimum size are one
    line; a truncated video is written with the frames it has, a warning and ``ended_early``;
    --skip-existing with only the JSON left writes the set again."""
    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 8, 64, 96)
    capsys.readouterr()
    (depth_dir / "dataset.json").write_text("[1, 2]")
    args = ["--depth", str(depth_dir), "--encoding", "linear", "--no-progress"]
    assert main(["restore", str(vid), "--out", str(tmp_path / "a"), *args]) == 2
    err = capsys.readouterr().err
    assert "dataset.json" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    (depth_dir / "dataset.json").unlink()
    cut, out = tmp_path / "cut.avi", tmp_path / "v"
    cut.write_bytes(vid.read_bytes()[: vid.stat().st_size // 2])
    assert main(["restore", str(cut), "--out", str(out), *args]) == 0
    assert "ended early" in capsys.readouterr().err
    meta = json.loads((out / "cut_restore.json").read_text())
    assert meta["ended_early"] and 0 < meta["frames"] < meta["expected_frames"] == 8
    (out / "cut_restored.mp4").unlink()
    assert main(["restore", str(cut), "--out", str(out), "--skip-existing", *args]) == 0
    assert (out / "cut_restored.mp4").is_file()
    tiny = tmp_path / "tiny.avi"
    vw = cv2.VideoWriter(str(tiny), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (8, 8))
    for i in range(3):
        vw.write(np.full((8, 8, 3), 60 * i + 40, np.uint8))
    vw.release()
    capsys.readouterr()
    assert main(["restore", str(tiny), "--out", str(tmp_path / "t"), *args]) == 2
    err = capsys.readouterr().err
    assert "smaller than the minimum" in err and len(err.strip().splitlines()) == 1


def test_restore_video_and_json_appear_as_one_set(tmp_path, monkeypatch, capsys):
    """If the JSON cannot be written, the finished video is not left without it (a rerun with
    --skip-existing would take the video alone for done)."""
    import uwprior.io as uio

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 3, 64, 96)
    out = tmp_path / "v"

    def broken(obj):
        def w(tmp):
            raise OSError(28, "No space left on device")
        return w
    monkeypatch.setattr(uio, "json_writer", broken)
    code = main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear",
                 "--out", str(out), "--no-progress"])
    assert code != 0 and "Traceback" not in capsys.readouterr().err
    assert not (out / "dive_restored.mp4").exists() and not (out / "dive_restore.json").exists()
    assert not out.exists() or not any(out.iterdir())


def test_restore_recursive_does_not_give_one_depth_map_to_same_stem_images(tmp_path, capsys):
    from uwprior.formation import render
    from uwprior.io import save_image, save_tiff

    d = smooth_depth(48, 64, near=1.0, far=8.0, seed=0)
    img = render(textured_radiance(48, 64, seed=0), d, (0.4, 0.1, 0.05), (0.05, 0.3, 0.4))
    for sub in ("d1", "d2"):
        save_image(tmp_path / "rgb" / sub / "a.png", img)
    save_tiff(tmp_path / "depth" / "a.tif", d)      # one flat depth map for both images named a
    args = ["restore", str(tmp_path / "rgb"), "--recursive", "--depth", str(tmp_path / "depth"),
            "--encoding", "linear", "--no-progress"]
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "o1")]) == 2
    err = capsys.readouterr().err
    assert "d1/a" in err and "several inputs" in err and "Traceback" not in err
    for sub in ("d1", "d2"):                          # mirrored depth maps: each image its own
        save_tiff(tmp_path / "depth" / sub / "a.tif", d)
    assert main([*args, "--out", str(tmp_path / "o2")]) == 0
