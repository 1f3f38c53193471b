#!/usr/bin/env bash
# Makes the shipped checkpoints uwdepth/refine/weights/{fused,rgb,prior}.pt from scratch on a
# 2-core CPU machine (one thread per run; the three runs use identical data, steps, batch, seed,
# optimiser and schedule, so the ablations are "trained the same way").
#
#   bash refine/weights/train_default.sh            # data + all three runs, into runs/
#   VARIANTS="fused" bash refine/weights/train_default.sh
#   INAIR=path/to/inair VAL=path/to/flsea_dev bash refine/weights/train_default.sh   # other data folders
#
# Training data: uwprior.synth renderings only (procedural seabed scenes in linear and sRGB
# encoding, plus in-air RGB-D frames rendered in water). FLSea (flsea_dev) is scored after every
# epoch for the log only; it is never trained on, and the last epoch is shipped (no selection).
set -euo pipefail
cd "$(dirname "$0")/../.."
RUNS=${RUNS:-runs}
DATA=$RUNS/data
# Data outside the repository: relative to the repository root (the `cd` above), or set these.
INAIR=${INAIR:-../shared/data/inair}
VAL=${VAL:-../shared/data/underwater/flsea_dev}
VARIANTS=${VARIANTS:-"fused rgb prior"}
EPOCHS=${EPOCHS:-6}
STEPS=${STEPS:-150}
BATCH=${BATCH:-8}
LR=${LR:-5e-4}
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1

python - <<PY
from pathlib import Path
from uwprior import synth
jobs = [("proc_lin", dict(kind="procedural", n=1200, seed=1, encoding="linear")),
        ("proc_srgb", dict(kind="procedural", n=1200, seed=2, encoding="srgb")),
        ("rgbd_nyu", dict(kind="rgbd", n=250, seed=3, encoding="srgb", rgbd_dir="$INAIR/nyu2_test50")),
        ("rgbd_slam", dict(kind="rgbd", n=50, seed=4, encoding="srgb", rgbd_dir="$INAIR/slambook_seq5"))]
for name, kw in jobs:
    if not (Path("$DATA") / name / "dataset.json").is_file():
        synth.write_dataset(f"$DATA/{name}", size=(240, 320), water="random", overwrite=True, **kw)
PY

TRAIN=$DATA/proc_lin,$DATA/proc_srgb,$DATA/rgbd_nyu,$DATA/rgbd_slam
for v in $VARIANTS; do
    RESUME=""
    [ -f "$RUNS/$v/last.pt" ] && RESUME="--resume"
    uwdepth train --data "$TRAIN" --val "$VAL" --out "$RUNS/$v" --variant "$v" \
        --epochs "$EPOCHS" --steps-per-epoch "$STEPS" --batch "$BATCH" --lr "$LR" \
        --seed 0 --threads 1 --no-progress $RESUME
    python - <<PY
# ship the weights as float16 (half the size; the loader converts back to float32)
from uwdepth.refine.model import load_model, save_checkpoint, read_checkpoint
m, _ = load_model("$RUNS/$v/model.pt")
trained = read_checkpoint("$RUNS/$v/model.pt").get("trained", {})
save_checkpoint("refine/weights/$v.pt", m, half=True, extra={"trained": trained})
PY
done
