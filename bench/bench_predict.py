"""End-to-end speed of ``uwdepth predict`` per 480x640 frame (prints numbers; no assertions).

    python bench/bench_predict.py [--threads 2] [--repeats 5] [-- EXTRA PREDICT ARGS]

Makes a folder of 21 frames (the images of ``data_samples/underwater/rgb`` resized to 480x640,
cycled) and a folder of 1, then times whole ``uwdepth predict`` processes over each (start-up,
model load, reading, resizes, prior maps, network, writing every output to a new folder), alternating the two,
``--repeats`` times. Per frame = (median 21-frame time - median 1-frame time) / 20, so process
start-up and model loading cancel out. The machine load average is printed before and after:
on a shared machine, compare only numbers taken at similar load.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "data_samples" / "underwater" / "rgb"


def make_frames(folder: Path, n: int, size=(480, 640)) -> None:
    """``n`` PNG frames of ``size`` (H, W) from the sample images, cycled."""
    import cv2

    srcs = sorted(SAMPLES.glob("*.png"))
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        img = cv2.imread(str(srcs[i % len(srcs)]), cv2.IMREAD_COLOR)
        img = cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
        cv2.imwrite(str(folder / f"f{i:03d}.png"), img)


def _child_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def time_predict(folder: Path, out: Path, threads: int, extra: list) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one fresh ``uwdepth predict`` process over ``folder``,
    writing to a new folder ``out`` (removed afterwards, outside the timing)."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    cmd = [sys.executable, "-m", "uwdepth.cli.main", "predict", str(folder), "--out", str(out),
           "--no-progress", "--threads", str(threads), *extra]
    c, t = _child_cpu(), time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt, dc = time.perf_counter() - t, _child_cpu() - c
    if r.returncode:
        sys.exit(f"predict failed ({r.returncode}): {r.stderr.strip()[-800:]}")
    shutil.rmtree(out)
    return dt, dc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--frames", type=int, default=21)
    ap.add_argument("extra", nargs="*", help="further `uwdepth predict` options (after --)")
    args = ap.parse_args()
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        make_frames(tmp / "many", args.frames)
        make_frames(tmp / "one", 1)
        time_predict(tmp / "one", tmp / "out1", args.threads, args.extra)  # warm caches (Numba, disk)
        one, many = [], []
        for _ in range(args.repeats):
            one.append(time_predict(tmp / "one", tmp / "out1", args.threads, args.extra))
            many.append(time_predict(tmp / "many", tmp / "outn", args.threads, args.extra))
    load1 = os.getloadavg()
    t_one, t_many = [w for w, _ in one], [w for w, _ in many]
    m_many, m_one = statistics.median(t_many), statistics.median(t_one)
    n = args.frames - 1
    per = 1000.0 * (m_many - m_one) / n
    pairs = sorted(1000.0 * (a - b) / n for a, b in zip(t_many, t_one))
    cpu = 1000.0 * (statistics.median(c for _, c in many) - statistics.median(c for _, c in one)) / n
    print(f"uwdepth predict, 480x640 frames, {args.threads} threads, {args.repeats} repeats"
          + (f", extra options: {' '.join(args.extra)}" if args.extra else ""))
    from uwdepth.cli._runtime import cpu_description

    print(f"CPU: {cpu_description()}")
    print(f"load average before {load0[0]:.2f} / {load0[1]:.2f}, after {load1[0]:.2f} / {load1[1]:.2f} "
          "(1 / 5 min)")
    print(f"1 frame:   median {m_one:.2f} s  (all: {', '.join(f'{t:.2f}' for t in t_one)})")
    print(f"{args.frames} frames: median {m_many:.2f} s  (all: {', '.join(f'{t:.2f}' for t in t_many)})")
    print(f"per frame: {per:.1f} ms wall  (median times; per repeat pair: "
          f"{', '.join(f'{p:.0f}' for p in pairs)} ms); CPU time (user + sys, all threads) "
          f"{cpu:.1f} ms per frame")


if __name__ == "__main__":
    main()
