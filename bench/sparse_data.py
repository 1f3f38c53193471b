"""Render the synthetic data of the learned sparse-completion variant (train and held-out val).

    python bench/sparse_data.py --out runs/sparse_data [--per-combo 40] [--val-per-combo 8]

Training: procedural scene kinds rocks, boulders, reef, flat, wreck in Jerlov waters I, IA, IB,
II, 1C, 3C, 5C (linear and sRGB encodings alternating). Validation, for choosing checkpoints and
settings: the kinds canyon, wall, pilings in waters III, 7C, 9C, which training never sees.
Everything is seeded; rerunning skips folders that exist.
"""

from __future__ import annotations

import argparse
from pathlib import Path

TRAIN_KINDS = ("rocks", "boulders", "reef", "flat", "wreck")
TRAIN_WATERS = ("I", "IA", "IB", "II", "1C", "3C", "5C")
VAL_KINDS = ("canyon", "wall", "pilings")
VAL_WATERS = ("III", "7C", "9C")


def main() -> None:
    from uwprior import synth

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/sparse_data")
    ap.add_argument("--per-combo", type=int, default=40)
    ap.add_argument("--val-per-combo", type=int, default=8)
    a = ap.parse_args()
    out = Path(a.out)
    jobs = []
    seed = 100
    for split, kinds, waters, n in (("val", VAL_KINDS, VAL_WATERS, a.val_per_combo),
                                    ("train", TRAIN_KINDS, TRAIN_WATERS, a.per_combo)):
        for kind in kinds:
            for water in waters:
                seed += 1
                enc = "srgb" if seed % 2 else "linear"
                jobs.append((out / split / f"{kind}_{water}", dict(n=n, seed=seed, scene_kind=kind,
                                                                     water=water, encoding=enc)))
    for folder, kw in jobs:
        if (folder / "dataset.json").is_file():
            continue
        synth.write_dataset(folder, size=(240, 320), transmission=False, overwrite=True, **kw)
        print("wrote", folder, flush=True)


if __name__ == "__main__":
    main()
