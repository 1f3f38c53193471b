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
    # units and meaning of the numbers
    assert meta["depth"]["unit"] == "m" and "fractions of pixels" in meta["clipping"]["note"]
    assert "95th percentile (m" in meta["coefficients"]["beta_D_at_depth_note"]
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
    tiny_depth = tmp_path / "tiny_depth"  # a map per frame (more maps than frames are refused first)
    tiny_depth.mkdir()
    for i in range(3):
        (tiny_depth / f"{i:06d}.tif").write_bytes((depth_dir / f"{i:06d}.tif").read_bytes())
    capsys.readouterr()
    assert main(["restore", str(tiny), "--out", str(tmp_path / "t"), "--depth", str(tiny_depth),
                 "--encoding", "linear", "--no-progress"]) == 2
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


def _patch_avi(vid, *, rate=None, length=None):
    """Rewrite an MJPG AVI's header as some cameras and streams write it: ``rate`` frames per
    second (a 90 kHz clock and beyond), or ``length`` frames (0: the count is not recorded)."""
    import struct

    b = bytearray(vid.read_bytes())
    i, j = b.find(b"avih"), b.find(b"strh")
    if rate is not None:
        b[i + 8:i + 12] = struct.pack("<I", 1)            # microseconds per frame
        b[j + 28:j + 36] = struct.pack("<II", 1, rate)    # dwScale, dwRate
    if length is not None:
        b[i + 24:i + 28] = struct.pack("<I", length)      # dwTotalFrames
        b[j + 40:j + 44] = struct.pack("<I", length)      # dwLength
    vid.write_bytes(bytes(b))


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "error" in err and "Traceback" not in err, err
    return err


def test_restore_video_depth_folder_kind_from_the_json_beside_it(tmp_path, capsys):
    """``predict VIDEO --frames`` writes ``<stem>_depth/`` and, beside it, ``<stem>_depth.json``
    saying the maps are relative: restore takes them as relative (not metres) and refuses
    --per-survey on them, before any work."""
    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "p" / "dive_depth"
    write_dive_video(vid, depth_dir, 3, 64, 96)
    (tmp_path / "p" / "dive_depth.json").write_text(json.dumps({"kind": "relative", "frames": 3}))
    out = tmp_path / "v"
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear", "--out", str(out),
                 "--no-progress"]) == 0
    meta = json.loads((out / "dive_restore.json").read_text())
    assert meta["depth"]["kind"] == "relative" and meta["depth"]["kind_from"].endswith("dive_depth.json")
    assert meta["coefficients"]["coefficient_unit"] != "1/m"
    capsys.readouterr()
    assert main(["restore", str(vid), "--depth", str(depth_dir) + "/", "--per-survey", "--encoding", "linear",
                 "--out", str(tmp_path / "w"), "--no-progress"]) == 2
    err = _one_error(capsys)
    assert "--per-survey needs metric depth" in err and "dive_depth.json says the depth is relative" in err
    assert not (tmp_path / "w").exists()


def test_restore_video_fps_out_of_range_is_replaced_and_noted(tmp_path, capsys):
    """A frame rate the mp4 writer refuses (>= 65536, here 4e9 as a broken header says) is
    replaced by 10 fps, with a warning and a note in the JSON (it failed after the first frame,
    blaming the encoder)."""
    import cv2

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 2, 64, 96)
    _patch_avi(vid, rate=4_000_000_000)
    assert cv2.VideoCapture(str(vid)).get(cv2.CAP_PROP_FPS) >= 65536
    out = tmp_path / "v"
    capsys.readouterr()
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear", "--out", str(out),
                 "--no-progress"]) == 0
    assert "frames per second" in capsys.readouterr().err
    meta = json.loads((out / "dive_restore.json").read_text())
    assert meta["fps"] == 10.0 and "frames per second" in meta["fps_note"] and meta["frames"] == 2
    assert cv2.VideoCapture(str(out / "dive_restored.mp4")).get(cv2.CAP_PROP_FPS) == 10.0


