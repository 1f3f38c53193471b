"""Archive jobs (:mod:`uwdepth.cli.batch`): frames per second of ``prior`` and ``predict`` in
process, on a local pool of 2 processes and on a Dask ``LocalCluster`` of 1 and 2 workers, and the
overhead per frame of the manifest and the scheduling.

Run by hand (prints a table; nothing is asserted)::

    python bench/bench_archive.py                       # N = 16 frames of 304x484, 1 torch thread each
    python bench/bench_archive.py --frames 40 --skip-predict --repeat 5

Every run has its own output folder (removed after it, outside the clock). Each job is run on N
and on 2N frames: "wall 2N" counts the whole ``run_job`` call (planning, starting the pool's
processes, loading the network in each worker; a warm-up run on 2 frames per job and scheduler,
not timed, has done this process's imports and compiled the Numba kernels first); "steady fps" is
N / (wall 2N - wall N), the rate once started, "s/frame" its inverse and "start s" what is left of
wall N. Every measurement is repeated ``--repeat`` times (default 3), the repeats interleaved over
the configurations so that a change in the machine's load hits them all alike; each column is the
median over the repeats of that quantity, with [min-max] after the wall time and the steady fps.
A Dask cluster is started before the clock and reported on its own line, as an existing cluster
would be. The overhead is measured with a job that does nothing (no image read, no output): its
seconds per frame (whole run / frames, median and [min-max] of the repeats) are what the
manifest, the per-frame function's bookkeeping and the scheduler cost a frame, to compare with
the per-frame work of ``predict`` (its median steady s/frame in process). Pool and Dask tasks
carry up to ``batch.CHUNK`` frames each. The machine's load average is printed before and after:
on a shared machine, compare only numbers taken at similar load.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from uwdepth.cli import batch  # noqa: E402

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "underwater" / "rgb"


@dataclass(frozen=True)
class NullJob(batch.FrameJob):
    """Does nothing per frame: what is left is the overhead of the machinery."""

    out: str
    command = "null"

    def outputs(self, frame) -> list[Path]:
        return []

    def write(self, state, frame, *, overwrite: bool) -> None:
        return None


def _frames(folder: Path, n: int, *, start: int = 0) -> list[batch.Frame]:
    srcs = sorted(SAMPLES.glob("*.png"))
    folder.mkdir(parents=True, exist_ok=True)
    frames = []
    for i in range(start, start + n):
        dst = folder / f"{i:05d}.png"
        shutil.copy(srcs[i % len(srcs)], dst)
        frames.append(batch.Frame(str(dst), dst.stem))
    return frames


def _time(job, frames, **kw) -> float:
    """Seconds of one ``run_job`` over ``frames``; its output folder is removed afterwards."""
    t0 = time.perf_counter()
    s = batch.run_job(job, frames, progress=False, **kw)
    wall = time.perf_counter() - t0
    assert s.done == len(frames) and not s.failed, s
    shutil.rmtree(job.out, ignore_errors=True)
    return wall


def _spread(values, fmt: str = ".2f") -> str:
    """``[min-max]`` of ``values``."""
    return f"[{min(values):{fmt}}-{max(values):{fmt}}]"


def _load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} / {a[1]:.2f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=16, help="N, frames per measurement (default 16)")
    ap.add_argument("--null-frames", type=int, default=400, help="frames of the do-nothing job (default 400)")
    ap.add_argument("--skip-predict", action="store_true", help="priors only")
    ap.add_argument("--repeat", "--repeats", dest="repeat", type=int, default=3,
                    help="measurements per configuration; the median is reported (default 3)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    load0 = _load()

    from distributed import LocalCluster

    from uwdepth.cli.predict import PredictJob
    from uwdepth.cli.prior import PriorJob

    tmp = Path(tempfile.mkdtemp(prefix="bench_archive_"))
    try:
        frames = _frames(tmp / "in", args.frames)
        frames2 = frames + _frames(tmp / "in", args.frames, start=args.frames)
        null_frames = _frames(tmp / "in_null", args.null_frames)
        t0 = time.perf_counter()
        clusters = {n: LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                    dashboard_address=None) for n in (1, 2)}
        print(f"LocalCluster start (1 and 2 workers): {time.perf_counter() - t0:.1f} s, not counted below")
        where = {"in process": {}, "pool 2": {"workers": 2},
                 "dask 1": {"scheduler": clusters[1].scheduler_address},
                 "dask 2": {"scheduler": clusters[2].scheduler_address}}
        jobs = {"prior ulad": lambda out: PriorJob(out, ("ulad",))}
        if not args.skip_predict:
            jobs["predict"] = lambda out: PredictJob(out, None, "spline", threads=1)
        print(f"{args.frames} frames of {SAMPLES.name}/ (304x484), 1 thread per worker; "
              f"cores: {os.cpu_count()}; median of {args.repeat} repeat(s), [min-max]")
        print(f"load average before {load0} (1 / 5 min)")
        configs = [(j, w) for j in jobs for w in where]
        for jname, wname in configs:  # imports, Numba compilation, worker caches: not timed
            _time(jobs[jname](str(tmp / f"{jname}-{wname}-warm")), frames[:2], **where[wname])
        walls = {c: ([], []) for c in configs}  # (wall N, wall 2N) of each repeat
        nulls = {w: [] for w in where}
        for r in range(args.repeat):
            for jname, wname in configs:
                kw, make = where[wname], jobs[jname]
                walls[(jname, wname)][0].append(_time(make(str(tmp / f"{jname}-{wname}-n{r}")), frames, **kw))
                walls[(jname, wname)][1].append(_time(make(str(tmp / f"{jname}-{wname}-2n{r}")), frames2, **kw))
            for wname, kw in where.items():
                nulls[wname].append(_time(NullJob(str(tmp / f"null-{wname}-{r}")), null_frames, **kw)
                                    / len(null_frames))
        print(f"{'job':<12}{'where':<12}{'wall 2N s':>18}{'fps 2N':>8}{'steady fps':>20}"
              f"{'s/frame':>9}{'start s':>9}")
        per_frame = {}
        n = len(frames)
        for jname, wname in configs:
            w1, w2 = walls[(jname, wname)]
            steadies = [(b - a) / n for a, b in zip(w1, w2)]  # s/frame once started, per repeat
            steady = statistics.median(steadies)
            per_frame[(jname, wname)] = steady
            m2 = statistics.median(w2)
            wall = f"{m2:8.2f} {_spread(w2):>9}"
            if steady > 0:
                fps = [1 / s for s in steadies if s > 0]
                start = statistics.median(a - n * s for a, s in zip(w1, steadies))
                cols = f"{1 / steady:8.2f} {_spread(fps):>11}{steady:9.3f}{start:9.2f}"
            else:  # start-up noise larger than N frames
                cols = f"{'n/a':>20}{'n/a':>9}{'n/a':>9}"
            print(f"{jname:<12}{wname:<12}{wall:>18}{len(frames2) / m2:8.2f}{cols}")
        print(f"\noverhead per frame (do-nothing job, {args.null_frames} frames, manifest written; "
              "median [min-max]):")
        work = per_frame.get(("predict", "in process"), 0)
        for wname, per in nulls.items():
            over = statistics.median(per)
            share = f"; {100 * over / work:.2f} % of predict's s/frame in process" if work > 0 else ""
            print(f"  {wname:<12}{1e3 * over:8.3f} ms {_spread([1e3 * x for x in per], '.3f')}{share}")
        for c in clusters.values():
            c.close()
        print(f"load average after {_load()} (1 / 5 min)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
