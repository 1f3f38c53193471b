"""Choose the hard-fusion rule (cue, threshold, prior) on rendered validation scenes; prints tables.

    uwdepth simulate --procedural 12 --kind canyon --water III --seed 1701 --out VAL/canyon_III
    ... (more kinds / water types, seeds not used for training)
    OMP_NUM_THREADS=1 python bench/fusion_select.py --data VAL/canyon_III --data VAL/wall_7C ...

Never run this on real data to *choose* anything (the real frames are for reporting only).
For every image: the shipped network's depth and bin spread (:func:`uwdepth.refine.fusion.
infer_with_spread`), every prior's relative depth; then for every (prior, cue, alignment,
threshold) the hard and the soft fusion, scored like ``uwdepth evaluate --align lstsq`` (mean over images of per-image abs_rel).
Also printed: the network and each prior alone, the per-pixel oracle (the choice made with the
ground truth: the bound any 0/1 rule can reach with that prior), how well each cue separates the
pixels where the prior is better (ROC AUC of z), and the β-ratio check (ULAD-Depth Eq. 8) as an
image-level gate on the chosen rule.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

GRID = {"transmission": (0.3, 0.5, 0.7, 0.9),
        "bins": (1.0, 1.5, 2.0, 3.0),
        "agreement": (0.25, 0.5, 0.75, 1.0),
        "ratio": (0.5, 1.0, 2.0, 4.0, 8.0)}
ALIGNS = ("lstsq", "trimmed")


def _abs_rel(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> float:
    """abs_rel after least-squares alignment on the valid pixels, clipped to MIN_DEPTH, as
    ``evaluate_depth(pred, gt, align="lstsq")["abs_rel"]`` (checked on the first image)."""
    from uwprior.metrics import MIN_DEPTH, lstsq_fit

    p = pred[valid].astype(np.float64)
    g = gt[valid].astype(np.float64)
    s, t = lstsq_fit(p, g)
    a = np.clip((s * p + t).astype(np.float32), MIN_DEPTH, None).astype(np.float64)
    return float(np.mean(np.abs(a - g) / g))


def _auc(score: np.ndarray, positive: np.ndarray) -> float:
    """ROC AUC of ``score`` for ``positive`` (Mann-Whitney U), NaN without both classes."""
    from scipy.stats import rankdata

    n1 = int(positive.sum())
    n0 = positive.size - n1
    if n1 == 0 or n0 == 0:
        return float("nan")
    r = rankdata(score)
    return float((r[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def main() -> None:
    import uwprior
    from uwprior.attenuation import beta_check
    from uwprior.io import open_dataset
    from uwprior.metrics import evaluate_depth

    from uwdepth.refine import fusion
    from uwdepth.refine.methods import _model

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", action="append", required=True, help="synthetic dataset folder; repeat")
    ap.add_argument("--network", default="rgb", help="shipped network to fuse (default rgb)")
    ap.add_argument("--priors", default="ulad,udcp,mip,ulap,ibla,rmi", help="priors to try fusing")
    ap.add_argument("--json", help="also write every score here")
    args = ap.parse_args()

    fuse_priors = args.priors.split(",")
    all_priors = [m for m in uwprior.METHODS if m != "ais"]
    from tqdm import tqdm

    model = _model(args.network)
    checked = False
    scores: dict = {}
    aucs: dict = {}
    gate_rho: dict = {}
    n_img = 0
    sets = [open_dataset(f) for f in args.data]
    bar = tqdm(total=sum(len(ds.stems) for ds in sets), desc="fusion_select", unit="img")
    for ds in sets:
        for stem in ds.stems:
            smp = ds.load(stem)
            rgb, gt = smp.rgb, smp.depth
            valid = np.isfinite(gt) & (gt > 0)
            abs_rel = lambda d, gt: _abs_rel(d, gt, valid)  # noqa: E731
            n_img += 1
            bar.update()
            net, spread = fusion.infer_with_spread(model, rgb)
            res = {m: uwprior.estimate(rgb, m) for m in all_priors}
            scores.setdefault(("network", "-", "-"), []).append(abs_rel(net, gt))
            if not checked:
                ref = evaluate_depth(net, gt, align="lstsq")["abs_rel"]
                assert abs(ref - scores[("network", "-", "-")][-1]) < 1e-5 * max(ref, 1.0), ref
                checked = True
            # the network aligned to the ground truth, to express "which one is closer" per pixel
            ev, net_m = evaluate_depth(net, gt, align="lstsq", return_aligned=True)
            s_g, t_g = ev["scale"], ev["shift"]
            for p in fuse_priors:
                r = res[p]
                scores.setdefault((p, "alone", "-", "-"), []).append(abs_rel(r.depth, gt))
                t = fusion.prior_transmission(r.depth, r.transmission)
                others = [res[o].depth for o in all_priors if o != p]
                gate_rho.setdefault(p, []).append(beta_check(rgb, r.depth).depth_agreement)
                for al in ALIGNS:
                    aligned, s = fusion.align_to(net, r.depth, align=al)
                    pm = s_g * aligned + t_g
                    better = (np.abs(pm - gt) < np.abs(net_m - gt)) & valid
                    oracle = np.where(better, aligned, net) if s > 0 else net
                    scores.setdefault((p, "oracle", al, "-"), []).append(abs_rel(oracle, gt))
                    ps = fusion.prior_spread(net, aligned, others, align=al)
                    for cue, thrs in GRID.items():
                        z0 = fusion.cue_score(cue, threshold=1.0 if cue != "transmission" else 0.0,
                                              transmission=t, net_spread=spread, prior_spread=ps)
                        aucs.setdefault((p, cue, al), []).append(_auc(z0[valid], better[valid]))
                        for thr in thrs:
                            # fusion.hard_fusion / soft_fusion, without recomputing the cue maps
                            z = fusion.cue_score(cue, threshold=thr, transmission=t, net_spread=spread,
                                                 prior_spread=ps)
                            c = (z > 0) if s > 0 else np.zeros(z.shape, bool)
                            w = 0.5 * (1 + np.tanh(0.5 * z / fusion.TAUS[cue])) if s > 0 else 0.0 * z
                            key = (p, cue, al, thr)
                            scores.setdefault(key, []).append(abs_rel(np.where(c, aligned, net), gt))
                            scores.setdefault(key + ("frac",), []).append(float(c[valid].mean()))
                            scores.setdefault(key + ("soft",), []).append(abs_rel(w * aligned + (1 - w) * net, gt))
    bar.close()
    mean = {k: float(np.mean(v)) for k, v in scores.items()}
    net_score = mean[("network", "-", "-")]
    print(f"{n_img} images from {', '.join(args.data)}; network {args.network}: abs_rel {net_score:.4f}\n")
    best = None
    for al in ALIGNS:
        print(f"alignment of the prior to the network: {al}\n")
        print("| prior | alone | oracle 0/1 | " + " | ".join(f"best {c} (thr, % prior px)" for c in GRID) + " |")
        print("|---|---|---|" + "---|" * len(GRID))
        for p in fuse_priors:
            cells = []
            for cue, thrs in GRID.items():
                thr = min(thrs, key=lambda t: mean[(p, cue, al, t)])
                cells.append(f"{mean[(p, cue, al, thr)]:.4f} ({thr:g}, {100 * mean[(p, cue, al, thr, 'frac')]:.0f} %)")
                for t in thrs:
                    if best is None or mean[(p, cue, al, t)] < mean[best]:
                        best = (p, cue, al, t)
            print(f"| {p} | {mean[(p, 'alone', '-', '-')]:.4f} | {mean[(p, 'oracle', al, '-')]:.4f} | "
                  + " | ".join(cells) + " |")
        print("\nROC AUC of each cue's z for 'the aligned prior is closer than the network' (0.5 = no information):\n")
        print("| prior | " + " | ".join(GRID) + " |")
        print("|---|" + "---|" * len(GRID))
        for p in fuse_priors:
            print(f"| {p} | " + " | ".join(f"{np.nanmean(aucs[(p, c, al)]):.3f}" for c in GRID) + " |")
        print()
    p, cue, al, thr = best
    print(f"chosen: prior {p}, cue {cue}, align {al}, threshold {thr:g}: hard abs_rel {mean[best]:.4f} "
          f"(network {net_score:.4f}, {100 * mean[best + ('frac',)]:.0f} % prior pixels); "
          f"soft {mean[best + ('soft',)]:.4f}")
    print("\nevery threshold of the chosen prior and alignment (hard / soft / % prior pixels):\n")
    for c, thrs in GRID.items():
        print(f"  {c}: " + "; ".join(f"{t:g}: {mean[(p, c, al, t)]:.4f} / {mean[(p, c, al, t, 'soft')]:.4f} / "
                                      f"{100 * mean[(p, c, al, t, 'frac')]:.0f} %" for t in thrs))
    rho = np.asarray(gate_rho[p], float)
    hard = np.asarray(scores[best]), np.asarray(scores[("network", "-", "-")])
    for rmin in (-1.0, 0.0, 0.2, 0.4):
        use = np.nan_to_num(rho, nan=-2.0) > rmin
        gated = np.where(use, hard[0], hard[1])
        print(f"beta-check gate (use the prior only where its Eq. 8 depth agreement > {rmin:g}): abs_rel "
              f"{gated.mean():.4f}, prior used in {use.sum()}/{use.size} images")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({" ".join(map(str, k)): v for k, v in mean.items()}, f, indent=1)


if __name__ == "__main__":
    main()