def test_restore_video_unknown_frame_count(tmp_path, monkeypatch, capsys):
    """A video that does not record its frame count (a streamed file): --per-survey counts the
    frames first and fits on frames spread over the whole video (it took the first ones), the
    JSON says so (no garbage count), and a short --depth folder is refused before any work."""
    from uwdepth.cli import restore as cli_restore
    from uwprior import seathru as st

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 4, 64, 96)
    _patch_avi(vid, length=0)
    monkeypatch.setattr(cli_restore, "SURVEY_FRAMES", 2)
    read = []
    real = cli_restore._frame_depth
    monkeypatch.setattr(cli_restore, "_frame_depth", lambda d, i, s: read.append(i) or real(d, i, s))
    out = tmp_path / "v"
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--per-survey", "--encoding", "linear",
                 "--out", str(out), "--no-progress"]) == 0
    assert read[:2] == [0, 3]                      # the fit's frames: first and last, not 0 and 1
    meta = json.loads((out / "dive_restore.json").read_text())
    assert meta["frames"] == 4 and meta["expected_frames"] is None and not meta["ended_early"]
    assert "counted" in meta["frame_count_note"]
    (depth_dir / "000003.tif").unlink()
    calls = []
    monkeypatch.setattr(st, "seathru", lambda *a, **k: calls.append(1))
    capsys.readouterr()
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear",
                 "--out", str(tmp_path / "w"), "--no-progress"]) == 2
    assert "none for frame(s) 3" in _one_error(capsys) and calls == []
    assert not (tmp_path / "w").exists()


def test_restore_video_short_depth_folder_refused_before_any_work(tmp_path, monkeypatch, capsys):
    """Fewer depth maps than the video has frames: one line naming the missing frames, before any
    frame is restored (it failed at the first missing one, after restoring the others)."""
    from uwprior import seathru as st

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 4, 64, 96)
    for i in (2, 3):
        (depth_dir / f"{i:06d}.tif").unlink()
    calls = []
    monkeypatch.setattr(st, "seathru", lambda *a, **k: calls.append(1))
    capsys.readouterr()
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear",
                 "--out", str(tmp_path / "w"), "--no-progress"]) == 2
    err = _one_error(capsys)
    assert "2 depth maps for the 4 frames" in err and "frame(s) 2-3" in err and calls == []
    assert not (tmp_path / "w").exists()
    monkeypatch.undo()
    # a truncated video says more frames than it has: maps for the readable ones are enough
    # (what predict writes for it), restored with the ended-early warning
    import cv2

    long_vid, long_dir = tmp_path / "long.avi", tmp_path / "long_depth"
    write_dive_video(long_vid, long_dir, 8, 64, 96)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(long_vid.read_bytes()[: long_vid.stat().st_size // 2])
    cap, readable = cv2.VideoCapture(str(cut)), 0
    while cap.read()[0]:
        readable += 1
    cap.release()
    assert 0 < readable < 8
    for i in range(readable, 8):
        (long_dir / f"{i:06d}.tif").unlink()
    assert main(["restore", str(cut), "--depth", str(long_dir), "--encoding", "linear",
                 "--out", str(tmp_path / "c"), "--no-progress"]) == 0
    meta = json.loads((tmp_path / "c" / "cut_restore.json").read_text())
    assert meta["ended_early"] and meta["frames"] == readable


def test_restore_video_constant_frame_passed_through(tmp_path, capsys):
    """A black frame inside the video is written as read, named in one warning and listed in
    the JSON (it aborted the whole video without naming file or frame); the --per-survey fit
    leaves it out. A video of black frames only is refused in one line, nothing written."""
    import cv2

    src, depth_dir = tmp_path / "src.avi", tmp_path / "depth"
    write_dive_video(src, depth_dir, 5, 64, 96)
    cap, vid = cv2.VideoCapture(str(src)), tmp_path / "dive.avi"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (96, 64))
    near_black = np.full((64, 96, 3), 1, np.uint8)  # decodes to 0-2 codes: constant, as predict says
    near_black[:32] = 2
    for i in range(5):
        frame = cap.read()[1]
        vw.write(np.zeros_like(frame) if i == 2 else near_black if i == 3 else frame)
    vw.release()
    cap.release()
    for extra in ([], ["--per-survey"]):
        out = tmp_path / f"v{len(extra)}"
        capsys.readouterr()
        assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear", *extra,
                     "--out", str(out), "--no-progress"]) == 0, extra
        warn = [ln for ln in capsys.readouterr().err.splitlines() if "constant" in ln]
        assert len(warn) == 1 and "dive.avi" in warn[0] and "frame(s) 2-3" in warn[0], warn
        meta = json.loads((out / "dive_restore.json").read_text())
        assert meta["frames"] == 5 and meta["unrestored_frames"] == [2, 3]
        cap = cv2.VideoCapture(str(out / "dive_restored.mp4"))
        frames = [cap.read()[1] for _ in range(5)]
        cap.release()
        assert frames[2].max() < 10 and frames[1].max() > 50
    black = tmp_path / "black.avi"
    vw = cv2.VideoWriter(str(black), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (96, 64))
    for _ in range(2):
        vw.write(np.zeros((64, 96, 3), np.uint8))
    vw.release()
    for i in (2, 3, 4):  # a map per frame of black.avi (more maps than frames are refused first)
        (depth_dir / f"{i:06d}.tif").unlink()
    capsys.readouterr()
    assert main(["restore", str(black), "--depth", str(depth_dir), "--encoding", "linear",
                 "--out", str(tmp_path / "b"), "--no-progress"]) == 2
    assert "every frame is constant" in _one_error(capsys)
    assert not (tmp_path / "b").exists()


