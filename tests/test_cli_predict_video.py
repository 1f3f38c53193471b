"""``uwdepth predict VIDEO`` / ``--sequence DIR``: frame order and names, leftovers of killed runs,
Ctrl-C at the end of a run, implausible fps and frame counts, constant and gray frames, stale
frame folders, the stated depth range, odd frame sizes, and the one-line refusals (tiny videos
with the shipped model, in process)."""

import json
import os
import shutil
import signal

import cv2
import numpy as np
import pytest

from uwdepth.cli.main import main

from conftest import SAMPLES

IMAGE = SAMPLES / "underwater" / "rgb" / "0000.png"


def _run(*args):
    return main(["predict", *map(str, args), "--no-progress"])


def _frames(n, size=(48, 64)):
    rgb = cv2.imread(str(IMAGE))
    return [cv2.resize(np.roll(rgb, 4 * i, axis=1), (size[1], size[0])) for i in range(n)]


def _video(path, frames, fps=5.0):
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def _count(mp4):
    cap = cv2.VideoCapture(str(mp4))
    n = 0
    while cap.read()[0]:
        n += 1
    return n, int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt meanwhile (a shell running the tests in the background may
    have set it to "ignore")."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_sequence_frames_in_natural_order_and_named_in_the_json(tmp_path):
    from uwdepth.cli.outputs import FolderFrames

    seq = tmp_path / "nat"
    seq.mkdir()
    names = ["frame_1.png", "frame_2.png", "frame_10.png"]
    for name, f in zip(names, _frames(3)):
        cv2.imwrite(str(seq / name), f)
    (seq / "._frame_1.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    assert [p.name for p in FolderFrames(seq).paths] == names  # a plain sort: frame_1, frame_10, frame_2
    out = tmp_path / "o"
    assert _run("--sequence", seq, "--out", out, "--frames", "--temporal-window", 0) == 0
    meta = json.loads((out / "nat_depth.json").read_text())
    assert meta["frame_names"] == names
    assert sorted(p.name for p in (out / "nat_depth").iterdir()) == ["000000.npy", "000001.npy", "000002.npy"]


def test_a_killed_runs_leftovers_do_not_leak_into_the_next_output(tmp_path, capsys):
    vid = _video(tmp_path / "clip.avi", _frames(3))
    out = tmp_path / "o"
    (out / ".clip_depth.tmp").mkdir(parents=True)
    for i in range(20):  # a SIGKILLed run's 20 frames
        np.save(out / ".clip_depth.tmp" / f"{i:06d}.npy", np.zeros((4, 4), np.float32))
    (out / ".clip_depth.tmp.mp4").write_bytes(b"old frames")
    (out / ".clip_depth.abcd1234.tmp.json").write_text("{}")
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 0) == 0
    assert len(list((out / "clip_depth").glob("*.npy"))) == 3
    assert json.loads((out / "clip_depth.json").read_text())["frames"] == 3
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]
    assert "R, G and B" not in capsys.readouterr().err  # a colour video: no gray warning


def _kept(out, n):
    """Exactly the partial video (``n`` frames) and its frame folder are in ``out``."""
    assert sorted(p.name for p in out.iterdir()) == ["clip_depth.partial", "clip_depth.partial.mp4"]
    assert _count(out / "clip_depth.partial.mp4")[0] == n
    assert len(list((out / "clip_depth.partial").glob("*.npy"))) == n


def test_ctrl_c_while_the_figure_renders_keeps_the_partial(tmp_path, capsys, monkeypatch):
    import uwprior.temporal

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(uwprior.temporal, "consistency_figure", interrupted)
    vid = _video(tmp_path / "clip.avi", _frames(4))
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 1) == 130
    assert "(partial)" in capsys.readouterr().err
    _kept(out, 4)


@pytest.mark.parametrize("where", ["flush", "cleanup"])
def test_a_second_ctrl_c_keeps_the_partial(tmp_path, capsys, monkeypatch, sigint_raises, where):
    """Ctrl-C, then another one while the window's last frames are flushed, or while the frames
    are moved to the partial names (a real SIGINT: held until they are)."""
    import uwprior.temporal

    from uwdepth.cli import outputs

    if where == "flush":
        def flush(self):  # the end of the video (first Ctrl-C), then the cleanup's flush (second)
            raise KeyboardInterrupt
        monkeypatch.setattr(uwprior.temporal.TemporalWindow, "flush", flush)
    else:
        depth, keep = uwprior.temporal.VideoDepth.__call__, outputs._keep_partial

        def third_frame_interrupted(self, rgb, d):
            if len(self.records) == 2:
                raise KeyboardInterrupt
            return depth(self, rgb, d)

        def keep_partial(*a):
            os.kill(os.getpid(), signal.SIGINT)
            keep(*a)
        monkeypatch.setattr(uwprior.temporal.VideoDepth, "__call__", third_frame_interrupted)
        monkeypatch.setattr(outputs, "_keep_partial", keep_partial)
    vid = _video(tmp_path / "clip.avi", _frames(4))
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 1 if where == "flush" else 0) == 130
    err = capsys.readouterr().err
    assert "(partial)" in err and "Traceback" not in err
    _kept(out, 3 if where == "flush" else 2)  # flush: the window's last frame was never written


