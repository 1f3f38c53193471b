"""Regression tests of issue 14 (reliability): shared cores, interrupted runs, bad inputs that got
a traceback, options that should be refused, noise around the one-line error, outputs.

Each test names the issue item it guards. The CLI runs in-process unless the check needs a real
process (native stderr from FFmpeg, a real SIGINT: see ``test_cli_signals.py``)."""

import json
import os
import shutil
import tempfile

from pathlib import Path

import cv2
import numpy as np
import pytest

import uwprior
from uwdepth.cli import _runtime, outputs
from uwdepth.cli.main import build_parser, main
from uwprior.errors import InputError
from uwprior.io import atomic_write_set, npy_writer, read_depth

from conftest import SAMPLES
from refine_fixtures import write_tiny_dataset

UW = SAMPLES / "underwater"
IMAGE = UW / "rgb" / "0000.png"
TINY = ["--input-size", "48x64", "--batch", "2", "--threads", "1", "--no-progress", "--warmup", "2"]


def one_line_error(capsys, rc, needle=""):
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and ": error: " in lines[0] and needle in lines[0], err
    return lines[0]


def _img(path, arr):
    assert cv2.imwrite(str(path), arr)
    return path


def _write_video(path, n, size=(48, 64)):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (size[1], size[0]))
    rgb = cv2.imread(str(IMAGE))
    for i in range(n):
        vw.write(cv2.resize(np.roll(rgb, 4 * i, axis=1), (size[1], size[0])))
    vw.release()
    return path


