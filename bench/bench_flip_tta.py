"""Horizontal-flip test-time averaging: its effect on accuracy and its cost (prints numbers).

    python bench/bench_flip_tta.py DATASET [DATASET ...] [--methods fused,rgb,prior] [--threads 2]

For each dataset folder (``rgb/``, ``depth/``; e.g. ``uwdepth simulate`` renders or
``../shared/data/underwater/flsea_dev``) scores each shipped model with and without
``DepthNet.infer(flip=True)`` through :func:`uwprior.evaluation.evaluate` (per-image least-squares
scale and shift, as ``uwdepth evaluate --align lstsq``), then the pooled mean over all
folders, the mean per-image change (flip minus plain) with its standard error, and the number of
images where flip averaging helped. The cost is the median in-process ``model.infer`` time of one
480x640 frame with and without it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGE = ROOT / "data_samples" / "underwater" / "rgb" / "0000.png"
METRICS = ("abs_rel", "rmse", "a1", "spearman")


def _median_ms(fn, repeats: int = 15) -> float:
    from bench_refine import _median_ms as median_ms   # bench/ is on sys.path when run as a script

    return median_ms(fn, repeats, warmup=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--methods", default="fused,rgb,prior")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import cv2
    import numpy as np
    import torch

    from uwprior.evaluation import evaluate
    from uwprior.io import read_rgb
    from uwdepth.refine.model import WEIGHTS_DIR, load_model

    torch.set_num_threads(args.threads)
    print(f"load average {os.getloadavg()[0]:.2f}; datasets: {', '.join(args.datasets)}")
    rgb = cv2.resize(read_rgb(IMAGE), (640, 480), interpolation=cv2.INTER_LINEAR)
    for name in args.methods.split(","):
        model, _ = load_model(WEIGHTS_DIR / f"{name}.pt")
        fns = {name: model.infer, f"{name}+flip": lambda im, m=model: m.infer(im, flip=True)}
        rows = {k: [] for k in fns}
        for ds in args.datasets:
            report = evaluate(ds, fns, align="lstsq", on_invalid="skip")
            for k in fns:
                rows[k] += report.methods[k]["images"]
            print(f"{name:6s} {Path(ds).name:14s} n={report.n_images:3d}  " + "  ".join(
                f"{k}: abs_rel {report.mean(k)['abs_rel']:.4f} spearman {report.mean(k)['spearman']:.4f}"
                for k in fns))
        n = len(rows[name])
        print(f"{name:6s} ALL ({n} images): " + "; ".join(
            f"{k} " + " ".join(f"{m} {np.mean([r[m] for r in rows[k]]):.4f}" for m in METRICS) for k in fns))
        for m in ("abs_rel", "spearman"):
            d = np.array([b[m] - a[m] for a, b in zip(rows[name], rows[f"{name}+flip"])])
            better = int((d < 0).sum() if m == "abs_rel" else (d > 0).sum())
            print(f"       flip - plain, {m}: mean {d.mean():+.4f} +- {d.std(ddof=1) / np.sqrt(n):.4f} (s.e.), "
                  f"better on {better} / {n} images")
        plain = _median_ms(lambda: model.infer(rgb))
        flip = _median_ms(lambda: model.infer(rgb, flip=True))
        print(f"       cost at 480x640, {args.threads} threads: infer {plain:.1f} ms, with flip {flip:.1f} ms "
              f"(+{flip - plain:.1f} ms; load {os.getloadavg()[0]:.2f})")


if __name__ == "__main__":
    main()
