"""Archive jobs (issue 16, :mod:`uwdepth.cli.batch`): the per-frame function mapped in process, by
the local pool and by Dask on a 2-worker ``LocalCluster`` bound to 127.0.0.1, the manifest,
resuming with ``--skip-existing``, failures, inputs from folder trees and list files.

Frames are 40x48 crops of the sample images so that every test takes seconds."""

import json
import os

import cv2
import pytest

from uwdepth.cli import batch
from uwdepth.cli.main import main
from uwprior.errors import InputError

from batch_jobs import CountingPriorJob, DyingPriorJob, TimingPriorJob
from conftest import SAMPLES

distributed = pytest.importorskip("distributed")  # `make install` installs uwdepth[cluster]

RGB = SAMPLES / "underwater" / "rgb"


def _frames(folder, n, *, offset=0):
    folder.mkdir(parents=True, exist_ok=True)
    src = cv2.imread(str(RGB / "0000.png"))
    for i in range(n):
        y, x = 10 * (i + offset), 20 * (i + offset)
        assert cv2.imwrite(str(folder / f"f{i + offset:02d}.png"), src[y:y + 40, x:x + 48])
    return folder


def _files(out):
    """Every output under ``out`` but the manifest: relative path -> bytes."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and p.name != batch.MANIFEST}


def _mtimes(out):
    return {p.relative_to(out).as_posix(): p.stat().st_mtime_ns for p in out.rglob("*")
            if p.is_file() and p.name != batch.MANIFEST}


@pytest.fixture(scope="module")
def cluster():
    """A 2-worker LocalCluster on 127.0.0.1; ``--scheduler`` connects to it by its tcp address.
    A worker that dies fails its frame at once (no retries), so the kill test stays short."""
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        lc = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None)
    yield lc.scheduler_address
    lc.close()


# ---------------------------------------------------------------------------- inputs
def test_collect_inputs_mirrors_trees_and_reads_lists(tmp_path):
    _frames(tmp_path / "arc" / "d1", 2)
    _frames(tmp_path / "arc" / "d2" / "cam", 1)
    _frames(tmp_path / "arc" / ".hidden", 1)
    found = batch.collect_inputs([tmp_path / "arc"], recursive=True)
    assert [name for _, name in found] == ["d1/f00", "d1/f01", "d2/cam/f00"]
    lst = tmp_path / "arc" / "frames.txt"
    lst.write_text("# a list\nd1/f01.png\n\nd2/cam/f00.png\n" + str(tmp_path / "arc" / "d1" / "f00.png") + "\n")
    assert [name for _, name in batch.collect_inputs([lst])] == ["d1/f01", "d2/cam/f00", "d1/f00"]
    with pytest.raises(InputError, match="share the output name 'f00'"):
        batch.collect_inputs([tmp_path / "arc" / "d1", tmp_path / "arc" / "d2" / "cam"])
    with pytest.raises(InputError, match="would collide \\(name their common parent folder with --recursive"):
        batch.collect_inputs([tmp_path / "arc" / "d1", tmp_path / "arc" / "d2" / "cam"])
    (tmp_path / "arc" / "d1" / "f00.jpg").write_bytes((tmp_path / "arc" / "d1" / "f00.png").read_bytes())
    with pytest.raises(InputError, match=r"share the output name 'f00'.*\(rename one\)$"):  # one folder:
        batch.collect_inputs([tmp_path / "arc" / "d1"])  # --recursive would not help
    lst.write_text("d1/f01.png\nd1/nope.png\n")
    with pytest.raises(InputError, match="line 2: d1/nope.png: no such file"):
        batch.collect_inputs([lst])


@pytest.mark.parametrize("text", ["foo", "local:0", "tcp://nohost", "http://h:1"])
def test_bad_scheduler_address_refused(tmp_path, capsys, text):
    assert main(["prior", str(RGB / "0000.png"), "--out", str(tmp_path / "o"), "--scheduler", text]) == 2
    assert "--scheduler" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_workers_with_scheduler_and_missing_dask_refused(tmp_path, capsys, monkeypatch):
    src = _frames(tmp_path / "in", 2)
    argv = ["prior", str(src), "--out", str(tmp_path / "o")]
    assert main(argv + ["--workers", "2", "--scheduler", "local:2"]) == 2
    assert "--workers is for the local pool" in capsys.readouterr().err
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)
    assert main(argv + ["--scheduler", "local:2"]) == 2
    assert "pip install 'uwdepth[cluster]'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------- manifest and resuming
def test_manifest_records_and_resume_exactly(tmp_path, capsys):
    src = _frames(tmp_path / "in", 3)
    out = tmp_path / "o"
    assert main(["prior", str(src), "--method", "ulad", "--out", str(out)]) == 0
    recs = [json.loads(line) for line in (out / batch.MANIFEST).read_text().splitlines()]
    assert [r["input"] for r in recs] == [str(src / f"f0{i}.png") for i in range(3)]
    r = recs[0]
    assert r["status"] == "done" and r["error"] is None and r["outputs"] == ["f00_ulad.npy", "f00_ulad.png", "f00_ulad.json"]
    assert r["size"] == (src / "f00.png").stat().st_size and r["mtime"] == (src / "f00.png").stat().st_mtime
    before = _mtimes(out)
    capsys.readouterr()
    assert main(["prior", str(src), "--method", "ulad", "--out", str(out), "--skip-existing"]) == 0
    said = capsys.readouterr().out
    assert "for 0 image(s) x 1 method(s)" in said and "3 image(s) skipped" in said and _mtimes(out) == before
    # an input replaced after its outputs were written is done again, the others are not
    _frames(tmp_path / "other", 1, offset=4)
    os.replace(tmp_path / "other" / "f04.png", src / "f01.png")
    assert main(["prior", str(src), "--method", "ulad", "--out", str(out), "--skip-existing"]) == 0
    cap = capsys.readouterr()
    assert "f01.png: changed since its outputs were written" in cap.err and "for 1 image(s)" in cap.out
    after = _mtimes(out)
    assert after["f00_ulad.npy"] == before["f00_ulad.npy"] and after["f01_ulad.npy"] != before["f01_ulad.npy"]
    assert batch.read_manifest(out)[str(src / "f01.png")]["size"] == (src / "f01.png").stat().st_size


def test_state_is_loaded_once_per_worker(tmp_path, cluster):
    src = _frames(tmp_path / "in", 6)
    for where, kw in [("pool", {"workers": 2}), ("dask", {"scheduler": cluster})]:
        log, out = tmp_path / f"{where}.log", tmp_path / where
        job = CountingPriorJob(str(out), ("mip",), log=str(log))
        frames = [batch.Frame(str(p), p.stem) for p in sorted(src.iterdir())]
        s = batch.run_job(job, frames, progress=False, **kw)
        assert s.done == 6 and not s.failed
        pids = log.read_text().split()
        assert len(pids) == len(set(pids)) <= 2, where  # one load per worker process, not per frame
        workers = {r["worker"] for r in batch.read_manifest(out).values()}
        assert {w.split(":")[1] for w in workers} <= set(pids)


def test_in_flight_shares_threads_among_at_most_four_frames(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    assert [batch.in_flight(t) for t in (1, 2, 3, 4, 8)] == [(1, 1), (2, 1), (3, 1), (4, 1), (4, 2)]
    assert batch.in_flight(0) == (4, 4)  # one per core


def test_threads_in_process_write_the_same_files_in_order(tmp_path):
    """``run_job(threads=3)``: frames overlap in threads, the first one alone (lazy set-up), the
    manifest keeps the input order, and the files equal the one-thread run's bit for bit."""
    src = _frames(tmp_path / "in", 7)
    frames = [batch.Frame(str(p), p.stem) for p in sorted(src.iterdir())]
    files = {}
    for n in (1, 3):
        out, log = tmp_path / f"t{n}", tmp_path / f"t{n}.log"
        s = batch.run_job(TimingPriorJob(str(out), ("mip",), log=str(log)), frames, progress=False, threads=n)
        assert s.done == 7 and not s.failed
        files[n] = _files(out)
        rows = [ln.split() for ln in log.read_text().splitlines()]
        spans = {name: (float(a), float(b)) for name, _, a, b in rows}
        threads = {t for _, t, _, _ in rows}
        if n == 3:
            assert len(threads) > 1
            assert all(spans["f00"][1] <= a for k, (a, _) in spans.items() if k != "f00")
            assert any(a < spans[k2][1] and spans[k2][0] < b for k, (a, b) in spans.items()
                       for k2 in spans if k2 != k)  # two frames did overlap
        else:
            assert len(threads) == 1
        lines = (out / batch.MANIFEST).read_text().splitlines()
        assert [json.loads(ln)["input"] for ln in lines] == [f.path for f in frames]
    assert files[1] == files[3] and len(files[1]) == 21