# ------------------------------------------------------------------------- 1. shared cores
def test_process_defaults_set_once_and_user_value_kept(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.setenv("OPENCV_FFMPEG_LOGLEVEL", "24")  # the user's choice wins
    assert main(["--version"]) == 0
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    assert os.environ["OPENCV_FFMPEG_LOGLEVEL"] == "24"
    env = {}
    _runtime.configure_process(env)
    assert env == _runtime.DEFAULTS


def test_thread_default_is_stated_in_help():
    sub = build_parser()._subparsers._group_actions[0].choices
    for cmd in ("predict", "train", "train-ssl"):
        act = next(a for a in sub[cmd]._actions if "--threads" in a.option_strings)
        assert "default" in act.help, cmd


# ------------------------------------------------------------ 2. Ctrl-C during predict VIDEO
def test_interrupted_video_is_kept_as_partial_and_rerun_works(tmp_path, capsys, monkeypatch):
    from uwdepth.refine import infer

    vid = _write_video(tmp_path / "clip.avi", 6)
    out = tmp_path / "o"
    real = infer.Predictor.__call__
    calls = {"n": 0}

    def interrupt_at_3(self, rgb, **kw):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(self, rgb, **kw)

    monkeypatch.setattr(infer.Predictor, "__call__", interrupt_at_3)
    assert main(["predict", str(vid), "--out", str(out), "--frames", "--no-progress"]) == 130
    err = capsys.readouterr().err
    assert "clip_depth.partial.mp4 (partial)" in err and "was not written" in err
    assert not (out / "clip_depth.mp4").exists() and not (out / "clip_depth.json").exists()
    assert (out / "clip_depth.partial.mp4").is_file()
    assert len(list((out / "clip_depth.partial").glob("*.npy"))) == 3
    assert not list(out.glob(".*tmp*"))
    monkeypatch.setattr(infer.Predictor, "__call__", real)
    assert main(["predict", str(vid), "--out", str(out), "--no-progress"]) == 0  # not blocked
    assert not (out / "clip_depth.partial.mp4").exists()  # superseded by the complete video
    meta = json.loads((out / "clip_depth.json").read_text())
    assert meta["frames"] == 6 and meta["kind"] == "relative"  # item 10: videos get a JSON too


# ------------------------------------------------------------------- 3. the six tracebacks
@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel")
    return write_tiny_dataset(root / "data", 4), write_tiny_dataset(root / "val", 2, seed=1)


@pytest.mark.parametrize("case", ["predict-out-file", "lr", "weight-decay", "workers", "cuda", "save-every"])
def test_former_tracebacks_are_one_line(tmp_path, capsys, tiny, case):
    data, _ = tiny
    train = ["train", "--data", str(data), "--out", str(tmp_path / "run"), *TINY]
    if case == "predict-out-file":
        f = tmp_path / "file.txt"
        f.write_text("x")
        argv = ["predict", str(IMAGE), "--out", str(f), "--no-progress"]
    elif case == "cuda":
        import torch

        if torch.cuda.is_available():
            pytest.skip("a CUDA device is present")
        argv = train + ["--device", "cuda"]
    elif case == "save-every":
        argv = ["train-ssl", "--frames", str(data / "rgb"), "--intrinsics", "50,50,32,24",
                "--out", str(tmp_path / "run"), "--save-every", "0"]
    else:
        argv = train + [f"--{case}", "-1"]
    one_line_error(capsys, main(argv))
    assert not (tmp_path / "run").exists()


# --------------------------------------------------------------- 4. interrupted folder runs
def test_set_writer_leaves_nothing_on_interrupt(tmp_path, monkeypatch):
    def boom(tmp):
        raise KeyboardInterrupt

    items = [(tmp_path / "a.npy", npy_writer(np.zeros(3))), (tmp_path / "b.npy", boom)]
    with pytest.raises(KeyboardInterrupt):
        atomic_write_set(items)
    assert list(tmp_path.iterdir()) == []
    # an interrupt between the renames removes the files of the set already placed
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    items = [(tmp_path / "a.npy", npy_writer(np.zeros(3))), (tmp_path / "b.npy", npy_writer(np.ones(3)))]
    with pytest.raises(KeyboardInterrupt):
        atomic_write_set(items)
    assert list(tmp_path.iterdir()) == []


def test_prior_skip_existing_resumes_a_folder(tmp_path, capsys):
    src = tmp_path / "in"
    shutil.copytree(UW / "rgb", src)
    out = tmp_path / "o"
    assert main(["prior", str(src), "--method", "ulad,mip", "--out", str(out)]) == 0
    kept = (out / "0002_ulad.npy").stat().st_mtime_ns
    (out / "0000_mip.png").unlink()  # as a run interrupted before the set writer left it
    capsys.readouterr()
    one_line_error(capsys, main(["prior", str(src), "--method", "ulad,mip", "--out", str(out)]),
                   "--skip-existing")
    assert main(["prior", str(src), "--method", "ulad,mip", "--out", str(out), "--skip-existing"]) == 0
    cap = capsys.readouterr()
    assert "0000.png: only part of its outputs exist" in cap.err and "2 image(s) skipped" in cap.out
    assert (out / "0000_mip.png").is_file() and (out / "0002_ulad.npy").stat().st_mtime_ns == kept
    assert main(["prior", str(src), "--out", str(out), "--skip-existing", "--overwrite"]) == 2


def test_predict_skip_existing(tmp_path, capsys):
    src = tmp_path / "in"
    src.mkdir()
    for s in ("0000", "0002"):
        shutil.copy(UW / "rgb" / f"{s}.png", src)
    out = tmp_path / "o"
    assert main(["predict", str(src / "0000.png"), "--out", str(out), "--no-progress"]) == 0
    kept = (out / "0000_depth.npy").stat().st_mtime_ns
    assert main(["predict", str(src), "--out", str(out), "--no-progress", "--skip-existing"]) == 0
    cap = capsys.readouterr()
    assert "0000.png: outputs exist, skipped" in cap.err and "1 skipped" in cap.out
    assert (out / "0002_depth.json").is_file() and (out / "0000_depth.npy").stat().st_mtime_ns == kept


def test_output_specs_drive_check_and_writer(tmp_path):
    rgb = np.random.default_rng(0).random((20, 30, 3)).astype(np.float32)
    depth = np.linspace(0.5, 3, 600, dtype=np.float32).reshape(20, 30)
    r = outputs.Rendered(rgb, depth, "metric", {"model": "x"}, 0.0, 10.0, intrinsics=(20, 20, 15, 10))
    written = outputs.write_image(tmp_path, "a", r)
    assert written == outputs.image_paths(tmp_path, "a", outputs.Wanted(metric=True, ply=True))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in written)
    assert {p.name for p in written} == {"a_depth.npy", "a_depth.png", "a_depth_mm.png", "a.ply", "a_depth.json"}
    np.testing.assert_array_equal(np.load(tmp_path / "a_depth.npy"), depth)  # not resampled


# ------------------------------------------------------------- 5. --sparse DIR, missing CSVs
def test_predict_sparse_dir_with_missing_csv(tmp_path, capsys):
    src, sp = tmp_path / "in", tmp_path / "sparse"
    src.mkdir()
    sp.mkdir()
    for s in ("0000", "0002"):
        shutil.copy(UW / "rgb" / f"{s}.png", src)
    shutil.copy(UW / "sparse" / "0000.csv", sp)
    out = tmp_path / "o"
    one_line_error(capsys, main(["predict", str(src), "--sparse", str(sp), "--out", str(out), "--no-progress"]),
                   "--sparse-missing relative")
    assert not out.exists()
    assert main(["predict", str(src), "--sparse", str(sp), "--sparse-missing", "relative", "--out", str(out),
                 "--no-progress"]) == 0
    cap = capsys.readouterr()
    assert "0002.png: no sparse CSV; written as relative depth" in cap.err
    assert "1 metric (--sparse), 1 relative" in cap.out
    assert json.loads((out / "0000_depth.json").read_text())["kind"] == "metric"
    assert json.loads((out / "0002_depth.json").read_text())["kind"] == "relative"


