"""``uwdepth bench``: time every physics prior beside its plain NumPy/SciPy reference.

Prints milliseconds per frame (median of ``--repeat`` runs after one warm-up call), the speed-up
over :mod:`uwprior.reference`, the total over all methods, the cost of the guided-filter
refinement, and the first-call cost in a fresh Python process (Numba kernels loaded from the
on-disk cache; ``--compile`` also measures it with an empty cache, i.e. compilation).
``bench/bench_priors.py`` runs the same code.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ._args import positive_int

HELP = "time the physics priors (ms per frame, one thread) beside their NumPy/SciPy references"

#: the priors benchmarked by default, in table order
DEFAULT_METHODS = ("dcp", "udcp", "mip", "ulap", "ibla", "gdcp", "rmi", "ulad", "ais")
_SAMPLE = Path(__file__).resolve().parents[1] / "data_samples" / "underwater" / "rgb" / "0000.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--size", default="480x640", metavar="HxW",
                   help="frame size the image is resized to (default 480x640)")
    p.add_argument("--repeat", type=positive_int, default=7, metavar="N",
                   help="timed runs per method after one warm-up; the median is shown (default 7)")
    p.add_argument("--threads", type=positive_int, default=1, metavar="N",
                   help="Numba and OpenCV threads (default 1)")
    p.add_argument("--methods", default="all",
                   help=f"comma-separated methods (default all: {','.join(DEFAULT_METHODS)})")
    p.add_argument("--image", default=None,
                   help="RGB image to time on (default: the bundled sample "
                        "data_samples/underwater/rgb/0000.png, or a synthetic render)")
    p.add_argument("--smooth", "--refine", dest="smooth", choices=("none", "guided", "fast"), default="none",
                   help="guided-filter smoothing passed to the priors that take it (default none; "
                        "--refine is its deprecated old name)")
    p.add_argument("--no-reference", action="store_true", help="skip the NumPy/SciPy references")
    p.add_argument("--no-cold", action="store_true",
                   help="skip the first-call measurement in a fresh process")
    p.add_argument("--compile", action="store_true",
                   help="also measure the first call with an empty Numba cache (compilation)")
    p.add_argument("--json", default=None, metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json file")


def parse_size(text: str) -> tuple[int, int]:
    """'480x640' -> (480, 640), at least 16 pixels a side (:func:`uwprior.io.parse_size`)."""
    from uwprior.io import parse_size as parse

    return parse(text, name="--size", min_side=16)


def set_threads(n: int) -> int:
    """Limit Numba and OpenCV to ``n`` threads (Numba cannot exceed its start-up maximum)."""
    import cv2
    import numba

    n = max(1, min(int(n), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    cv2.setNumThreads(n)
    return n


def bench_image(size: tuple[int, int], path: str | None = None):
    """The frame to time on: ``path`` or the bundled sample resized to ``size`` (INTER_AREA);
    without the sample (a wheel install) a synthetic render of a receding seabed."""
    import cv2
    import numpy as np

    from uwprior.io import read_rgb

    h, w = size
    if path is not None or _SAMPLE.exists():
        img = read_rgb(path or _SAMPLE)
        return np.ascontiguousarray(cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)), \
            str(path or _SAMPLE)
    from uwprior.formation import render

    rng = np.random.default_rng(0)
    depth = np.linspace(8.0, 1.0, h, dtype=np.float32)[:, None].repeat(w, axis=1)
    tex = cv2.GaussianBlur(rng.random((h, w, 3), dtype=np.float32), (0, 0), 3)
    return render(np.clip(tex * 1.5, 0, 1), depth, (0.4, 0.12, 0.08), (0.05, 0.35, 0.45)), \
        "synthetic render"


def _times_ms(fn, repeat: int) -> tuple[float, float]:
    """(median, best) milliseconds of ``repeat`` calls after one warm-up call."""
    fn()  # warm-up: JIT/cache load, OpenCV buffers
    times = []
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    import statistics

    return 1e3 * statistics.median(times), 1e3 * min(times)


def _options(method: str, smooth: str) -> dict:
    if method == "ais":
        return {}
    return {"smooth": None if smooth == "none" else smooth}


def measure(image, methods=DEFAULT_METHODS, *, repeat: int = 7, reference: bool = True,
            smooth: str = "none") -> list[dict]:
    """Time each method's fast implementation (and its reference) on one frame.

    Returns one dict per method: ``method``, ``fast_ms`` (median), ``fast_best_ms``, ``ref_ms``
    (median; None without reference; at most 3 runs, the references are slow), ``ref_best_ms``
    and ``speedup`` (ratio of the medians). On a shared machine the best time is the better
    estimate of the cost itself; the median includes the other processes' interference.
    """
    import uwprior
    from uwprior import reference as ref

    rows = []
    for m in methods:
        opts = _options(m, smooth)
        fast = uwprior.get_method(m)
        med, best = _times_ms(lambda: fast(image, **opts), repeat)
        row = {"method": m, "fast_ms": med, "fast_best_ms": best, "ref_ms": None,
               "ref_best_ms": None, "speedup": None}
        if reference:
            fn = ref.PRIORS[m]
            row["ref_ms"], row["ref_best_ms"] = _times_ms(lambda: fn(image, **opts),
                                                          max(1, min(repeat, 3)))
            row["speedup"] = row["ref_ms"] / row["fast_ms"]
        rows.append(row)
    return rows


def measure_refine(image, *, repeat: int = 7) -> dict:
    """ms of one guided-filter refinement (r=50, eps=1e-3, colour guide) of an HxW map."""
    import numpy as np

    from uwprior.filters import smooth_map

    m = np.ascontiguousarray(image.mean(axis=2), dtype=np.float32)
    return {r: _times_ms(lambda r=r: smooth_map(image, m, r), repeat)[0] for r in ("guided", "fast")}


_COLD = r"""
import json, sys, time
t0 = time.perf_counter()
import numpy as np, uwprior
t_import = time.perf_counter() - t0
img = np.random.default_rng(0).random((%d, %d, 3), dtype=np.float32)
out = {"import_s": t_import, "first_call_s": {}}
for m in %r:
    t = time.perf_counter()
    uwprior.estimate(img, m)
    out["first_call_s"][m] = time.perf_counter() - t