def test_restore_video_longer_depth_folder_refused_before_any_work(tmp_path, monkeypatch, capsys):
    """More depth maps than the video has frames (the folder of another, longer video) is one line
    naming the maps with no frame, before any work, also for a file that does not record its
    length (it was accepted, the first maps given to this video's frames). A truncated copy of
    the video the maps were made for is restored, its lost frames' maps named in the ended-early
    warning and the JSON; maps past the count its header records are still refused."""
    import shutil

    from uwprior import seathru as st

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 3, 64, 96)
    write_dive_video(tmp_path / "long.avi", tmp_path / "long_depth", 8, 64, 96)
    cut = tmp_path / "cut.avi"
    cut.write_bytes((tmp_path / "long.avi").read_bytes()[: (tmp_path / "long.avi").stat().st_size // 2])
    streamed = tmp_path / "streamed.avi"
    shutil.copy(vid, streamed)
    _patch_avi(streamed, length=0)
    calls = []
    monkeypatch.setattr(st, "seathru", lambda *a, **k: calls.append(1))
    args = ["--depth", str(tmp_path / "long_depth"), "--encoding", "linear", "--no-progress"]
    for v in (vid, streamed):
        capsys.readouterr()
        assert main(["restore", str(v), "--out", str(tmp_path / "w"), *args]) == 2, v
        err = _one_error(capsys)
        assert f"8 depth maps for the 3 frames of {v.name}" in err and "frame(s) 3-7" in err, err
        assert calls == [] and not (tmp_path / "w").exists()
    monkeypatch.undo()
    under = tmp_path / "under.avi"  # a header that says fewer frames than the file has: counted
    shutil.copy(vid, under)
    _patch_avi(under, length=2)
    assert main(["restore", str(under), "--depth", str(depth_dir), "--encoding", "linear", "--no-progress",
                 "--out", str(tmp_path / "u")]) == 0
    assert json.loads((tmp_path / "u" / "under_restore.json").read_text())["frames"] == 3
    capsys.readouterr()
    assert main(["restore", str(cut), "--out", str(tmp_path / "c"), *args]) == 0
    meta = json.loads((tmp_path / "c" / "cut_restore.json").read_text())
    n = meta["frames"]
    assert meta["ended_early"] and 0 < n < 8 and meta["depth"]["unused_maps"] == list(range(n, 8))
    warn = [ln for ln in capsys.readouterr().err.splitlines() if "ended early" in ln]
    assert len(warn) == 1 and f"depth maps of frame(s) {n}-7" in warn[0] and "were not used" in warn[0], warn
    for i in (8, 9):
        shutil.copy(tmp_path / "long_depth" / "000000.tif", tmp_path / "long_depth" / f"{i:06d}.tif")
    assert main(["restore", str(cut), "--out", str(tmp_path / "d"), *args]) == 2
    err = _one_error(capsys)
    assert f"10 depth maps for the {n} readable frames (of 8 it records)" in err and f"frame(s) {n}-9" in err
    assert not (tmp_path / "d").exists()


def test_restore_video_decode_error_mid_stream_ends_it_there(tmp_path, monkeypatch, capsys):
    """A decode failure mid-stream (cv2.error) ends the video there, as predict's read does (which
    then writes maps for the frames before it, and ended_early in its JSON): the frames before it
    are restored with the ended-early warning (it was a traceback)."""
    import cv2

    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "dive_depth"
    write_dive_video(vid, depth_dir, 4, 64, 96)
    for i in (2, 3):  # predict's read failed at frame 2: it wrote maps 0 and 1
        (depth_dir / f"{i:06d}.tif").unlink()
    (tmp_path / "dive_depth.json").write_text(json.dumps({"kind": "metric", "frames": 2, "expected_frames": 4,
                                                          "ended_early": True}))
    real = cv2.VideoCapture

    class Failing:  # frame 2 of dive.avi cannot be decoded
        def __init__(self, name):
            self._cap, self._n = real(name), 0

        def _next(self, step):
            if self._n == 2:
                raise cv2.error("decode failed")
            self._n += 1
            return step()

        def read(self):
            return self._next(self._cap.read)

        def grab(self):
            return self._next(self._cap.grab)

        def __getattr__(self, name):
            return getattr(self._cap, name)

    monkeypatch.setattr(cv2, "VideoCapture", Failing)
    capsys.readouterr()
    assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear",
                 "--out", str(tmp_path / "v"), "--no-progress"]) == 0
    assert "ended early (2 of 4 frames readable" in capsys.readouterr().err
    meta = json.loads((tmp_path / "v" / "dive_restore.json").read_text())
    assert meta["frames"] == 2 and meta["ended_early"] and "unused_maps" not in meta["depth"]


