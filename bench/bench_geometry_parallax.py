"""Error of the ``adapt --geometry`` targets against their parallax, on the tuning sequences (prints numbers).

    python bench/bench_geometry_parallax.py                 # the 18 tuning sequences, ~3 min
    python bench/bench_geometry_parallax.py --work DIR      # keep (and reuse) the rendered sequences

A triangulated depth is less certain the smaller the angle at which its two rays meet. For the
sequences ``uwdepth adapt --geometry`` was tuned on (seeds 600-602 forward and lateral, 610-621:
canyon, wall, rocks in turn, three forward then three lateral; 40 frames, 240x320, as
``bench/bench_adapt.py`` renders them), every second-or-third frame t is triangulated against
t - 2 and t + 2 (:func:`uwprior.temporal.triangulated_depth` with ``return_parallax``), and each
determined pixel's residual ``|log Z - log z - median|`` against the rendered z-depth <= 20 m is
binned by its parallax: per sequence by quartile, pooled over all sequences by octile. The
pooled table is what ``uwdepth.refine.ssl.adapt.GEOMETRY_PARALLAX`` was derived from.
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from pathlib import Path

import numpy as np

MAX_DEPTH = 20.0
KINDS = ("canyon", "wall", "rocks")
#: (kind, seed, mode) of the tuning sequences
TUNING = ([(k, 600 + i, m) for m in ("forward", "lateral") for i, k in enumerate(KINDS)]
          + [(KINDS[i % 3], 610 + i, ("forward", "lateral")[(i // 3) % 2]) for i in range(12)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=None, help="folder for the sequences (default: a temporary one)")
    args = ap.parse_args()

    from uwprior.io import open_dataset
    from uwprior.synth import write_dataset
    from uwprior.temporal import triangulated_depth

    warnings.simplefilter("ignore", RuntimeWarning)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_parallax_"))
    pooled_r, pooled_p = [], []
    print("| sequence | pixels | parallax quartiles (deg) | median residual per quartile |\n|---|---|---|---|")
    for kind, seed, mode in TUNING:
        folder = work / f"{kind}_{seed}_{mode}"
        if not (folder / "dataset.json").is_file():
            write_dataset(folder, kind="sequence", n=40, seed=seed, size=(240, 320), scene_kind=kind,
                          mode=mode, overwrite=True)
        ds = open_dataset(folder)
        k = ds.intrinsics
        K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
        samples = [ds.load(s) for s in ds.stems]
        res, par = [], []
        for t in range(2, len(samples) - 2, 3):
            out = triangulated_depth(samples[t].rgb, [samples[t - 2].rgb, samples[t + 2].rgb], K,
                                     return_parallax=True)
            if out is None:
                continue
            z, theta = out
            g = samples[t].depth
            ok = np.isfinite(z) & (g > 0) & (g <= MAX_DEPTH)
            if ok.sum() < 100:
                continue
            d = np.log(z[ok]) - np.log(g[ok])
            res.append(np.abs(d - np.median(d)))
            par.append(theta[ok])
        if not res:
            print(f"| {folder.name} | 0 | - | - |")
            continue
        r, p = np.concatenate(res), np.concatenate(par)
        q = np.quantile(p, [0, 0.25, 0.5, 0.75, 1])
        per = [np.median(r[(p >= q[i]) & (p <= q[i + 1])]) for i in range(4)]
        print(f"| {folder.name} | {len(r)} | {' / '.join(f'{v:.2f}' for v in q)} | "
              f"{' / '.join(f'{v:.3f}' for v in per)} |", flush=True)
        pooled_r.append(r)
        pooled_p.append(p)
    r, p = np.concatenate(pooled_r), np.concatenate(pooled_p)
    q = np.quantile(p, np.linspace(0, 1, 9))
    print("\n| parallax (deg), pooled octile | median residual | mean residual | median residual x parallax |"
          "\n|---|---|---|---|")
    for i in range(8):
        m = (p >= q[i]) & (p <= q[i + 1])
        print(f"| {q[i]:.2f}-{q[i + 1]:.2f} | {np.median(r[m]):.4f} | {r[m].mean():.4f} | {np.median(r[m] * p[m]):.4f} |")
    print(f"(residual |log Z - log z - median| per frame, z-depth <= {MAX_DEPTH:g} m; sequences in {work})")


if __name__ == "__main__":
    import sys

    from uwprior.errors import InputError

    try:
        main()
    except (InputError, OSError) as exc:  # a --work folder that cannot hold the sequences: one line, exit 1
        sys.exit(f"bench_geometry_parallax: {exc}")