# ---------------------------------------------------------------------------- 6. train inputs
def test_train_checks_val_before_first_step_and_ignores_unstarted_run(tmp_path, capsys, tiny):
    data, val = tiny
    bad_val = tmp_path / "val"
    shutil.copytree(val, bad_val)
    (bad_val / "rgb" / "0001.png").write_bytes(b"\x89PNG\r\n\x1a\ntruncated")
    run = tmp_path / "run"
    one_line_error(capsys, main(["train", "--data", str(data), "--val", str(bad_val), "--out", str(run),
                                 "--epochs", "1", *TINY]), "not a readable image")
    assert not run.exists()  # refused before the first step: nothing written
    run.mkdir()
    (run / "options.json").write_text("{}")  # what a run that died before its checkpoint left
    (run / "log.jsonl").write_text("")
    one_line_error(capsys, main(["train", "--data", str(data), "--out", str(run), "--resume", *TINY]),
                   "nothing to resume")
    assert main(["train", "--data", str(data), "--out", str(run), "--epochs", "1", *TINY]) == 0
    assert (run / "last.pt").is_file()


# ---------------------------------------------------------------------------- 7. inspect size
def test_inspect_works_at_figure_resolution(tmp_path, capsys, monkeypatch):
    from uwdepth.cli import inspect_cmd

    big = cv2.resize(cv2.imread(str(IMAGE)), (1600, 1000), interpolation=cv2.INTER_CUBIC)
    path = _img(tmp_path / "big.png", big)
    seen = []
    real = uwprior.estimate

    def spy(rgb, method, **kw):
        seen.append(rgb.shape[:2])
        return real(rgb, method, **kw)

    monkeypatch.setattr(uwprior, "estimate", spy)
    assert main(["inspect", str(path), "--methods", "ulad,mip", "--out", str(tmp_path / "f.png")]) == 0
    assert seen and max(max(s) for s in seen) <= inspect_cmd.PANEL_MAX_SIDE


# ------------------------------------------------------------------ 8. options to be refused
@pytest.mark.parametrize("argv,needle", [
    (["predict", str(IMAGE), "--vmin", "5", "--vmax", "1"], "vmin must be below vmax"),
    (["predict", str(IMAGE), "--threads", "-3"], "--threads"),
    (["prior", str(IMAGE), "--workers", "0"], "--workers"),
    (["prior", str(IMAGE), "--workers", "-2"], "--workers"),
    (["train", "--data", "x", "--steps-per-epoch", "-1"], "--steps-per-epoch"),
    (["predict", str(IMAGE), "--vmax", "nan"], "--vmax"),
])
def test_bad_options_refused(tmp_path, capsys, argv, needle):
    one_line_error(capsys, main(argv + ["--out", str(tmp_path / "o")]), needle)
    assert not (tmp_path / "o").exists()


def test_ply_on_video_only_is_refused(tmp_path, capsys):
    vid = _write_video(tmp_path / "v.avi", 2)
    one_line_error(capsys, main(["predict", str(vid), "--intrinsics", "50,50,32,24", "--ply",
                                 "--out", str(tmp_path / "o")]), "images only")


@pytest.mark.parametrize("cmd", ["predict", "prior"])
@pytest.mark.parametrize("side", [1, 3, 15])
def test_one_minimum_size_for_predict_and_prior(tmp_path, capsys, cmd, side):
    img = _img(tmp_path / "t.png", np.random.default_rng(side).integers(0, 255, (side, side, 3), np.uint8))
    line = one_line_error(capsys, main([cmd, str(img), "--out", str(tmp_path / "o")]), "smaller than the minimum")
    assert "t.png" in line  # item 9: the message names the file


