"""Physics priors vs the shipped network on rendered videos, and whether the priors' agreement tells which is right (prints numbers).

    python bench/bench_video_priors.py                                # seeds 500 (the reported videos)
    python bench/bench_video_priors.py --seeds 600,610,620,630 --frames 20

Issue 13 asks for depth adapted to a user's own video without ground truth. On the forward wall in
turbid water (seed 501) the shipped ``fused`` network is weak while the physics priors that need no
training are not, so a prior could be a target for adaptation -- if something without ground truth
told the videos where it is the better one. For each seed S the sequences ``bench/bench_adapt.py``
renders (canyon S, wall S + 1, rocks S + 2; ``uwdepth simulate --sequence``, 240x320, random water
and effects) in both camera modes (forward, lateral), this scores, per frame, the Pearson ρ against
the rendered z-depth <= 20 m (:func:`uwprior.metrics.evaluate_depth`; mean over frames) of the
shipped ``fused`` network and of the priors ``ulad`` (AIS, ULAD-Depth Eq. 3), ``udcp``, ``mip`` and
``dcp``, and two statistics a user could compute: the Pearson ρ between the ``ulad`` and ``udcp``
depth maps (two independent physics readings; all pixels) and between ``fused`` and ``ulad``.
The summary counts the videos where a prior beats the network and asks whether the videos where
the priors agree with each other are the ones where they are right.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import tempfile

import numpy as np

MAX_DEPTH = 20.0
PRIORS = ("ulad", "udcp", "mip", "dcp")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="500", help="comma-separated base seeds (canyon S, wall S+1, rocks S+2)")
    ap.add_argument("--frames", type=int, default=40, help="frames per sequence (default 40)")
    ap.add_argument("--modes", default="forward,lateral", help="camera modes (default forward,lateral)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    ap.add_argument("--work", default=None, help="folder for the rendered sequences (reused when present)")
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(args.threads)
    import uwprior
    from uwdepth.refine.infer import Predictor
    from uwprior.io import open_dataset
    from uwprior.metrics import evaluate_depth, pearson
    from uwprior.synth import write_dataset

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_video_priors_"))
    net = Predictor(None)
    rows = []
    for base in (int(s) for s in args.seeds.split(",")):
        for i, kind in enumerate(("canyon", "wall", "rocks")):
            for mode in (m.strip() for m in args.modes.split(",")):
                seed = base + i
                folder = work / (f"{kind}_{seed}" + ("" if mode == "forward" else f"_{mode}"))
                if not (folder / "dataset.json").is_file():
                    write_dataset(folder, kind="sequence", n=args.frames, seed=seed, size=(240, 320),
                                  scene_kind=kind, mode=mode, overwrite=True)
                ds = open_dataset(folder)
                if len(ds.stems) != args.frames:
                    # a folder an earlier run rendered with other options: refused, not scored
                    raise SystemExit(f"{folder}: rendered earlier with {len(ds.stems)} frames"
                                     f"; give another --work folder")
                water = json.loads((folder / "dataset.json").read_text()).get("water", {}).get("name", "?")
                score = {m: [] for m in ("fused", *PRIORS)}
                agree_pp, agree_np = [], []
                for stem in ds.stems:
                    s = ds.load(stem)
                    maps = {"fused": net.relative(s.rgb)}
                    maps.update({p: np.asarray(uwprior.estimate(s.rgb, p).depth) for p in PRIORS})
                    for m, d in maps.items():
                        score[m].append(evaluate_depth(d, s.depth, max_depth=MAX_DEPTH)["pearson"])
                    agree_pp.append(pearson(maps["ulad"], maps["udcp"]))
                    agree_np.append(pearson(maps["fused"], maps["ulad"]))
                row = {"video": folder.name, "water": water, **{m: float(np.mean(v)) for m, v in score.items()},
                       "ulad~udcp": float(np.mean(agree_pp)), "fused~ulad": float(np.mean(agree_np))}
                rows.append(row)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)

    print(f"\n| video | water | fused | {' | '.join(PRIORS)} | ulad~udcp | fused~ulad |")
    print("|---|---|" + "---|" * (len(PRIORS) + 3))
    for r in rows:
        print(f"| {r['video']} | {r['water']} | {r['fused']:.3f} | "
              + " | ".join(f"{r[p]:.3f}" for p in PRIORS) + f" | {r['ulad~udcp']:.3f} | {r['fused~ulad']:.3f} |")
    n = len(rows)
    print(f"\nmean Pearson over {n} videos: fused {np.mean([r['fused'] for r in rows]):.3f}, "
          + ", ".join(f"{p} {np.mean([r[p] for r in rows]):.3f}" for p in PRIORS))
    for p in PRIORS:
        win = [r["video"] for r in rows if r[p] > r["fused"]]
        print(f"{p} beats fused on {len(win)} / {n}" + (f": {', '.join(win)}" if win else ""))
    agree = np.array([r["ulad~udcp"] for r in rows])
    right = np.array([r["ulad"] for r in rows])
    hi = agree >= 0.9
    if hi.any() and (~hi).any():
        print(f"ulad's Pearson where ulad~udcp >= 0.9 ({hi.sum()} videos): mean {right[hi].mean():.3f}, "
              f"min {right[hi].min():.3f}; elsewhere ({(~hi).sum()}): mean {right[~hi].mean():.3f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