def test_restore_sequence_depth_folder_by_frame_names(tmp_path, capsys):
    """A --depth folder of ``predict --sequence DIR --frames`` numbers its maps by frame and lists
    each frame's file in ``frame_names`` of the JSON beside it: frames named from 000001.png (as
    ffmpeg numbers them) get maps 0, 1, 2, ... (each got its namesake, the next frame's depth,
    silently); an image the JSON does not list is one line."""
    from uwprior.formation import render_revised

    w3 = jerlov("1C")
    seq, depth_dir = tmp_path / "seq", tmp_path / "p" / "seq_depth"
    depth_dir.mkdir(parents=True)
    names = []
    for i in range(4):
        d = smooth_depth(48, 64, near=1.0, far=9.0, seed=i)
        I = render_revised(textured_radiance(48, 64, seed=i, dark_every=6), d, w3.beta, w3.beta_b, w3.B_inf)
        names.append(f"{i + 1:06d}.png")
        save_image(seq / names[-1], I)
        save_tiff(depth_dir / f"{i:06d}.tif", d)
    # the folder's sequence had one frame more (restoring some of a sequence's frames is fine)
    save_tiff(depth_dir / "000004.tif", smooth_depth(48, 64, near=1.0, far=9.0, seed=4))
    (tmp_path / "p" / "seq_depth.json").write_text(json.dumps({"kind": "metric", "frames": 5,
                                                               "frame_names": names + ["000005.png"]}))
    out = tmp_path / "o"
    assert main(["restore", str(seq), "--depth", str(depth_dir), "--encoding", "linear", "--no-figure",
                 "--out", str(out), "--no-progress"]) == 0
    for i, name in enumerate(names):
        meta = json.loads((out / f"{name[:-4]}_restore.json").read_text())
        assert meta["depth"]["source"].endswith(f"{i:06d}.tif"), (name, meta["depth"]["source"])
    save_image(seq / "extra.png", np.full((48, 64, 3), 0.5, np.float32))
    capsys.readouterr()
    assert main(["restore", str(seq / "extra.png"), "--depth", str(depth_dir), "--out", str(tmp_path / "x"),
                 "--no-progress"]) == 2
    assert "seq_depth.json lists no frame extra.png" in _one_error(capsys)
    assert not (tmp_path / "x").exists()


