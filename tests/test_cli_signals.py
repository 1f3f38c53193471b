"""Issue 14 regressions that need a real process: Ctrl-C (SIGINT) during ``predict VIDEO``, during
folder runs (threads, and the ``--workers`` pool), and native stderr (FFmpeg's log) around the
one-line error for a file that is not a video."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import SAMPLES

# the child restores Python's SIGINT handler: a shell that runs the tests in the background may
# have set SIGINT to "ignore", which a child process inherits
CHILD = ("import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "from uwdepth.cli.main import main; sys.exit(main(sys.argv[1:]))")


def _cli(*args, **popen):
    # without the defaults an in-process test's main() put into this process's environment
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OPENCV_FFMPEG_LOGLEVEL")}
    return subprocess.Popen([sys.executable, "-c", CHILD, *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **popen)


def _folder(path, n):
    path.mkdir()
    rgb = cv2.imread(str(SAMPLES / "underwater" / "rgb" / "0000.png"))
    for i in range(n):
        cv2.imwrite(str(path / f"f{i:03d}.png"), np.roll(rgb, 3 * i, axis=1))
    return path


def _manifest_done(out):
    """The names of the images whose last manifest record is ``done``."""
    last = {}
    path = out / "manifest.jsonl"
    for line in path.read_text().splitlines() if path.exists() else []:
        rec = json.loads(line)
        last[rec["input"]] = rec["status"]
    return {Path(k).stem for k, v in last.items() if v == "done"}


def test_sigint_during_predict_video_keeps_a_partial_file(tmp_path):
    vid = tmp_path / "clip.avi"
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (64, 48))
    rgb = cv2.resize(cv2.imread(str(SAMPLES / "underwater" / "rgb" / "0000.png")), (64, 48))
    for i in range(400):
        vw.write(np.roll(rgb, i, axis=1))
    vw.release()
    out = tmp_path / "o"
    proc = _cli("predict", vid, "--out", out, "--no-progress", "--threads", "1")
    tmp = out / ".clip_depth.tmp.mp4"
    t0 = time.time()
    while not (tmp.exists() and tmp.stat().st_size > 0) and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "(partial)" in err and err.strip().endswith("interrupted")
    assert not (out / "clip_depth.mp4").exists()
    assert (out / "clip_depth.partial.mp4").is_file() and not tmp.exists()


def test_sigint_during_threaded_folder_predict_leaves_whole_sets(tmp_path):
    """Ctrl-C while two frames run at once (``--threads 2``): exit 130, one line, and every image
    has all of its outputs or none of them; no temporary files are left; every image written has
    its manifest record (the frames that finished as the threads stopped had none)."""
    src = _folder(tmp_path / "in", 200)
    out = tmp_path / "o"
    proc = _cli("predict", src, "--out", out, "--no-progress", "--threads", "2")
    t0 = time.time()
    while len(list(out.glob("*_depth.json"))) < 3 and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().endswith("interrupted")
    done = {p.name[:-len("_depth.json")] for p in out.glob("*_depth.json")}
    assert 3 <= len(done) < 200
    assert {p.name for p in out.iterdir() if p.name != "manifest.jsonl"} == {
        f"{s}_depth.{e}" for s in done for e in ("npy", "png", "json")}
    assert _manifest_done(out) == done


@pytest.mark.parametrize("to", ["command", "group"])
def test_sigint_during_pool_run_records_every_finished_image(tmp_path, to):
    """Ctrl-C during ``prior --workers 2``, sent to the command alone or, as a terminal does, to its
    whole process group (the workers too): exit 130, no traceback, every image has all of its
    outputs or none, and every image written has its ``done`` record in the manifest (the frames
    that finished as the pool stopped had none)."""
    src = _folder(tmp_path / "in", 100)
    out = tmp_path / "o"
    proc = _cli("prior", src, "--out", out, "--method", "ulad", "--workers", "2", start_new_session=True)
    t0 = time.time()
    while len(list(out.glob("*_ulad.json"))) < 3 and proc.poll() is None and time.time() - t0 < 120:
        time.sleep(0.02)
    if to == "group":
        os.killpg(proc.pid, signal.SIGINT)
    else:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and err.strip().endswith("interrupted"), err
    done = {p.name[:-len("_ulad.json")] for p in out.glob("*_ulad.json")}
    assert 3 <= len(done) < 100
    assert {p.name for p in out.iterdir() if p.name != "manifest.jsonl"} == {
        f"{s}_ulad.{e}" for s in done for e in ("npy", "png", "json")}
    assert _manifest_done(out) == done
    assert f"interrupted after {len(done)} of 100 image(s)" in err


def test_not_a_video_gives_one_line_without_ffmpeg_noise(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"not a video" * 50)
    proc = _cli("predict", bad, "--out", tmp_path / "o", "--no-progress")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.strip().splitlines() == [f"uwdepth predict: error: {bad}: cannot open video "
                                        "(corrupt, not a video, or unsupported codec)"], err