def test_small_video_and_sequence_frames_and_binary_lists_are_one_line(tmp_path, capsys):
    """Videos and --sequence folders have the images' minimum size (DIS flow raised on 8x8
    frames); a .txt list that is not text is one line (it raised UnicodeDecodeError)."""
    vid = _write_video(tmp_path / "small.avi", 3, size=(8, 8))
    one_line_error(capsys, main(["predict", str(vid), "--out", str(tmp_path / "a"), "--no-progress"]),
                   "smaller than the minimum")
    seq = tmp_path / "seq"
    seq.mkdir()
    for i in range(3):
        _img(seq / f"{i:03d}.png", np.random.default_rng(i).integers(0, 255, (8, 8, 3), np.uint8))
    one_line_error(capsys, main(["predict", "--sequence", str(seq), "--out", str(tmp_path / "b"),
                                 "--no-progress"]), "smaller than the minimum")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    lst = tmp_path / "list.txt"
    lst.write_bytes(bytes(range(128, 256)))
    one_line_error(capsys, main(["prior", str(lst), "--method", "ulap", "--out", str(tmp_path / "c")]),
                   "not a text list")


def test_every_option_has_help_and_prior_help_is_true():
    sub = build_parser()._subparsers._group_actions[0].choices
    missing = [f"{cmd} {a.option_strings[0]}" for cmd, p in sub.items() for a in p._actions
               if a.option_strings and a.help is None]
    assert missing == []
    assert "--list" not in sub["prior"].format_help()


# --------------------------------------------------------------- 9. noise around the one line
def test_depth_scale_zero_one_line_without_warnings(tmp_path, capsys, recwarn):
    one_line_error(capsys, main(["inspect", str(IMAGE), "--depth", str(UW / "depth" / "0000.tif"),
                                 "--depth-scale", "0", "--out", str(tmp_path / "f.png")]), "--depth-scale")
    with pytest.raises(InputError, match="depth_scale"):
        read_depth(UW / "depth" / "0000.tif", scale=0)
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]


