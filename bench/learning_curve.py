"""Score a training run's snapshots on several dataset folders: the learning curve of issue 11.

    python bench/learning_curve.py runs/fused_x3 [runs/fused_survey_x3 ...] \
        --data ../shared/data/underwater/flsea_dev,runs/data/val_tum2,runs/sparse_data/val \
        [--extra refine/weights/fused.pt] [--out runs/curve.json]

For every ``RUN/epoch_*.pt`` (``uwdepth train --keep-every``) and ``RUN/model.pt`` (and every
``--extra`` checkpoint) prints the mean per-image abs_rel and Spearman rho after per-image
least-squares scale + shift alignment (the protocol of ``uwdepth evaluate --align lstsq``) on
each folder, plus the image-row baseline for reference, and the training step of the snapshot.
Depth is relative (larger = farther); ground truth in metres, every valid pixel scored.
Single-threaded (``OMP_NUM_THREADS=1``), so it can run beside a training run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", help="run folders of uwdepth train")
    ap.add_argument("--data", required=True, help="comma-separated dataset folders to score on")
    ap.add_argument("--extra", default="", help="comma-separated further checkpoints (e.g. the shipped one)")
    ap.add_argument("--max-images", type=int, default=60, help="score at most this many images per folder")
    ap.add_argument("--max-depth", type=float, default=None, help="score only ground truth up to this (m)")
    ap.add_argument("--out", default=None, help="also write the numbers as JSON")
    a = ap.parse_args(argv)

    import torch

    from uwdepth.refine.model import load_model, read_checkpoint
    from uwprior.evaluation import BaselineMethod, evaluate

    torch.set_num_threads(1)
    folders = [d for d in a.data.split(",") if d]
    ckpts = []
    for run in a.runs:
        ckpts += sorted(Path(run).glob("epoch_*.pt"))
        if (Path(run) / "model.pt").is_file():
            ckpts.append(Path(run) / "model.pt")
    ckpts += [Path(p) for p in a.extra.split(",") if p]
    rows = []
    base = {}
    for d in folders:
        r = evaluate(d, {"row": BaselineMethod("row")}, align="lstsq", max_images=a.max_images,
                     max_depth=a.max_depth, on_invalid="skip")
        base[d] = r.mean("row")
    print("checkpoint step " + " ".join(f"{Path(d).name}:abs_rel/rho" for d in folders))
    print("row-baseline - " + " ".join(f"{base[d]['abs_rel']:.3f}/{base[d]['spearman']:.3f}" for d in folders),
          flush=True)
    for ck in ckpts:
        net, _ = load_model(ck)
        net.eval()
        step = read_checkpoint(ck).get("trained", {}).get("steps", "?")
        scores = {}
        for d in folders:
            r = evaluate(d, {"net": net.infer}, align="lstsq", max_images=a.max_images, max_depth=a.max_depth,
                         on_invalid="skip")
            m = r.mean("net")
            scores[d] = {"abs_rel": m["abs_rel"], "spearman": m["spearman"], "n": r.n_images}
        rows.append({"checkpoint": str(ck), "step": step, "scores": scores})
        print(f"{ck} {step} " + " ".join(f"{scores[d]['abs_rel']:.3f}/{scores[d]['spearman']:.3f}"
                                        for d in folders), flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"baseline_row": base, "checkpoints": rows,
                                           "command": " ".join(sys.argv)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
