"""Sparse-to-metric depth completion: accuracy (metric, no alignment) and speed.

    python bench/bench_sparse.py                                  # flsea_dev, all tables
    python bench/bench_sparse.py --data DIR [--max-depth 10] [--draws 5] [--no-speed]
    python bench/bench_sparse.py --synthetic runs/sparse_data/val # held-out renders, simulated points
    python bench/bench_sparse.py --synthetic runs/sparse_data/val --tune   # choose the spline smoothing

Protocol (as UW-Depth, ICRA 2024, on FLSea): every method outputs metric depth in metres from the
image and its sparse points; it is scored against the ground truth with **no alignment**, on valid
pixels with depth <= ``--max-depth``; means of per-image metrics. Methods: ``interp`` (the points
alone, Delaunay-linear), ``spline``, ``affine`` and ``local`` (with the shipped ``fused`` network's
relative depth), ``learned`` (the shipped completion network, if present).

Robustness: random subsets of 300 / 100 / 30 / 10 points (``--draws`` draws each, seeded), and all
points with 5 % multiplicative range noise. Speed: ms per 480x640 frame, 300 points, median of
``--repeat`` runs, one thread.
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]


def _score(pred, gt, max_depth):
    from uwprior.metrics import evaluate_depth

    m = evaluate_depth(pred, gt, align="none", max_depth=max_depth)
    return {k: m[k] for k in ("abs_rel", "rmse", "a1")}


def _methods(learned):
    from uwprior.completion import complete

    def run(name, rgb, pts, rel):
        if name == "learned":
            return learned.infer(rgb, pts)["depth"]
        kw = {} if name in ("interp", "spline") else {"relative": rel}
        return complete(pts, rgb.shape[:2], method=name, **kw).depth
    names = ["interp", "spline", "affine", "local"] + (["learned"] if learned is not None else [])
    return names, run


def _table(title, rows, cols=("abs_rel", "rmse", "a1")):
    print(f"\n### {title}\n")
    print("| method | " + " | ".join(cols) + " |")
    print("|---|" + "---|" * len(cols))
    for name, vals in rows.items():
        print(f"| {name} | " + " | ".join(f"{np.mean([v[c] for v in vals]):.4f}" for c in cols) + " |")


def _frames_real(data):
    from uwprior.io import open_dataset

    ds = open_dataset(data)
    for s in ds.stems:
        smp = ds.load(s)
        if smp.sparse is None:
            sys.exit(f"{data}: no sparse/{s}.csv")
        yield s, smp.rgb, smp.depth, smp.sparse


def _frames_synth(pattern, seed=0):
    from uwprior.io import open_dataset
    from uwprior.synth.sparse import simulate_sparse

    roots = sorted(glob.glob(pattern + "/*")) if not Path(pattern, "rgb").is_dir() else [pattern]
    for ri, root in enumerate(roots):
        ds = open_dataset(root)
        for i, s in enumerate(ds.stems):
            smp = ds.load(s)
            d = np.where(np.isfinite(smp.depth) & (smp.depth > 0), smp.depth, 0)
            pts = simulate_sparse(smp.rgb, d, np.random.default_rng([seed, ri, i]), n=300, noise=0.02,
                                  outliers=0.01)
            if len(pts) >= 10:
                yield f"{Path(root).name}/{s}", smp.rgb, d, pts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data" / "underwater" / "flsea_dev"))
    ap.add_argument("--synthetic", default=None, help="folder of rendered dataset folders (points simulated)")
    ap.add_argument("--max-depth", type=float, default=10.0)
    ap.add_argument("--draws", type=int, default=5)
    ap.add_argument("--repeat", type=int, default=11)
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--no-robustness", action="store_true")
    ap.add_argument("--tune", action="store_true", help="score spline smoothing values")
    ap.add_argument("--learned", default=None, help="completion checkpoint (default: the shipped one)")
    a = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from uwdepth.refine.completion import WEIGHTS, load_completion
    from uwdepth.refine.infer import Predictor
    from uwprior.completion import complete

    wpath = Path(a.learned) if a.learned else WEIGHTS
    learned = load_completion(wpath) if wpath.is_file() else None
    predictor = Predictor()
    names, run = _methods(learned)
    frames = list(_frames_synth(a.synthetic) if a.synthetic else _frames_real(a.data))
    src = a.synthetic or a.data
    print(f"# sparse completion on {src}: {len(frames)} frames, metric, no alignment, depth <= {a.max_depth} m")
    rels = {s: predictor(rgb).depth for s, rgb, _, _ in frames}

    if a.tune and not a.synthetic:
        raise SystemExit("bench_sparse.py: --tune chooses a setting: give it held-out renders "
                         "(--synthetic DIR), never the real dev frames")
    if a.tune:
        rows = {}
        for sm in (1e-4, 3e-4, 1e-3, 3e-3, 1e-2):
            for meth in ("spline", "local"):
                rows[f"{meth} smoothing {sm:g}"] = [
                    _score(complete(p, rgb.shape[:2], relative=rels[s] if meth == "local" else None,
                                    method=meth, smoothing=sm).depth, gt, a.max_depth)
                    for s, rgb, gt, p in frames]
        _table("spline smoothing", rows)
        return

    rows = {n: [] for n in names}
    per_image = {n: [] for n in names}
    weights = []
    for s, rgb, gt, pts in frames:
        for n in names:
            with np.errstate(all="ignore"):
                sc = _score(run(n, rgb, pts, rels[s]), gt, a.max_depth)
            rows[n].append(sc)
            per_image[n].append(sc["abs_rel"])
        weights.append(complete(pts, rgb.shape[:2], relative=rels[s], method="local").info["weight"])
    _table(f"all points ({np.mean([len(f[3]) for f in frames]):.0f} per frame on average)", rows)
    if len(frames) <= 12:
        print("\nper image abs_rel: " + "; ".join(
            f"{n} " + " ".join(f"{v:.3f}" for v in per_image[n]) for n in names))
    print(f"local: weight of the relative map per image: {' '.join(f'{w:.1f}' for w in weights)}")
    wins = {n: sum(v < i for v, i in zip(per_image[n], per_image["interp"])) for n in names if n != "interp"}
    print("frames where a method beats interp: " + ", ".join(f"{n} {k}/{len(frames)}" for n, k in wins.items()))

    if not a.no_robustness:
        rob = {}
        for k in (300, 100, 30, 10):
            for n in names:
                vals = []
                for d in range(a.draws):
                    for fi, (s, rgb, gt, pts) in enumerate(frames):
                        rng = np.random.default_rng([k, d, fi])
                        sub = pts[rng.choice(len(pts), min(k, len(pts)), replace=False)]
                        with np.errstate(all="ignore"):
                            vals.append(_score(run(n, rgb, sub, rels[s]), gt, a.max_depth))
                rob[f"{n}, {k} points"] = vals
        for n in names:
            vals = []
            for d in range(a.draws):
                for fi, (s, rgb, gt, pts) in enumerate(frames):
                    rng = np.random.default_rng([999, d, fi])
                    noisy = np.unique(pts, axis=0)   # noise on merged duplicates, not on copies
                    noisy[:, 2] *= np.maximum(1 + 0.05 * rng.standard_normal(len(noisy)), 0.05)
                    with np.errstate(all="ignore"):
                        vals.append(_score(run(n, rgb, noisy, rels[s]), gt, a.max_depth))
            rob[f"{n}, all points, 5 % noise"] = vals
        _table(f"robustness ({a.draws} draws per frame)", rob)

    if not a.no_speed:
        import cv2

        s, rgb, gt, pts = frames[0]
        rgb = cv2.resize(rgb, (640, 480), interpolation=cv2.INTER_AREA)
        rel = cv2.resize(rels[s], (320, 240), interpolation=cv2.INTER_AREA)
        rng = np.random.default_rng(0)
        p = pts[rng.choice(len(pts), min(300, len(pts)), replace=False)].copy()
        p[:, 0] *= 480 / gt.shape[0]
        p[:, 1] *= 640 / gt.shape[1]
        print("\n### speed, ms per 480x640 frame, 300 points, one thread "
              f"(median of {a.repeat}; relative map at 240x320 given, its network time not included)\n")
        for n in names:
            run(n, rgb, p, rel)
            ts = []
            for _ in range(a.repeat):
                t = time.perf_counter()
                run(n, rgb, p, rel)
                ts.append(time.perf_counter() - t)
            print(f"| {n} | {1000 * np.median(ts):.1f} |")
        load = os.getloadavg()[0]
        print(f"\n(load average at the end: {load:.2f} on {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