def test_restore_makes_z_depth_range_with_the_intrinsics(tmp_path, capsys):
    """The model needs range along each ray; depth maps hold z-depth. A dataset folder's
    intrinsics (meta/<stem>.json, as simulate writes them per frame) or --intrinsics convert it
    (the JSON says which, and its median is the range's); without them the depth is used as
    given, and relative depth is never converted (its zero is unknown); both said in the JSON."""
    data = _folder(tmp_path / "data", n=1)
    (data / "meta").mkdir()
    (data / "meta" / "f0.json").write_text(json.dumps({"intrinsics": {"fx": 40.0, "fy": 40.0, "cx": 47.5, "cy": 35.5,
                                                                      "width": 96, "height": 72}}))
    z = cv2.imread(str(data / "depth" / "f0.tif"), cv2.IMREAD_UNCHANGED)

    def restored(out, *extra, image=data / "rgb"):
        assert main(["restore", str(image), "--depth", str(data / "depth"), "--out", str(tmp_path / out),
                     "--no-progress", "--no-figure", *extra]) == 0
        return json.loads((tmp_path / out / "f0_restore.json").read_text())["depth"]

    d = restored("meta")
    assert "made range along each pixel's ray" in d["as_range"] and "f0.json" in d["as_range"]
    from uwprior.seathru import range_from_z

    assert d["median"] == pytest.approx(float(np.median(range_from_z(z, 40.0, 40.0, 47.5, 35.5))), rel=1e-3)
    assert d["median"] > 1.05 * float(np.median(z))
    d = restored("given", "--intrinsics", "80,80,47.5,35.5")  # --intrinsics wins over the folder's
    assert "--intrinsics" in d["as_range"] and "80, 80, 47.5, 35.5 px" in d["as_range"]
    assert "intrinsics_warning" not in d
    capsys.readouterr()
    d = restored("swapped", "--intrinsics", "80,80,35.5,80")  # cy beyond the 72-row image: warned, converted
    assert "principal point" in d["intrinsics_warning"] and "skewed" in d["intrinsics_warning"]
    warned = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln and "principal point" in ln]
    assert len(warned) == 1 and "f0.png" in warned[0]
    (data / "meta" / "f0.json").unlink()
    d = restored("none")
    assert "as given (no intrinsics" in d["as_range"] and d["median"] == pytest.approx(float(np.median(z)), rel=1e-3)
    d = restored("rel", "--depth-kind", "relative", "--intrinsics", "80,80,47.5,35.5")
    assert d["as_range"].startswith("relative") and d["median"] == pytest.approx(float(np.median(z)), rel=1e-3)
    capsys.readouterr()
    assert main(["restore", str(data / "rgb"), "--depth", str(data / "depth"), "--out", str(tmp_path / "bad"),
                 "--intrinsics", "80,80,47.5", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--intrinsics" in err and not (tmp_path / "bad").exists()


def test_restore_video_intrinsics_make_range(tmp_path):
    vid, depth_dir = tmp_path / "dive.avi", tmp_path / "depth"
    write_dive_video(vid, depth_dir, 3, 64, 96)
    for intr, want in ((None, "as given"), ("60,60,47.5,31.5", "made range"), ("60,60,47.5,500", "made range")):
        out = tmp_path / f"v{intr}"
        assert main(["restore", str(vid), "--depth", str(depth_dir), "--encoding", "linear", "--out", str(out),
                     "--no-progress", *(["--intrinsics", intr] if intr else [])]) == 0
        depth = json.loads((out / "dive_restore.json").read_text())["depth"]
        assert want in depth["as_range"]
        assert ("intrinsics_warning" in depth) == (intr is not None and intr.endswith(",500"))
