"""Run folders: one writer at a time (a lock with the writer's process id), and ``--overwrite``
clears an earlier run's checkpoints before a new run starts."""

import os
import subprocess
import sys

import pytest

from uwdepth.cli.main import main
from uwdepth.refine.runs import LOCK, RunFolder, claim, clear_run_files, lock_holder
from uwprior.errors import InputError

from refine_fixtures import write_tiny_dataset

TINY = ["--input-size", "48x64", "--batch", "2", "--threads", "1", "--no-progress", "--warmup", "2"]


def test_a_live_writer_is_refused_and_a_dead_ones_lock_is_taken_over(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (run / LOCK).write_text(str(live.pid))
        assert lock_holder(run) == live.pid
        with pytest.raises(InputError, match=f"process {live.pid}"):
            claim(run)
        with pytest.raises(InputError, match="another run"):
            RunFolder(run, overwrite=True)
    finally:
        live.kill()
        live.wait()
    assert lock_holder(run) is None          # its process is gone: a stale lock
    claim(run)
    assert (run / LOCK).read_text() == str(os.getpid())
    RunFolder(run)                            # the lock alone does not make the folder "not empty"


def test_clear_run_files_removes_only_what_runs_write(tmp_path):
    for n in ("last.pt", "model.pt", "epoch_005.pt", "ema_0.9.pt", "epoch_005_ema_0.9.pt", "log.jsonl",
              "options.json", "notes.txt"):
        (tmp_path / n).write_text("x")
    assert sorted(clear_run_files(tmp_path)) == sorted(["last.pt", "model.pt", "epoch_005.pt", "ema_0.9.pt",
                                                        "epoch_005_ema_0.9.pt", "log.jsonl", "options.json"])
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_train_overwrite_leaves_no_file_of_the_earlier_run(tmp_path):
    data = write_tiny_dataset(tmp_path / "data", 4)
    out = tmp_path / "r"
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "2", "--keep-every", "1",
                 *TINY]) == 0
    assert (out / "epoch_002.pt").is_file()
    assert main(["train", "--data", str(data), "--out", str(out), "--epochs", "1", "--overwrite", *TINY]) == 0
    assert (out / "epoch_001.pt").exists() is False and not (out / "epoch_002.pt").exists()
    assert len((out / "log.jsonl").read_text().splitlines()) == 1
