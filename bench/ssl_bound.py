"""What the self-supervised DepthNet could reach with ground truth: a supervised upper bound.

Trains the *same* DepthNet (architecture, size, steps, lr schedule, flips) as
``bench/ssl_ablation.py`` on the same rendered training sequences, but with the renderer's
ground-truth depth and the scale-invariant log loss (SILog, Eigen et al. 2014, lambda 0.85)
instead of the video objective, and scores it on the same held-out frames with the same metrics (BatchNorm statistics
recomputed over 256 training frames first, as the SSL runs do: ``TrainConfig.precise_bn``;
``--precise-bn 0`` scores with the running averages instead).
If this model does not reach a rho target, no self-supervised objective with this network, data
and step budget will: the gap between the two rows is what the video objective loses.

    OMP_NUM_THREADS=1 python bench/ssl_bound.py --out /tmp/ssl_bound --train-seqs 10

Prints one table row and writes ``results.json`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwprior.io import parse_size
from uwprior.metrics import SILOG_LAMBDA

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ssl_ablation import COLUMNS, render, score  # noqa: E402


def _silog(pred: torch.Tensor, gt: torch.Tensor, lam: float = SILOG_LAMBDA) -> torch.Tensor:
    valid = gt > 0
    d = torch.log(pred[valid]) - torch.log(gt[valid])
    return torch.sqrt((d ** 2).mean() - lam * d.mean() ** 2 + 1e-8)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--size", default="96x128")
    p.add_argument("--train-seqs", type=int, default=10)
    p.add_argument("--train-frames", type=int, default=30)
    p.add_argument("--test-seqs", type=int, default=8)
    p.add_argument("--test-frames", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--precise-bn", type=int, default=256,
                   help="training frames for the scored model's BatchNorm statistics (0: the running averages)")
    args = p.parse_args(argv)

    from uwdepth.refine.ssl import SSLDepth
    from uwdepth.refine.ssl.data import _resize
    from uwdepth.refine.ssl.nets import DepthNet, DepthNetConfig, ModelConfig, disp_to_depth
    from uwdepth.refine.ssl.train import TrainConfig, lr_at, precise_bn

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    h, w = parse_size(args.size)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    train_data = render(range(args.train_seqs), args.train_frames, (128, 160))
    test = render(range(1000, 1000 + args.test_seqs), args.test_frames, (128, 160))
    x = np.stack([_resize(f, (h, w)) for _, fr, _, _ in train_data for f in fr]).transpose(0, 3, 1, 2)
    # nearest-neighbour depth resize keeps 0 = invalid from bleeding into valid pixels
    import cv2
    y = np.stack([cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
                  for _, _, _, ds in train_data for d in ds])[:, None]
    x, y = torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(y)
    print(f"data: {len(x)} frames from {args.train_seqs} sequences; {time.time() - t0:.0f} s", flush=True)

    cfg = TrainConfig(height=h, width=w, steps=args.steps, lr=args.lr, lr_schedule="step", seed=args.seed,
                      precise_bn=args.precise_bn,
                      model=ModelConfig(depth=DepthNetConfig(scales=4, init_depth=3.0)))
    net = DepthNet(cfg.model.depth)
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    rng = np.random.default_rng(args.seed)

    class _Frames:  # the training frames in the shape precise_bn reads (item["raw"][1])
        def __len__(self):
            return len(x)

        def __getitem__(self, j):
            return {"raw": x[j].expand(3, -1, -1, -1)}

    def evaluated():  # as the SSL runs: BatchNorm statistics recomputed over training frames
        return SSLDepth(precise_bn(net, _Frames(), cfg), cfg)

    t = time.time()
    traj = []
    for step in range(args.steps):
        for g in opt.param_groups:
            g["lr"] = lr_at(cfg, step)
        idx = rng.integers(0, len(x), args.batch_size)
        xb, yb = x[idx], y[idx]
        flip = torch.from_numpy(rng.random(args.batch_size) < 0.5).view(-1, 1, 1, 1)
        xb, yb = torch.where(flip, xb.flip(-1), xb), torch.where(flip, yb.flip(-1), yb)
        c = cfg.model.depth
        loss = 0.0
        for s, disp in enumerate(net(xb)):
            d = disp_to_depth(F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False),
                              min_depth=c.min_depth, max_depth=c.max_depth)
            loss = loss + _silog(d, yb) / c.scales
        opt.zero_grad()
        loss.backward()
        opt.step()
        if (step + 1) % 250 == 0:
            r = score(evaluated(), test)
            traj.append({"step": step + 1, "pearson": r["pearson"], "abs_rel": r["abs_rel"]})
            print(f"  step {step + 1}: loss {float(loss.detach()):.3f} rho {r['pearson']:.3f} abs_rel {r['abs_rel']:.3f}",
                  flush=True)
    secs = time.time() - t
    r = score(evaluated(), test) | {"train_seconds": secs, "steps": args.steps, "trajectory": traj}
    (out / "results.json").write_text(json.dumps({"args": vars(args), "result": r}, indent=1))
    print(f"| supervised DepthNet bound ({args.train_seqs} seqs, {args.steps} steps) | "
          + " | ".join(f"{r[k]:.3f}" for k in COLUMNS) + f" | {secs:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