@pytest.mark.parametrize("cmd", ["prior", "predict"])
def test_mid_folder_error_starts_its_own_line_and_leaves_no_folder(tmp_path, capsys, cmd):
    src = tmp_path / "in"
    src.mkdir()
    _img(src / "a.png", cv2.imread(str(IMAGE)))
    _img(src / "b.png", np.zeros((40, 40, 3), np.uint8))  # constant: refused mid-folder
    out = tmp_path / "o" / "deeper"
    assert main([cmd, str(src), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.split("\n")[-2].startswith(f"uwdepth {cmd}: error: "), repr(err[-300:])
    assert not (tmp_path / "o" / "deeper" / "b_depth.npy").exists()


def test_failed_video_leaves_no_folder(tmp_path, capsys):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"not a video" * 50)
    out = tmp_path / "o"
    one_line_error(capsys, main(["predict", str(bad), "--out", str(out), "--no-progress"]), "broken.mp4")
    assert not out.exists()


def test_unwritable_path_error_names_the_target_not_the_temp_file(tmp_path, monkeypatch):
    def denied(prefix="", suffix="", dir=None):
        raise PermissionError(13, "Permission denied", os.path.join(dir, f"{prefix}abc{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(InputError) as exc:
        atomic_write_set([(tmp_path / "x.npy", npy_writer(np.zeros(2)))])
    assert str(exc.value) == f"{tmp_path / 'x.npy'}: cannot write (Permission denied)"


def test_inspect_reads_dataset_depth_scale(tmp_path, capsys):
    root = tmp_path / "ds"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    shutil.copy(IMAGE, root / "rgb" / "0000.png")
    depth_m = read_depth(UW / "depth" / "0000.tif")
    _img(root / "depth" / "0000.png", np.round(depth_m * 1000).astype(np.uint16))
    (root / "dataset.json").write_text(json.dumps({"depth_scale": 1000}))
    assert main(["inspect", str(root / "rgb" / "0000.png"), "--depth", str(root / "depth" / "0000.png"),
                 "--methods", "ulad", "--out", str(tmp_path / "f.png")]) == 0, capsys.readouterr().err


# ------------------------------------------------------------------------------- 10. outputs
def test_relative_colour_range_fits_the_model_output(tmp_path):
    out = tmp_path / "o"
    assert main(["predict", str(IMAGE), "--out", str(out), "--no-progress"]) == 0
    d = np.load(out / "0000_depth.npy")
    lo, hi = json.loads((out / "0000_depth.json").read_text())["png_range"]
    assert (lo, hi) == outputs.RELATIVE_RANGE
    p5, p95 = np.percentile(d, [5, 95])
    # the map's 5-95 % span fills more of the colour range than of [0, 1] (0.24 of it for the fused
    # model with coordinate inputs on this image, 0.205 of [0, 1]; 0.29 for the issue-11 model, 0.35
    # for the first one)
    assert lo <= p5 and p95 <= hi and (p95 - p5) > 0.22 * (hi - lo)


def test_prior_all_does_not_write_ais_twice(tmp_path):
    from uwdepth.cli.prior import parse_methods

    assert "ais" not in parse_methods("all") and "ulad" in parse_methods("all")
    rgb = uwprior.read_rgb(IMAGE)
    # why: ais's depth is ULAD's AD map itself
    np.testing.assert_array_equal(uwprior.estimate(rgb, "ais").depth, uwprior.estimate(rgb, "ulad").depth)


def test_license_is_an_spdx_string():
    tomllib = pytest.importorskip("tomllib")
    meta = tomllib.loads((SAMPLES.parent / "pyproject.toml").read_text())["project"]
    assert meta["license"] == "MIT"


@pytest.mark.parametrize("cmd", ["predict", "prior", "restore", "evaluate"])
def test_unwritable_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch, cmd):
    """An --out this user cannot write (or create) is one line before the work, not per image
    after it (root writes anywhere, so the permission answer is simulated)."""
    real = os.access
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode, **k: False if Path(p) == ro else real(p, mode, **k))
    for out in (ro, ro / "new" / "deeper"):
        argv = ([cmd, "--data", str(UW), "--methods", "row", "--align", "lstsq"] if cmd == "evaluate" else
                [cmd, str(IMAGE)] + (["--method", "ulap"] if cmd == "prior" else []))
        line = one_line_error(capsys, main([*argv, "--out", str(out)]), "not writable")
        assert str(out) in line
    assert list(ro.iterdir()) == []


def test_more_former_raw_errors_are_one_line(tmp_path, capsys, monkeypatch):
    """inspect --out naming a folder, restore on an image below the minimum size and on a corrupt
    video (which left an empty output folder), simulate into a folder it cannot create in (raw
    OS text naming its temporary folder)."""
    (tmp_path / "fig.png").mkdir()
    one_line_error(capsys, main(["inspect", str(IMAGE), "--out", str(tmp_path / "fig.png"), "--overwrite"]),
                   "is a folder")
    small = _img(tmp_path / "small.png", np.random.default_rng(0).integers(0, 255, (5, 5, 3), np.uint8))
    assert main(["restore", str(small), "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert "smaller than the minimum" in capsys.readouterr().err
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(np.random.default_rng(1).integers(0, 255, 4096, np.uint8).tobytes())
    one_line_error(capsys, main(["restore", str(bad), "--out", str(tmp_path / "v"), "--no-progress"]))
    assert not (tmp_path / "v").exists()
    import uwprior.synth.dataset as sd

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(sd.tempfile, "mkdtemp", denied)
    line = one_line_error(capsys, main(["simulate", "--procedural", "1", "--size", "32x32",
                                        "--out", str(tmp_path / "s")]), "cannot write")
    assert ".tmp-" not in line and str(tmp_path / "s") in line


@pytest.mark.parametrize("recursive", [True, False])
def test_output_folder_inside_the_inputs_is_not_read_back(tmp_path, capsys, recursive):
    """prior IN --out IN/out: a rerun does not take the first run's PNGs for new inputs (with
    --recursive they nested one level deeper on every rerun); --out IN itself is refused."""
    src = tmp_path / "in"
    (src / "sub").mkdir(parents=True)
    rgb = cv2.imread(str(IMAGE))
    _img(src / "top.png", rgb)
    _img(src / "sub" / "deep.png", rgb)
    flags = ["--recursive"] if recursive else []
    one_line_error(capsys, main(["prior", str(src), "--method", "ulap", "--out", str(src), *flags]),
                   "also the output folder")
    argv = ["prior", str(src), "--method", "ulap", "--out", str(src / "out"), *flags]
    assert main(argv) == 0
    first = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert main([*argv, "--skip-existing"]) == 0
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file()) == first
    assert not (src / "out" / "out").exists() and not list(src.rglob("*_ulap_ulap*"))
    capsys.readouterr()


def test_cpu_description_names_the_vector_extension_and_cores():
    """Benchmarks print the CPU (its model, clock, widest vector extension, cores): the same
    commands ran 3-5x slower on an AVX2 host than on the one the README's numbers came from."""
    import os

    from uwdepth.cli._runtime import cpu_description

    text = cpu_description()
    assert isinstance(text, str) and text
    if os.path.exists("/proc/cpuinfo"):
        assert f"{os.cpu_count()} cores" in text
        assert any(v in text for v in ("avx512f", "avx2", "avx", "sse4_2", "no AVX"))