# ------------------------------------------------------------------------ failures
@pytest.mark.parametrize("where", ["here", "pool", "dask"])
def test_corrupt_frame_in_the_middle_is_reported_and_the_others_written(tmp_path, capsys, cluster, where):
    src = _frames(tmp_path / "in", 4)
    (src / "f01.png").write_bytes(b"\x89PNG\r\n\x1a\ntruncated")
    out = tmp_path / "o"
    opts = {"here": [], "pool": ["--workers", "2"], "dask": ["--scheduler", cluster]}[where]
    assert main(["prior", str(src), "--method", "mip", "--out", str(out)] + opts) == 2
    cap = capsys.readouterr()
    errors = [ln for ln in cap.err.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and "f01.png" in errors[0] and "Traceback" not in cap.err
    assert cap.err.rstrip().endswith(errors[0].split("\r")[-1])  # listed at the end, on its own line
    assert "3 done, 0 skipped (outputs exist), 1 failed" in cap.out
    assert sorted(_files(out)) == [f"f0{i}_mip.{e}" for i in (0, 2, 3) for e in ("json", "npy", "png")]
    rec = batch.read_manifest(out)[str(src / "f01.png")]
    assert rec["status"] == "failed" and "f01.png" in rec["error"]


def test_fail_fast_stops_at_the_first_failure(tmp_path, capsys):
    src = _frames(tmp_path / "in", 4)
    (src / "f01.png").write_bytes(b"not an image")
    out = tmp_path / "o"
    assert main(["prior", str(src), "--method", "mip", "--out", str(out), "--fail-fast"]) == 2
    assert "1 done, 0 skipped (outputs exist), 1 failed, 2 not started (--fail-fast)" in capsys.readouterr().out
    assert sorted(_files(out)) == ["f00_mip.json", "f00_mip.npy", "f00_mip.png"]


def _written_and_recorded(out, ext="mip"):
    """``(written, recorded)``: the frames whose outputs are on disk (each a whole set, no
    temporary file beside them), and those whose last manifest record is ``done``."""
    files = _files(out)
    written = {name.rsplit("_", 1)[0] for name in files}
    assert sorted(files) == sorted(f"{s}_{ext}.{e}" for s in written for e in ("json", "npy", "png"))
    recorded = {os.path.basename(k)[:-len(".png")] for k, r in batch.read_manifest(out).items()
                if r["status"] == "done"}
    return written, recorded


@pytest.mark.parametrize("where", ["pool", "dask"])
def test_fail_fast_records_every_frame_written_while_stopping(tmp_path, capsys, cluster, where):
    """``--fail-fast`` with 2 workers, the first frame bad: the frames the workers had in hand
    (the rest of its task, the other worker's) finish as the run stops; each one written has its
    ``done`` record (they had none), and the exit status and the one error line are as before."""
    src = _frames(tmp_path / "in", 20)
    (src / "f00.png").write_bytes(b"not an image")
    out = tmp_path / "o"
    opts = ["--workers", "2"] if where == "pool" else ["--scheduler", cluster]
    assert main(["prior", str(src), "--method", "mip", "--out", str(out), "--fail-fast"] + opts) == 2
    cap = capsys.readouterr()
    errors = [ln for ln in cap.err.splitlines() if ": error: " in ln]
    assert len(errors) == 1 and "f00.png" in errors[0] and "Traceback" not in cap.err
    written, recorded = _written_and_recorded(out)
    assert written and recorded == written, (sorted(written), sorted(recorded))
    assert batch.read_manifest(out)[str(src / "f00.png")]["status"] == "failed"
    left = 19 - len(written)  # none where the bad frame's task came back last
    assert (f"{len(written)} done, 0 skipped (outputs exist), 1 failed"
            + (f", {left} not started (--fail-fast)" if left else "")) in cap.out


def test_fail_fast_with_threads_records_the_frames_in_flight(tmp_path):
    """``run_job(threads=3, fail_fast=True)``: the frames running in the other threads when one
    fails end their set and are recorded."""
    src = _frames(tmp_path / "in", 12)
    (src / "f01.png").write_bytes(b"not an image")
    out = tmp_path / "o"
    frames = [batch.Frame(str(p), p.stem) for p in sorted(src.iterdir())]
    job = TimingPriorJob(str(out), ("mip",), log=str(tmp_path / "t.log"))
    s = batch.run_job(job, frames, progress=False, threads=3, fail_fast=True)
    assert s.stopped == "--fail-fast" and [r["input"] for r in s.failed] == [str(src / "f01.png")]
    written, recorded = _written_and_recorded(out)
    assert len(written) > 1 and recorded == written, (sorted(written), sorted(recorded))
    assert s.done == len(written)


def test_all_frames_failing_leave_no_folder(tmp_path, capsys):
    src = _frames(tmp_path / "in", 2)
    for p in src.iterdir():
        p.write_bytes(b"junk")
    assert main(["prior", str(src), "--method", "mip", "--out", str(tmp_path / "o")]) == 2
    assert len([ln for ln in capsys.readouterr().err.splitlines() if ": error: " in ln]) == 2
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------- the same on every scheduler
def test_dask_writes_the_same_files_bit_for_bit(tmp_path, capsys, cluster):
    arc = tmp_path / "arc"
    _frames(arc / "d1", 2)
    _frames(arc / "d2", 2, offset=2)
    prior = ["prior", str(arc), "--recursive", "--method", "ulad,mip"]
    assert main(prior + ["--out", str(tmp_path / "pool"), "--workers", "2"]) == 0
    assert main(prior + ["--out", str(tmp_path / "dask"), "--scheduler", cluster]) == 0
    a, b = _files(tmp_path / "pool"), _files(tmp_path / "dask")
    assert len(a) == 24 and "d2/f03_ulad.npy" in a and a == b
    # predict on the sample frames themselves: on 40x48 inputs the network's CPU output varies by
    # 1 ulp from call to call even in one process (so no scheduler could match it bit for bit)
    real = tmp_path / "real"
    real.mkdir()
    for s in ("0000", "0002"):
        (real / f"{s}.png").write_bytes((RGB / f"{s}.png").read_bytes())
    (real / "frames.txt").write_text("0000.png\n0002.png\n")
    predict = ["predict", str(real / "frames.txt"), "--threads", "1", "--no-progress"]
    assert main(predict + ["--out", str(tmp_path / "p_here")]) == 0
    assert main(predict + ["--out", str(tmp_path / "p_dask"), "--scheduler", cluster]) == 0
    a, b = _files(tmp_path / "p_here"), _files(tmp_path / "p_dask")
    assert sorted(a) == [f"{s}_depth.{e}" for s in ("0000", "0002") for e in ("json", "npy", "png")] and a == b


def test_local_cluster_scheduler(tmp_path, capsys):
    src = _frames(tmp_path / "in", 3)
    assert main(["prior", str(src), "--method", "mip", "--out", str(tmp_path / "o"), "--scheduler", "local:2"]) == 0
    assert "for 3 image(s)" in capsys.readouterr().out and len(_files(tmp_path / "o")) == 9


# ------------------------------------------------- a worker killed mid-job, then resumed
@pytest.mark.parametrize("where", ["pool", "dask"])
def test_worker_killed_mid_job_then_skip_existing_finishes_and_redoes_nothing(tmp_path, capsys, cluster, where):
    src = _frames(tmp_path / "in", 8)
    out = tmp_path / "o"
    frames = [batch.Frame(str(p), p.stem) for p in sorted(src.iterdir())]
    job = DyingPriorJob(str(out), ("mip",), die_on="f03")
    kw = {"workers": 2} if where == "pool" else {"scheduler": cluster}
    first = batch.run_job(job, frames, progress=False, **kw)
    failed = {r["input"] for r in first.failed}
    assert str(src / "f03.png") in failed and first.done + len(failed) == 8
    if where == "pool":  # the frames the dead pool had been given are retried once: f03 alone fails
        assert failed == {str(src / "f03.png")}, failed
    assert all("died" in r["error"] for r in first.failed), first.failed
    kept = _mtimes(out)
    assert len(kept) == 3 * first.done  # every frame written whole or not at all
    assert not [p for p in out.iterdir() if ".tmp" in p.name]
    capsys.readouterr()
    argv = ["prior", str(src), "--method", "mip", "--out", str(out), "--skip-existing"]
    assert main(argv + (["--workers", "2"] if where == "pool" else ["--scheduler", cluster])) == 0
    said = capsys.readouterr().out
    assert f"for {len(failed)} image(s) x 1 method(s)" in said and f"{first.done} image(s) skipped" in said
    now = _mtimes(out)
    assert len(now) == 24 and all(now[k] == v for k, v in kept.items())  # nothing redone
    assert all(r["status"] == "done" for r in batch.read_manifest(out).values())