def test_ctrl_c_during_the_final_renames_lets_them_finish(tmp_path, capsys, monkeypatch, sigint_raises):
    import uwprior.io

    writer = uwprior.io.json_writer

    def json_writer(obj):
        w = writer(obj)

        def interrupted(tmp):
            os.kill(os.getpid(), signal.SIGINT)
            w(tmp)
        return interrupted

    monkeypatch.setattr(uwprior.io, "json_writer", json_writer)
    vid = _video(tmp_path / "clip.avi", _frames(3))
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 0) == 130
    assert sorted(p.name for p in out.iterdir()) == ["clip_consistency.png", "clip_depth", "clip_depth.json",
                                                     "clip_depth.mp4"]
    assert _count(out / "clip_depth.mp4")[0] == 3 and json.loads((out / "clip_depth.json").read_text())["frames"] == 3


def test_implausible_fps_and_unknown_frame_count(tmp_path, capsys, monkeypatch):
    """A 90 kHz clock reported as the fps (mp4v refuses >= 65536) and a streamed file's garbage
    frame count: written at the default fps, noted in the JSON; the count unknown (null)."""
    from uwprior.io import DEFAULT_FPS

    real = cv2.VideoCapture

    class Streamed:
        def __init__(self, path):
            self.cap = real(path)

        def get(self, prop):
            return {cv2.CAP_PROP_FPS: 90000.0, cv2.CAP_PROP_FRAME_COUNT: -9.2e16}.get(prop, self.cap.get(prop))

        def __getattr__(self, name):
            return getattr(self.cap, name)

    vid = _video(tmp_path / "clip.avi", _frames(3))
    monkeypatch.setattr(cv2, "VideoCapture", Streamed)
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--temporal-window", 0) == 0
    monkeypatch.setattr(cv2, "VideoCapture", real)
    meta = json.loads((out / "clip_depth.json").read_text())
    assert meta["fps"] == DEFAULT_FPS and "90000" in meta["fps_note"]
    assert meta["expected_frames"] is None and meta["frames"] == 3 and not meta["ended_early"]
    assert _count(out / "clip_depth.mp4")[0] == 3


def test_sequence_frame_rate_is_noted_and_fps_chooses_it(tmp_path, capsys):
    """A folder of frames has no frame rate: written at the default, said in the JSON and on
    stderr; ``--fps`` sets the rate of sequences and videos alike (no note); a bad one is refused."""
    from uwprior.io import DEFAULT_FPS

    seq = tmp_path / "seq"
    seq.mkdir()
    for i, f in enumerate(_frames(3)):
        cv2.imwrite(str(seq / f"{i}.png"), f)
    capsys.readouterr()
    assert _run("--sequence", seq, "--out", tmp_path / "a", "--temporal-window", 0) == 0
    meta = json.loads((tmp_path / "a" / "seq_depth.json").read_text())
    assert meta["fps"] == DEFAULT_FPS and "no frame rate" in meta["fps_note"] and "--fps" in meta["fps_note"]
    err = capsys.readouterr().err
    assert "no frame rate" in err and f"{DEFAULT_FPS:g} frames per second" in err
    cap = cv2.VideoCapture(str(tmp_path / "a" / "seq_depth.mp4"))
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(DEFAULT_FPS)
    vid = _video(tmp_path / "clip.avi", _frames(3), fps=5.0)
    assert _run("--sequence", seq, vid, "--out", tmp_path / "b", "--temporal-window", 0, "--fps", 24) == 0
    assert "frame rate" not in capsys.readouterr().err
    for stem in ("seq", "clip"):
        meta = json.loads((tmp_path / "b" / f"{stem}_depth.json").read_text())
        assert meta["fps"] == 24 and "fps_note" not in meta
        assert cv2.VideoCapture(str(tmp_path / "b" / f"{stem}_depth.mp4")).get(cv2.CAP_PROP_FPS) == pytest.approx(24)
    for bad in ("0", "-5", "nan", "abc", "5000"):
        assert _run("--sequence", seq, "--out", tmp_path / "c", "--fps", bad) == 2
        assert "--fps" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_predict_fps_literals_match_the_library():
    from uwdepth.cli import predict
    from uwprior import io

    assert predict.DEFAULT_FPS == io.DEFAULT_FPS and predict.FPS_RANGE == io.FPS_RANGE


def test_constant_and_gray_frames_are_warned_about_once(tmp_path, capsys):
    g = [cv2.cvtColor(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) for f in _frames(5)]
    g[2][:] = 0  # a black frame
    g[3][:] = 255  # a saturated one
    vid = _video(tmp_path / "gray.avi", g)
    out = tmp_path / "o"
    capsys.readouterr()
    assert _run(vid, "--out", out, "--temporal-window", 0) == 0
    err = capsys.readouterr().err
    assert err.count("are constant") == 1 and "frames 2, 3 are constant" in err
    assert err.count("R, G and B are equal") == 1
    meta = json.loads((out / "gray_depth.json").read_text())
    assert meta["constant_frames"] == [2, 3] and "R = G = B" in meta["input"]


