"""Yang et al. 2022, Table 2, on synthetic sequences: the self-supervised ablation, plus the classical priors.

Renders training sequences and held-out sequences (different seeds, so different scenes) with
:func:`uwprior.synth.sequence.render_sequence` (ground-truth z-depth from the renderer), trains the
five configurations of Table 2 one after another with the same data, seed and step budget, and
scores each on the held-out frames with the seed's metrics (Pearson rho, SI-MSE, abs_rel, sq_rel,
rmse, rmse_log, delta < 1.25^k) after per-image median scaling (Monodepth2's protocol; rho is
computed before alignment). Every prior in ``uwprior.METHODS`` and the row/constant baselines are
scored on the same frames.

    OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 python bench/ssl_ablation.py --out /tmp/ssl_ablation

Writes ``results.md`` and ``results.json`` into ``--out`` (plus one run folder per configuration
with ``model.pt``) and prints the table. Numbers depend on the step budget: say which one.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from uwprior.io import parse_size

#: Table 2 rows (Yang et al. 2022): name -> TrainConfig switches.
CONFIGS = {
    "baseline": dict(enh_bp=False, enh_fp=False, consistency=False, gradient=False),
    "enh_fp": dict(enh_bp=True, enh_fp=True, consistency=False, gradient=False),
    "enh_bp": dict(enh_bp=True, enh_fp=False, consistency=False, gradient=False),
    "consistency": dict(enh_bp=True, enh_fp=False, consistency=True, gradient=False),
    "gradient": dict(enh_bp=True, enh_fp=False, consistency=True, gradient=True),
}
LABELS = {
    "baseline": "1 Monodepth2-style baseline",
    "enh_fp": "2 + Enh BP + Enh FP",
    "enh_bp": "3 + Enh BP",
    "consistency": "4 + Enh BP + consistency (and M)",
    "gradient": "5 + Enh BP + consistency + gradient (full)",
}
#: Jerlov waters cycled over the sequences: clear oceanic to moderately turbid coastal (the most
#: turbid types leave almost no texture at a few metres, which no method can read depth from).
WATERS = ("IA", "IB", "II", "III", "1C", "3C")
#: Camera effects, fixed for every sequence: mild forward scatter, vignetting and auto-exposure,
#: and low sensor noise (the renderer's random effects reach noise levels at which even the true
#: depth and pose leave a photometric error of ~0.1, close to that of not warping at all).
EFFECTS = dict(forward_scatter=0.1, noise_shot=1e-4, noise_read=2e-3, vignetting=0.2, exposure=0.8,
               quantize=True)
COLUMNS = ("pearson", "si_mse", "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def render(seeds, n_frames: int, size, *, fish_every: int = 2, speed_m: float = 0.15):
    """Sequences as (name, frames float32 HxWx3, K, depths float32 HxW metres, 0 = invalid)."""
    from uwprior.synth.sequence import render_sequence

    out = []
    for s in seeds:
        fr = list(render_sequence(int(s), n_frames, tuple(size), water=WATERS[s % len(WATERS)],
                                  mode="forward", fish=(s % fish_every == 0), speed_m=speed_m,
                                  effects=EFFECTS))
        out.append((f"seq{s}", [f["rgb"].astype(np.float32) for f in fr], fr[0]["camera"].K,
                    [f["depth"].astype(np.float32) for f in fr]))
    return out


def score(depth_fn, test) -> dict:
    """Mean over held-out frames of the per-image metrics (median scaling).

    A prior whose map has a non-positive median on some frame (an offset map such as DCP's) cannot
    be median-scaled; that frame is aligned by least squares (scale and shift) instead and counted
    in ``n_lstsq``.
    """
    from uwprior.errors import InputError
    from uwprior.metrics import evaluate_depth

    rows, n_lstsq, per_seq = [], 0, {}
    for name, frames, _, depths in test:
        start = len(rows)
        for rgb, gt in zip(frames, depths):
            pred = depth_fn(rgb).depth
            try:
                rows.append(evaluate_depth(pred, gt, align="median"))
            except InputError:
                rows.append(evaluate_depth(pred, gt, align="lstsq"))
                n_lstsq += 1
        per_seq[name] = float(np.mean([r["pearson"] for r in rows[start:]]))
    return {k: float(np.mean([r[k] for r in rows])) for k in COLUMNS} | {
        "n_images": len(rows), "n_lstsq": n_lstsq, "pearson_per_sequence": per_seq}


def prior_scores(test) -> dict:
    import uwprior
    from uwprior.baselines import BASELINES, estimate_baseline

    out = {}
    for name in uwprior.METHODS:
        try:
            out[name] = score(lambda x, m=name: uwprior.estimate(x, m).depth, test)
        except Exception as exc:  # report a prior that cannot run instead of aborting the bench
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
    for name in BASELINES:
        out[name] = score(lambda x, m=name: estimate_baseline(x, m).depth, test)
    return out


def supervised_scores(test) -> dict:
    """The shipped supervised refine models on the same frames (trained with synthetic ground truth)."""
    from uwdepth.refine.methods import evaluation_methods

    methods = evaluation_methods()
    return {n: score(lambda x, f=methods[n]: f(x)[0], test) for n in ("rgb", "fused", "prior") if n in methods}


def _label(name: str, r: dict) -> str:
    if name.endswith("_init"):
        return f"{LABELS[name[:-5]].split()[0]} with DepthNet's encoder from the supervised `rgb` model (not video-only)"
    if name.endswith("_long"):
        return f"{LABELS[name[:-5]].split()[0]}, trained {r['train_seconds'] / 60:.0f} min ({r['steps']} steps)"
    return LABELS[name]


def table(results: dict, priors: dict, supervised: dict | None = None) -> str:
    head = "| method | rho | SI-MSE | abs_rel | sq_rel | rmse | rmse_log | d<1.25 | d<1.25^2 | d<1.25^3 | train s |"
    lines = [head, "|" + "---|" * 11]
    for name, r in results.items():
        lines.append(f"| {_label(name, r)} | " + " | ".join(f"{r[c]:.3f}" for c in COLUMNS)
                     + f" | {r['train_seconds']:.0f} |")
    for name, r in (supervised or {}).items():
        lines.append(f"| supervised refine `{name}` (synthetic ground truth, reference) | "
                     + " | ".join(f"{r[c]:.3f}" for c in COLUMNS) + " | - |")
    for name, r in priors.items():
        if "error" in r:
            lines.append(f"| prior {name} | failed: {r['error']} |")
        else:
            note = f" (lstsq on {r['n_lstsq']}/{r['n_images']})" if r["n_lstsq"] else ""
            lines.append(f"| prior {name}{note} | " + " | ".join(f"{r[c]:.3f}" for c in COLUMNS) + " | - |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lambda-s", type=float, default=1e-3,
                   help="smoothness weight (Monodepth2's 1e-3; the paper gives 1e-4)")
    p.add_argument("--lambda-c", type=float, default=0.05,
                   help="depth/flow consistency weight (measured best of 8e-3, 0.05, 0.3; the paper's 8e-3)")
    p.add_argument("--precise-bn", type=int, default=256,
                   help="training frames the saved/scored DepthNet's BatchNorm statistics are recomputed over (0: off)")
    p.add_argument("--init-encoder", default=None, help="e.g. shipped:rgb (then not video-only)")
    p.add_argument("--lr-schedule", default="step", choices=("constant", "step", "cosine"))
    p.add_argument("--no-augment", action="store_true", help="no flips / colour jitter")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--size", default="96x128", help="training size HxW (data are rendered at 128x160)")
    p.add_argument("--scales", type=int, default=4, help="disparity scales in the loss (Monodepth2: 4)")
    p.add_argument("--init-depth", type=float, default=3.0)
    p.add_argument("--train-seqs", type=int, default=40,
                   help="training scenes (10 leave the same DepthNet at rho 0.68 even with ground truth)")
    p.add_argument("--train-frames", type=int, default=30)
    p.add_argument("--speed", type=float, default=0.15,
                   help="camera travel between training frames, m (test frames: 0.15)")
    p.add_argument("--test-seqs", type=int, default=8)
    p.add_argument("--test-frames", type=int, default=6)
    p.add_argument("--eval-every", type=int, default=250,
                   help="score the held-out frames every N steps (the trajectory goes into results.json)")
    p.add_argument("--long-minutes", type=float, default=0.0,
                   help="after the table, train --long-config afresh for this many minutes on "
                        "--long-threads threads (steps sized from its table run) and score it")
    p.add_argument("--long-config", default="gradient", choices=tuple(CONFIGS))
    p.add_argument("--long-threads", type=int, default=2)
    p.add_argument("--reuse", action="store_true",
                   help="take the table and priors from --out/results.json and only run the long model")
    p.add_argument("--merge", default="",
                   help="with --reuse: comma-separated run folders whose results.json rows join the table "
                        "(to train the rows in parallel processes with --configs subsets)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--configs", default=",".join(CONFIGS))
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    from uwdepth.refine.ssl import load_depthnet
    from uwdepth.refine.ssl.data import Sequence, TripletSet
    from uwdepth.refine.ssl.nets import DepthNetConfig, ModelConfig
    from uwdepth.refine.ssl.train import TrainConfig, refine_encoder_width, train

    torch.set_num_threads(args.threads)
    h, w = parse_size(args.size)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    render_size = (128, 160)
    train_data = render(range(args.train_seqs), args.train_frames, render_size, speed_m=args.speed)
    test = render(range(1000, 1000 + args.test_seqs), args.test_frames, render_size)
    seqs = [Sequence(n, f, K) for n, f, K, _ in train_data]
    triplets = TripletSet(seqs, (h, w))
    prep = time.time() - t0
    print(f"data: {args.train_seqs} train sequences x {args.train_frames} frames ({len(triplets)} triplets), "
          f"{args.test_seqs} held-out x {args.test_frames} frames, {h}x{w}; render + flow {prep:.0f} s", flush=True)
    if args.reuse:
        old = json.loads((out / "results.json").read_text()) if (out / "results.json").is_file() else {}
        results, priors, supervised = old.get("results", {}), old.get("priors"), old.get("supervised")
        for other in filter(None, args.merge.split(",")):
            more = json.loads((Path(other) / "results.json").read_text())
            results.update(more["results"])
            priors = priors or more["priors"]
            supervised = supervised or more.get("supervised")
        order = [f"{c}{x}" for x in ("", "_init", "_long") for c in CONFIGS]
        results = {k: results[k] for k in order if k in results}
    else:
        priors = prior_scores(test)
        supervised = supervised_scores(test)
        results = {}

    def _config(name, steps):
        width = 1.0 if args.init_encoder is None else refine_encoder_width(args.init_encoder)
        model = ModelConfig(depth=DepthNetConfig(scales=args.scales, init_depth=args.init_depth, width=width))
        return TrainConfig(height=h, width=w, steps=steps, lr=args.lr, batch_size=args.batch_size,
                           seed=args.seed, save_every=500, model=model, lr_schedule=args.lr_schedule,
                           augment=not args.no_augment, lambda_s=args.lambda_s, lambda_c=args.lambda_c,
                           init_encoder=args.init_encoder, precise_bn=args.precise_bn, **CONFIGS[name])

    def _run(key, cfg, time_limit_s=None):
        traj = []
        t = time.time()

        def hook(step, fn):
            r = score(fn, test)
            traj.append({"step": step, "seconds": round(time.time() - t, 1), "pearson": r["pearson"],
                         "abs_rel": r["abs_rel"]})
            print(f"  {key} step {step}: rho {r['pearson']:.3f} abs_rel {r['abs_rel']:.3f}", flush=True)

        res = train(triplets, cfg, out / key, progress=False, hook=hook, hook_every=args.eval_every,
                    time_limit_s=time_limit_s)
        secs = time.time() - t
        results[key] = score(load_depthnet(out / key / "model.pt"), test) | {
            "train_seconds": secs, "steps": res["step"], "trajectory": traj}
        print(f"{key}: rho {results[key]['pearson']:.3f} abs_rel {results[key]['abs_rel']:.3f} "
              f"({res['step']} steps, {secs:.0f} s incl. scoring)", flush=True)
        doc = {"args": vars(args), "waters": WATERS, "effects": EFFECTS, "results": results, "priors": priors,
               "supervised": supervised}
        (out / "results.json").write_text(json.dumps(doc, indent=1))

    suffix = "_init" if args.init_encoder else ""
    for name in [] if args.reuse else args.configs.split(","):
        _run(name + suffix, _config(name, args.steps))
    ext = args.long_config
    if args.long_minutes > 0:
        # A fresh run, its step budget sized so that the lr schedule ends at the time limit; the
        # reported model is the last one (not the best on the held-out set).
        torch.set_num_threads(args.long_threads)
        # time 30 steps on --long-threads threads (a throwaway run) to size the step budget
        t = time.time()
        train(triplets, _config(ext, 30), out / f"{ext}_timing", progress=False)
        per_step = (time.time() - t) / 30 * 1.03  # + scoring every --eval-every steps
        steps = int(60.0 * args.long_minutes / per_step)
        print(f"long run: {ext}, {steps} steps planned, {args.long_threads} threads, "
              f"limit {args.long_minutes} min", flush=True)
        _run(f"{ext}_long", _config(ext, steps), time_limit_s=60.0 * args.long_minutes)
    md = table(results, priors, supervised)
    (out / "results.md").write_text(
        f"steps {args.steps}, batch {args.batch_size}, lr {args.lr} ({args.lr_schedule}), "
        f"lambda_s {args.lambda_s}, lambda_c {args.lambda_c}, precise BN {args.precise_bn}, {args.scales} scale(s), init {args.init_encoder or 'random'}, "
        f"augment {not args.no_augment}, {h}x{w}, {args.threads} thread(s); train seeds "
        f"0..{args.train_seqs - 1} x {args.train_frames} frames at {args.speed} m/frame, held-out seeds "
        f"1000..{999 + args.test_seqs} x {args.test_frames} frames; metrics after median scaling, "
        f"rho before alignment\n\n{md}\n")
    print(md)
    print(f"total {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
