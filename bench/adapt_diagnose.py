"""Does ``uwdepth adapt``'s objective prefer the true depth? Its loss for the truth vs the networks (prints numbers).

On one rendered sequence folder (``uwdepth simulate --sequence``, with ``depth/`` and
``poses.txt``), evaluates the view-synthesis part of the adaptation objective (Yang et al. 2022,
Eq. 8: photometric Eq. 2 with min-reprojection and auto-masking, smoothness Eq. 4, flow
consistency Eqs. 5-6, gradient Eq. 7; :func:`uwdepth.refine.ssl.train.view_synthesis_losses`) on
every triplet of the sequence, exactly as ``adapt`` builds them, for these depth / pose pairs:

* the rendered z-depth with the rendered camera motion (translation in units of the target
  frame's median depth, the unit ``adapt`` warps in),
* the shipped network's depth with that true motion,
* a constant depth (a fronto-parallel plane) with the true motion (a floor for "no shape"),
* the rendered and the shipped depth each with the motion PnP finds from it and the flow
  (:func:`uwdepth.refine.ssl.adapt.pnp_motion`, what ``adapt --poses pnp`` uses),
* and, for each ``--run`` (an ``adapt`` run folder), its adapted network with the true motion
  and with its own PoseNet, or PnP motion for a ``--poses pnp`` run (what it minimised).

If the truth scores far below the shipped network under the true motion, the objective does
prefer the true geometry and an adaptation that moves away from it (lower Pearson) is an
optimisation / pose problem; if the truth scores no better, the objective itself cannot pull the
depth towards it on this video. Each depth's Pearson / Spearman against the rendered depth
(<= 20 m) is printed beside it.

    python bench/adapt_diagnose.py runs/lateral/wall_501_lateral --run runs/lateral_lr/run_wall_501_lateral_k0
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy import stats

MAX_DEPTH = 20.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folder", help="sequence dataset folder (rgb/, depth/, poses.txt, dataset.json)")
    p.add_argument("--run", action="append", default=[], help="an adapt run folder (checkpoint.pt); repeatable")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from uwdepth.refine.model import load_model
    from uwdepth.refine.runs import read_checkpoint
    from uwdepth.refine.ssl.adapt import (SIZE_MULTIPLE, AdaptConfig, AdaptData, load_base, median_scaled,
                                          network_depth, pnp_motion)
    from uwdepth.refine.ssl.data import TripletSet, load_sequences
    from uwdepth.refine.ssl.nets import PoseNet, PoseNetConfig
    from uwdepth.refine.ssl.train import network_input, predict_poses, view_synthesis_losses
    from uwprior.errors import InputError
    from uwprior.io import open_dataset
    from uwprior.synth.camera import read_poses

    folder = Path(args.folder)
    try:
        ds = open_dataset(folder)
        poses_w = read_poses(folder / "poses.txt")  # camera-to-world
    except (InputError, OSError) as e:
        print(f"adapt_diagnose: {e}", file=sys.stderr)
        return 1
    for r in args.run:  # before the flow and priors, which take a minute
        if not (Path(r) / "checkpoint.pt").is_file():
            print(f"adapt_diagnose: --run {r}: no checkpoint.pt (not an adapt run folder)", file=sys.stderr)
            return 1
    base = load_base("shipped:fused")
    h, w = (int(v) for v in base.config.input_size)
    cfg = AdaptConfig(height=h, width=w)
    seqs = load_sequences(frames=str(folder))
    triplets = TripletSet(seqs, (h, w), flow_method=cfg.flow_method, flow_th=cfg.flow_th,
                          photo_th=cfg.photo_th, multiple=SIZE_MULTIPLE)
    data = AdaptData(triplets, base)
    stems = ds.stems
    gts = []
    for si, t in triplets.index:
        d = ds.load(stems[t]).depth
        if d.shape != (h, w):
            print(f"adapt_diagnose: {folder}: frames are {d.shape[0]}x{d.shape[1]}, this script needs the "
                  f"network's {h}x{w} (render with --size {h}x{w})", file=sys.stderr)
            return 1
        gts.append(d)

    def true_motion(i, depth_warp_unit):
        """T_{t->prev}, T_{t->next} of triplet i, translation in units of the target's median depth."""
        _, t = triplets.index[i]
        out = []
        for j in (t - 1, t + 1):
            M = np.linalg.inv(poses_w[j]) @ poses_w[t]
            M[:3, 3] /= depth_warp_unit
            out.append(torch.from_numpy(M).float()[None])
        return out

    def score(depth_np, gt):
        m = (gt > 0) & (gt <= MAX_DEPTH)
        if np.ptp(depth_np[m]) == 0:
            return float("nan"), float("nan")
        return (float(np.corrcoef(depth_np[m], gt[m])[0, 1]), float(stats.spearmanr(depth_np[m], gt[m])[0]))

    variants = {}  # name -> (depth function(i) -> (1,1,H,W) tensor, pose source: "true" or PoseNet)

    def gt_depth(i):
        g = gts[i]
        fill = float(g[g > 0].max()) * 2.0 if (g > 0).any() else 1.0  # open water: far
        return torch.from_numpy(np.where(g > 0, g, fill).astype(np.float32))[None, None]

    variants["rendered depth, true motion"] = (gt_depth, None)
    variants["shipped network, true motion"] = (lambda i: data.ref[i:i + 1], None)
    variants["constant depth, true motion"] = (lambda i: torch.ones(1, 1, h, w), None)
    variants["rendered depth, PnP motion from it"] = (gt_depth, "pnp")
    variants["shipped network, PnP motion from it"] = (lambda i: data.ref[i:i + 1], "pnp")
    for r in args.run:
        ck_path = Path(r) / "checkpoint.pt"
        try:
            model, _ = load_model(ck_path)
            ck = read_checkpoint(ck_path, kinds=("refine-depthnet",))
        except (InputError, OSError) as e:
            print(f"adapt_diagnose: --run {r}: {e}", file=sys.stderr)
            return 1
        model.eval()
        pose_net = PoseNet(PoseNetConfig(**ck["pose_config"])) if "pose_config" in ck else PoseNet(PoseNetConfig())
        pose_net.load_state_dict(ck["pose_state"])
        pose_net.eval()

        def adapted(i, model=model):
            b = data.batch([i])
            with torch.no_grad():
                return network_depth(model, network_input(b, cfg)[:, 1], b["prior"])
        variants[f"{Path(r).name}, true motion"] = (adapted, None)
        if ck.get("adapt", {}).get("config", {}).get("poses", "posenet") == "pnp":
            variants[f"{Path(r).name}, PnP motion from it"] = (adapted, "pnp")
        else:
            variants[f"{Path(r).name}, its PoseNet"] = (adapted, pose_net)

    print(f"{folder}: {len(triplets)} triplets at {h}x{w}; view-synthesis terms of the adaptation objective "
          f"(mean over triplets)")
    print("| depth, motion | total | photometric | consistency | Pearson / Spearman (<= 20 m) | triplets |")
    print("|---|---|---|---|---|---|")
    for name, (fn, pose_net) in variants.items():
        tot, pho, con, pr, sr = [], [], [], [], []
        for i in range(len(triplets)):
            b = data.batch([i])
            with torch.no_grad():
                d = fn(i)
                wd = median_scaled(d)
                if pose_net is None:
                    unit = float(np.median(gt_depth(i).numpy()))
                    motion = true_motion(i, unit)
                elif pose_net == "pnp":
                    motion, ok = pnp_motion(wd, b)
                    if not bool(ok.all()):
                        continue
                else:
                    motion = predict_poses(pose_net, network_input(b, cfg))
                terms = view_synthesis_losses([wd], [1.0 / wd], motion, b, cfg)
            tot.append(float(terms.total))
            pho.append(terms.photometric)
            con.append(terms.consistency)
            a, s = score(d[0, 0].numpy(), gts[i])
            pr.append(a)
            sr.append(s)
        rho = f"{np.mean(pr):.3f} / {np.mean(sr):.3f}" if np.all(np.isfinite(pr)) else "-"
        print(f"| {name} | {np.mean(tot):.4f} | {np.mean(pho):.4f} | {np.mean(con):.4f} | {rho} | "
              f"{len(tot)} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