def test_gray_sequence_replicated_is_recorded_without_a_warning(tmp_path, capsys):
    seq = tmp_path / "g"
    seq.mkdir()
    for i, f in enumerate(_frames(2)):
        cv2.imwrite(str(seq / f"{i}.png"), cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    capsys.readouterr()
    assert _run("--sequence", seq, "--gray", "replicate", "--out", tmp_path / "o", "--temporal-window", 0) == 0
    assert "warning" not in capsys.readouterr().err
    assert "--gray replicate" in json.loads((tmp_path / "o" / "g_depth.json").read_text())["input"]


def test_overwrite_without_frames_removes_the_old_frame_folder(tmp_path):
    vid = _video(tmp_path / "clip.avi", _frames(3))
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 0) == 0
    assert _run(vid, "--out", out, "--overwrite", "--temporal-window", 0) == 0
    assert not (out / "clip_depth").exists() and "npy" not in json.loads((out / "clip_depth.json").read_text())


def test_the_json_states_the_range_the_depth_spans(tmp_path):
    vid = _video(tmp_path / "clip.avi", _frames(3))
    out = tmp_path / "o"
    assert _run(vid, "--out", out, "--frames", "--temporal-window", 0) == 0
    meta = json.loads((out / "clip_depth.json").read_text())
    d = np.stack([np.load(p) for p in sorted((out / "clip_depth").glob("*.npy"))])
    assert "[1e-4, 1]" not in meta["unit"] and ">= 1e-4" in meta["unit"] and d.min() >= 1e-4
    assert meta["depth_range"] == pytest.approx([float(d.min()), float(d.max())])


def test_sequence_in_its_own_output_folder_skips_its_outputs(tmp_path):
    seq = tmp_path / "self"
    seq.mkdir()
    for i, f in enumerate(_frames(3)):
        cv2.imwrite(str(seq / f"{i:04d}.png"), f)
    for _ in range(2):
        assert _run("--sequence", seq, "--out", seq, "--overwrite", "--temporal-window", 0) == 0
    meta = json.loads((seq / "self_depth.json").read_text())
    assert meta["frames"] == 3 and meta["frame_names"] == ["0000.png", "0001.png", "0002.png"]


def test_odd_sized_video_keeps_every_row_and_column(tmp_path):
    from uwprior.viz import depth_png

    seq = tmp_path / "odd"  # frames, as OpenCV's own video writers crop odd sizes
    seq.mkdir()
    for i, f in enumerate(_frames(2, size=(47, 63))):
        cv2.imwrite(str(seq / f"{i}.png"), f)
    out = tmp_path / "o"
    assert _run("--sequence", seq, "--out", out, "--temporal-window", 0) == 0
    vis = depth_png(np.ones((47, 63), np.float32), vmin=0.05, vmax=0.9)
    n, h, w = _count(out / "odd_depth.mp4")
    assert n == 2 and (h, w) == (48, vis.shape[1] + vis.shape[1] % 2)


def test_ply_of_relative_depth_does_not_say_metres(tmp_path):
    out = tmp_path / "o"
    assert _run(IMAGE, "--out", out, "--intrinsics", "400,400,160,120") == 0
    points = json.loads((out / "0000_depth.json").read_text())["ply"]["points"]
    assert "relative" in points and not points.startswith("metres")


@pytest.mark.parametrize("case", ["sparse", "sparse-dir", "same-stem", "window"])
def test_video_refusals_are_one_line_that_points_the_right_way(tmp_path, capsys, case):
    vid = _video(tmp_path / "clip.avi", _frames(1))
    args = [vid]
    if case == "sparse":
        (tmp_path / "sp.csv").write_text("row,col,depth_m\n1,1,2.0\n")
        args += ["--sparse", tmp_path / "sp.csv"]
    elif case == "sparse-dir":
        (tmp_path / "sp").mkdir()
        shutil.copy(SAMPLES / "underwater" / "sparse" / "0000.csv", tmp_path / "sp" / "clip.csv")
        args += ["--sparse", tmp_path / "sp"]
    elif case == "same-stem":
        (tmp_path / "b").mkdir()
        args.append(shutil.copy(vid, tmp_path / "b" / "clip.avi"))
    else:
        args += ["--temporal-window", 11]
    capsys.readouterr()
    assert _run(*args, "--out", tmp_path / "o") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    if case.startswith("sparse"):
        assert "videos" in err and "no sparse points" in err
    elif case == "same-stem":
        assert "--recursive" not in err and "rename one" in err
    else:
        assert "--temporal-window" in err and "at most 10" in err
    assert not (tmp_path / "o").exists()
