"""Shipped vs video-adapted network (``uwdepth adapt``) on rendered sequences it never trained on (prints numbers).

    python bench/bench_adapt.py --minutes 15                        # canyon, wall, rocks; seeds 500+
    python bench/bench_adapt.py --minutes 1 --kinds canyon --frames 40 --keep-close 0.1,1

For each scene kind a sequence is rendered as ``uwdepth simulate --sequence N --kind KIND --seed S``
does (:func:`uwprior.synth.write_dataset`, kind ``"sequence"``, random water and effects, 240x320;
seeds from 500 up, which the shipped model's training data, seeds 1-4, does not use), the shipped
``fused`` network is adapted to it with ``uwdepth adapt --frames SEQ --time-limit MIN`` (intrinsics
from its dataset.json) for each ``--keep-close`` weight, and both networks predict every frame of
that same sequence. Scores, against the rendered z-depth <= 20 m:

* ``pearson`` / ``spearman``: mean over frames of the coefficient of the prediction *before*
  alignment (:func:`uwprior.metrics.evaluate_depth`);
* ``flicker``: :func:`uwprior.metrics.sequence_flicker` with the pose correspondence (one
  least-squares scale + shift per sequence, then the mean relative change of consecutive frames
  beyond the true one).

``--base WEIGHTS`` starts from another network (a checkpoint path; ``uwdepth adapt --base``), which
then also stands in for "shipped" in the table and the target check (e.g. a network trained with
``uwdepth train --roll``). ``--steps 1 --minutes 1`` only renders the sequences and scores the
starting network (the adapted line is then that network after one step).

The issue-13 targets checked at the end: adapted rho >= 0.80 and >= shipped + 0.05 (mean over
sequences), and never worse than shipped by more than 0.02 on any sequence; then the same first
two per video (the issue's wording, "on the same video it was adapted to"): how many videos meet them.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

MAX_DEPTH = 20.0


def score(predict, samples, poses, K) -> dict:
    from uwprior.metrics import evaluate_depth, sequence_flicker

    depths = [predict(s.rgb) for s in samples]
    gts = [s.depth for s in samples]
    ev = [evaluate_depth(d, g, max_depth=MAX_DEPTH) for d, g in zip(depths, gts)]
    fl = sequence_flicker(depths, gts, poses=poses, K=K, max_depth=MAX_DEPTH)
    return {"pearson": float(np.mean([e["pearson"] for e in ev])),
            "spearman": float(np.mean([e["spearman"] for e in ev])), "flicker": float(fl["flicker"])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=15.0, help="adaptation time per sequence and weight (default 15)")
    ap.add_argument("--kinds", default="canyon,wall,rocks", help="scene kinds, one sequence each")
    ap.add_argument("--seed", type=int, default=500, help="seed of the first sequence (+1 for each next)")
    ap.add_argument("--mode", default="forward", choices=("forward", "down", "lateral"),
                    help="camera view of the sequences (simulate --sequence --mode; default forward)")
    ap.add_argument("--frames", type=int, default=40, help="frames per sequence (default 40)")
    ap.add_argument("--fish", action="store_true", help="add a moving fish (simulate --fish)")
    ap.add_argument("--keep-close", default="1", help="comma-separated keep-close weights to try (default 1, adapt's)")
    ap.add_argument("--steps", type=int, default=100000, help="step cap (the time limit normally ends a run)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--work", default=None, help="folder for sequences and runs (default: a temporary one)")
    ap.add_argument("--base", default=None, metavar="WEIGHTS",
                    help="start from this checkpoint instead of the shipped fused (uwdepth adapt --base)")
    ap.add_argument("--last-step", action="store_true",
                    help="also score each run's last-step weights (RUN/checkpoint.pt; model.pt holds their average)")
    ap.add_argument("--extra", default="", help="more options for uwdepth adapt, e.g. '--lr 1e-4 --size 120x160'")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    from uwdepth.cli.main import main as uwdepth
    from uwdepth.refine.infer import Predictor
    from uwprior.io import open_dataset
    from uwprior.synth import write_dataset
    from uwprior.synth.camera import read_poses

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_adapt_"))
    weights = [float(w) for w in args.keep_close.split(",")]
    shipped = Predictor(args.base)
    rows = []  # (sequence, variant, scores)
    for i, kind in enumerate(k.strip() for k in args.kinds.split(",")):
        seed = args.seed + i
        folder = work / (f"{kind}_{seed}" + ("" if args.mode == "forward" else f"_{args.mode}"))
        if not (folder / "dataset.json").is_file():
            write_dataset(folder, kind="sequence", n=args.frames, seed=seed, size=(240, 320), scene_kind=kind,
                          mode=args.mode, fish=args.fish, overwrite=True)
        ds = open_dataset(folder)
        if len(ds.stems) != args.frames or bool(ds.meta.get("moving")) != bool(args.fish):
            # a folder an earlier run rendered with other options: refused, not scored
            raise SystemExit(f"{folder}: rendered earlier with {len(ds.stems)} frames"
                             f" (fish: {bool(ds.meta.get('moving'))}); give another --work folder")
        k = ds.intrinsics
        K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
        poses = read_poses(ds.root / "poses.txt")
        samples = [ds.load(s) for s in ds.stems]
        name = folder.name
        rows.append((name, "shipped", score(lambda rgb: shipped.relative(rgb), samples, poses, K)))
        print(f"{name}: shipped  " + "  ".join(f"{m} {v:.3f}" for m, v in rows[-1][2].items()), flush=True)
        for w in weights:
            run = work / f"run_{name}_k{w:g}"
            argv = ["adapt", "--frames", str(folder), "--out", str(run), "--overwrite", "--keep-close", str(w),
                    "--time-limit", str(args.minutes), "--steps", str(args.steps), "--threads", str(args.threads),
                    *(["--base", args.base] if args.base else []), *args.extra.split()]
            t0 = time.time()
            rc = uwdepth(argv)
            if rc != 0:
                raise SystemExit(f"uwdepth {' '.join(argv)} failed with exit code {rc}")
            adapted = Predictor(run / "model.pt")
            rows.append((name, f"adapted k={w:g}", score(lambda rgb: adapted.relative(rgb), samples, poses, K)))
            print(f"{name}: adapted k={w:g} ({time.time() - t0:.0f} s incl. flow/priors)  "
                  + "  ".join(f"{m} {v:.3f}" for m, v in rows[-1][2].items()), flush=True)
            if args.last_step:
                last = Predictor(run / "checkpoint.pt")
                rows.append((name, f"last step k={w:g}", score(lambda rgb: last.relative(rgb), samples, poses, K)))
                print(f"{name}: last step k={w:g}  " + "  ".join(f"{m} {v:.3f}" for m, v in rows[-1][2].items()),
                      flush=True)

    print(f"\n| sequence | variant | Pearson (<= {MAX_DEPTH:g} m) | Spearman | flicker |\n|---|---|---|---|---|")
    for name, variant, s in rows:
        print(f"| {name} | {variant} | {s['pearson']:.3f} | {s['spearman']:.3f} | {s['flicker']:.4f} |")
    base = {n: s for n, v, s in rows if v == "shipped"}
    for w in weights:
        ad = {n: s for n, v, s in rows if v == f"adapted k={w:g}"}
        mb = np.mean([base[n]["pearson"] for n in ad])
        ma = np.mean([ad[n]["pearson"] for n in ad])
        worst = min(ad[n]["pearson"] - base[n]["pearson"] for n in ad)
        ok = ma >= 0.80 and ma >= mb + 0.05 and worst >= -0.02
        print(f"keep-close {w:g}: mean Pearson shipped {mb:.3f} -> adapted {ma:.3f} ({ma - mb:+.3f}); worst "
              f"sequence {worst:+.3f}; targets (>= 0.80, >= +0.05, none below -0.02) {'met' if ok else 'NOT met'}")
        each = [n for n in ad if ad[n]["pearson"] >= 0.80 and ad[n]["pearson"] >= base[n]["pearson"] + 0.05]
        print(f"keep-close {w:g}: videos where the adapted rho is >= 0.80 and >= shipped + 0.05 (the issue's "
              f"per-video target): {len(each)} of {len(ad)}" + (f" ({', '.join(each)})" if each else ""))
    print(f"(sequences and runs in {work}; {args.minutes:g} min per adaptation, {args.threads} thread(s))")


if __name__ == "__main__":
    main()
