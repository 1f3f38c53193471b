"""Archive jobs (:mod:`uwdepth.cli.batch`): frames per second of ``prior`` and ``predict`` in
process, on a local pool of 2 processes and on a Dask ``LocalCluster`` of 1 and 2 workers, and the
overhead per frame of the manifest and the scheduling.

Run by hand (prints a table; nothing is asserted)::

    python bench/bench_archive.py                       # N = 16 frames of 304x484, 1 torch thread each
    python bench/bench_archive.py --frames 40 --skip-predict

Every run has its own output folder. Each job is run on N and on 2N frames: "wall 2N" counts the
whole ``run_job`` call (planning, starting the pool's processes, loading the network in each
worker; a warm-up run on 2 frames before it has done this process's imports); "steady fps" is N / (wall 2N - wall N), the rate once started, and "start s" what is
left of wall N. A Dask cluster is started before the clock and reported on its own line, as an
existing cluster would be. The overhead is measured with a
job that does nothing (no image read, no output): its seconds per frame are what the manifest,
the per-frame function's bookkeeping and the scheduler cost a frame, to compare with the
per-frame work of ``predict`` (its steady s/frame in process). Pool and Dask tasks carry up to
``batch.CHUNK`` frames each.
"""

from __future__ import annotations

import argparse
import os
import shutil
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
    t0 = time.perf_counter()
    s = batch.run_job(job, frames, progress=False, **kw)
    wall = time.perf_counter() - t0
    assert s.done == len(frames) and not s.failed, s
    return wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=16, help="N, frames per measurement (default 16)")
    ap.add_argument("--null-frames", type=int, default=400, help="frames of the do-nothing job (default 400)")
    ap.add_argument("--skip-predict", action="store_true", help="priors only")
    args = ap.parse_args(argv)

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
              f"cores: {os.cpu_count()}, load average {os.getloadavg()[0]:.1f}")
        print(f"{'job':<12}{'where':<12}{'wall 2N s':>10}{'fps 2N':>8}{'steady fps':>11}"
              f"{'s/frame':>9}{'start s':>9}")
        per_frame = {}
        for jname, make in jobs.items():
            for wname, kw in where.items():
                _time(make(str(tmp / f"{jname}-{wname}-warm")), frames[:2], **kw)  # imports, Numba cache
                w1 = _time(make(str(tmp / f"{jname}-{wname}-n")), frames, **kw)
                w2 = _time(make(str(tmp / f"{jname}-{wname}-2n")), frames2, **kw)
                steady = (w2 - w1) / len(frames)
                per_frame[(jname, wname)] = steady
                cols = (f"{1 / steady:11.2f}{steady:9.3f}{w1 - len(frames) * steady:9.2f}" if steady > 0
                        else f"{'n/a':>11}{'n/a':>9}{'n/a':>9}")  # start-up noise larger than N frames
                print(f"{jname:<12}{wname:<12}{w2:10.2f}{len(frames2) / w2:8.2f}{cols}")
        print(f"\noverhead per frame (do-nothing job, {args.null_frames} frames, manifest written):")
        for wname, kw in where.items():
            wall = _time(NullJob(str(tmp / f"null-{wname}")), null_frames, **kw)
            over = wall / len(null_frames)
            work = per_frame.get(("predict", "in process"), 0)
            share = f"; {100 * over / work:.2f} % of predict's s/frame in process" if work > 0 else ""
            print(f"  {wname:<12}{1e3 * over:8.3f} ms{share}")
        for c in clusters.values():
            c.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