out["total_s"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def cold_start(methods, size, *, empty_cache: bool = False, threads: int = 1) -> dict:
    """Seconds to import uwprior and run each method once in a fresh interpreter.

    ``empty_cache=True`` points NUMBA_CACHE_DIR at an empty folder, so every kernel compiles."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), NUMBA_NUM_THREADS=str(threads))
    with tempfile.TemporaryDirectory() as tmp:
        if empty_cache:
            env["NUMBA_CACHE_DIR"] = tmp
        code = _COLD % (size[0], size[1], tuple(methods))
        res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=False)
    if res.returncode != 0:
        return {"error": res.stderr.strip().splitlines()[-1] if res.stderr else "failed"}
    return json.loads(res.stdout.strip().splitlines()[-1])


def format_table(rows: list[dict]) -> str:
    """The bench table: median and best ms of the fast and the reference implementation."""
    def cell(v, fmt="10.2f"):
        return f"{v:{fmt}}" if v is not None else f"{'-':>10}"

    head = ("method", "fast ms", "(best)", "ref ms", "(best)", "speed-up")
    lines = [f"{head[0]:<8}" + "".join(f"{h:>10}" for h in head[1:])]
    for r in rows:
        sp = f"{r['speedup']:9.1f}x" if r["speedup"] is not None else f"{'-':>10}"
        lines.append(f"{r['method']:<8}{cell(r['fast_ms'])}{cell(r['fast_best_ms'])}"
                     f"{cell(r['ref_ms'])}{cell(r['ref_best_ms'])}{sp}")
    total = {k: sum(r[k] for r in rows) if all(r[k] is not None for r in rows) else None
             for k in ("fast_ms", "fast_best_ms", "ref_ms", "ref_best_ms")}
    sp = (f"{total['ref_ms'] / total['fast_ms']:9.1f}x" if total["ref_ms"] is not None
          else f"{'-':>10}")
    lines.append(f"{'total':<8}{cell(total['fast_ms'])}{cell(total['fast_best_ms'])}"
                 f"{cell(total['ref_ms'])}{cell(total['ref_best_ms'])}{sp}")
    return "\n".join(lines)


def _methods(text: str) -> list[str]:
    import uwprior
    from uwprior.errors import InputError

    if text == "all":
        return list(DEFAULT_METHODS)
    names = [m.strip() for m in text.split(",") if m.strip()]
    bad = [m for m in names if m not in uwprior.METHODS]
    if bad or not names:
        raise InputError(f"unknown method(s) {', '.join(bad) or text!r}; "
                         f"choose from {', '.join(uwprior.METHODS)}")
    return names


def run(args) -> int:
    import cv2
    import numba
    import numpy as np

    size = parse_size(args.size)
    methods = _methods(args.methods)
    if args.json:
        from uwprior.io import check_writable

        check_writable([args.json], overwrite=args.overwrite)
    threads = set_threads(args.threads)
    image, source = bench_image(size, args.image)
    print(f"uwdepth bench: {image.shape[0]}x{image.shape[1]} frame from {source}; "
          f"{threads} thread(s); median of {args.repeat} runs after warm-up (references: of "
          f"{max(1, min(args.repeat, 3))}); smooth={args.smooth}")
    print(f"numpy {np.__version__}, numba {numba.__version__}, opencv {cv2.__version__}, "
          f"python {sys.version.split()[0]}, {os.cpu_count()} CPU(s), load average "
          + " ".join(f"{v:.2f}" for v in os.getloadavg()))
    rows = measure(image, methods, repeat=args.repeat, reference=not args.no_reference,
                   smooth=args.smooth)
    print(format_table(rows))
    out = {"size": list(size), "threads": threads, "repeat": args.repeat, "source": source,
           "smooth": args.smooth, "rows": rows}
    rf = measure_refine(image, repeat=args.repeat)
    out["refine_ms"] = rf
    print(f"guided-filter refinement of one map (r=50, eps=1e-3): full resolution "
          f"{rf['guided']:.2f} ms, 'fast' (1/4 resolution) {rf['fast']:.2f} ms")
    if not args.no_cold:
        cold = cold_start(methods, size, threads=threads)
        out["cold"] = cold
        print(_cold_line("fresh process, Numba cache filled", cold))
        if args.compile:
            comp = cold_start(methods, size, empty_cache=True, threads=threads)
            out["compile"] = comp
            print(_cold_line("fresh process, empty Numba cache (compiles)", comp))
    if args.json:
        from uwprior.io import save_json

        save_json(args.json, out, overwrite=args.overwrite)
    return 0


def _cold_line(label: str, cold: dict) -> str:
    if "error" in cold:
        return f"{label}: failed ({cold['error']})"
    worst = max(cold["first_call_s"].items(), key=lambda kv: kv[1])
    return (f"{label}: import {cold['import_s']:.2f} s, import + one call of every method "
            f"{cold['total_s']:.2f} s (slowest first call: {worst[0]} {worst[1]:.2f} s)")


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry (``bench/bench_priors.py``): parse ``argv`` and :func:`run`."""
    p = argparse.ArgumentParser(prog="bench_priors", description=HELP)
    add_arguments(p)
    return run(p.parse_args(argv))
