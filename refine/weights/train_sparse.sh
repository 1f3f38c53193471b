#!/usr/bin/env bash
# Makes the shipped sparse-completion checkpoint uwdepth/refine/weights/sparse.pt from scratch on
# a CPU (one thread). Data: procedural renderings only (bench/sparse_data.py); the checkpoint is
# chosen on held-out scene kinds and waters (canyon, wall, pilings in Jerlov III, 7C, 9C), never
# on real frames.
#
#   bash refine/weights/train_sparse.sh            # data + training, into runs/
set -euo pipefail
cd "$(dirname "$0")/../.."
RUNS=${RUNS:-runs}
STEPS=${STEPS:-1500}
SEED=${SEED:-0}
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1 OMP_WAIT_POLICY=PASSIVE
PY=${PY:-python}
$PY bench/sparse_data.py --out "$RUNS/sparse_data"
$PY - <<PY
import glob, torch
torch.set_num_threads(1)
from uwdepth.refine.completion import train_completion, load_completion, save_completion
train = sorted(glob.glob("$RUNS/sparse_data/train/*"))
val = sorted(glob.glob("$RUNS/sparse_data/val/*"))
res = train_completion(train, val, "$RUNS/sparse_s$SEED", steps=$STEPS, batch=8, lr=1e-3, seed=$SEED,
                       eval_every=250, resume=True, progress=False)
print(res)
PY
echo "best checkpoint: $RUNS/sparse_s$SEED/best.pt (copy to refine/weights/sparse.pt to ship, float16:"
echo "  python -c 'from uwdepth.refine.completion import *; save_completion(\"refine/weights/sparse.pt\", load_completion(\"$RUNS/sparse_s$SEED/best.pt\"), half=True)')"
