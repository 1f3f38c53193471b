#!/usr/bin/env bash
# Makes the shipped checkpoints uwdepth/refine/weights/{fused,rgb,prior}.pt from scratch on a
# 2-core CPU machine (one thread per run; the three runs use identical data, steps, batch, seed,
# optimiser and schedule, so the ablations are "trained the same way").
#
#   LOSS="ssi=30 grad=15" EPOCHS=40 SURVEY=1 COORDS=1 ROLL=0.5:30 bash refine/weights/train_default.sh
#       # the recipe of the shipped files (refine/weights/README.md): data, all three runs, ship
#   bash refine/weights/train_default.sh            # data + all three runs of the 1x recipe, into runs/
#   VARIANTS="fused" bash refine/weights/train_default.sh
#   INAIR=path/to/inair VAL=path/to/flsea_dev bash refine/weights/train_default.sh   # other data folders
#   EPOCHS=18 KEEP=3 SHIP=0 TAG=_x3 VARIANTS=fused bash refine/weights/train_default.sh
#       # 3x the steps (the cosine schedule over all of them) into runs/fused_x3, a snapshot every
#       # 3 epochs (learning curve), nothing copied into refine/weights
#   SURVEY=1 ...   # also train on 6000 renders of the "survey" camera layout (issue 11)
#   COORDS=1 ...   # the network also gets each pixel's row and column (ModelConfig.coords)
#   LOSS="l2=0 silog=0.8" ...   # override Eq. 11 weights (each NAME=W becomes --loss-weight NAME=W)
#   ARCH="--rgb-width 1.25 --decoder-channels 128,96,64,48" ...   # other network sizes (issue 11)
#   MORE=1 ...     # twice as many renders again, new seeds, same mix (with SURVEY=1: 26 100 in all)
#   LOWRES=120x160:81 EPOCHS=91 ...   # the first 81 epochs on 120x160 crops (--low-res; ~2.7x
#       # faster steps), the last 10 at 240x320, one schedule (issue 11's progressive resizing)
#   EMA=0.998,0.9995 ...   # also write weight averages RUN/ema_<decay>.pt (--ema; issue 11)
#   CAMERA=0.5 ...   # half of the samples also get defocus/motion blur and JPEG (--camera-aug; issue 11)
#   ROLL=0.5:90 ...  # half of the samples rolled about the optical axis by up to +-90 deg (--roll; issue 11)
#   FACING=1 ...   # also train on 1800 renders of cameras level with or looking up at walls and
#       # canyon sides (simulate --mode facing: depth that does not follow the row; issue 11)
#
# Training data: uwprior.synth renderings only (procedural seabed scenes in linear and sRGB
# encoding, plus in-air RGB-D frames rendered in water). FLSea (flsea_dev) is scored after every
# epoch for the log only; it is never trained on, and the last epoch is shipped (no selection).
# Recipes and budgets are chosen on the synthetic validation folders of `python
# bench/make_val_sets.py` (runs/data/val_tum2, runs/data/val_murky: scene kinds / water not
# trained on), scored with bench/learning_curve.py (refine/weights/README.md).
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
SEED=${SEED:-0}
TAG=${TAG:-}
KEEP=${KEEP:-0}
SHIP=${SHIP:-1}
SURVEY=${SURVEY:-0}
COORDS=${COORDS:-0}
LOSS=${LOSS:-}
MORE=${MORE:-0}
ARCH=${ARCH:-}
LOWRES=${LOWRES:-}
EMA=${EMA:-}
CAMERA=${CAMERA:-}
ROLL=${ROLL:-}
FACING=${FACING:-0}
EXTRA=$([ "$COORDS" = 1 ] && echo --coords || true)
EXTRA="$EXTRA $ARCH"
[ -n "$LOWRES" ] && EXTRA="$EXTRA --low-res $LOWRES"
[ -n "$EMA" ] && EXTRA="$EXTRA --ema $EMA"
[ -n "$CAMERA" ] && EXTRA="$EXTRA --camera-aug $CAMERA"
[ -n "$ROLL" ] && EXTRA="$EXTRA --roll $ROLL"
for w in $LOSS; do EXTRA="$EXTRA --loss-weight $w"; done
SURVEY_PY=$([ "$SURVEY" = 1 ] && echo True || echo False)
MORE_PY=$([ "$MORE" = 1 ] && echo True || echo False)
FACING_PY=$([ "$FACING" = 1 ] && echo True || echo False)
export OMP_NUM_THREADS=1 NUMBA_NUM_THREADS=1

python - <<PY
from pathlib import Path
from uwprior import synth
jobs = [("proc_lin", dict(kind="procedural", n=1200, seed=1, encoding="linear")),
        ("proc_srgb", dict(kind="procedural", n=1200, seed=2, encoding="srgb")),
        ("rgbd_nyu", dict(kind="rgbd", n=250, seed=3, encoding="srgb", rgbd_dir="$INAIR/nyu2_test50")),
        ("rgbd_slam", dict(kind="rgbd", n=50, seed=4, encoding="srgb", rgbd_dir="$INAIR/slambook_seq5"))]
if $SURVEY_PY:
    jobs += [("survey_lin", dict(kind="procedural", n=3000, seed=11, encoding="linear", mode="survey", views_per_scene=2)),
             ("survey_srgb", dict(kind="procedural", n=3000, seed=12, encoding="srgb", mode="survey", views_per_scene=2))]
if $FACING_PY:  # two views per scene, as the survey renders
    jobs += [("facing_wall_lin", dict(kind="procedural", n=600, seed=31, encoding="linear", mode="facing", scene_kind="wall", views_per_scene=2)),
             ("facing_canyon_srgb", dict(kind="procedural", n=600, seed=32, encoding="srgb", mode="facing", scene_kind="canyon", views_per_scene=2)),
             ("facing_wall_srgb", dict(kind="procedural", n=300, seed=33, encoding="srgb", mode="facing", scene_kind="wall", views_per_scene=2)),
             ("facing_canyon_lin", dict(kind="procedural", n=300, seed=34, encoding="linear", mode="facing", scene_kind="canyon", views_per_scene=2))]
if $MORE_PY:  # the same kinds of render at twice the count, seeds no other render uses
    jobs += [(n + "_b", dict(kw, n=2 * kw["n"], seed=kw["seed"] + 20)) for n, kw in list(jobs)]
for name, kw in jobs:
    if not (Path("$DATA") / name / "dataset.json").is_file():
        synth.write_dataset(f"$DATA/{name}", size=(240, 320), water="random", overwrite=True, **kw)
PY

TRAIN=$DATA/proc_lin,$DATA/proc_srgb,$DATA/rgbd_nyu,$DATA/rgbd_slam
[ "$SURVEY" = 1 ] && TRAIN=$TRAIN,$DATA/survey_lin,$DATA/survey_srgb
[ "$FACING" = 1 ] && TRAIN=$TRAIN,$DATA/facing_wall_lin,$DATA/facing_canyon_srgb,$DATA/facing_wall_srgb,$DATA/facing_canyon_lin
if [ "$MORE" = 1 ]; then
    for d in proc_lin proc_srgb rgbd_nyu rgbd_slam; do TRAIN=$TRAIN,$DATA/${d}_b; done
    [ "$SURVEY" = 1 ] && TRAIN=$TRAIN,$DATA/survey_lin_b,$DATA/survey_srgb_b
fi
for v in $VARIANTS; do
    RUN=$RUNS/$v$TAG
    RESUME=""
    [ -f "$RUN/last.pt" ] && RESUME="--resume"
    uwdepth train --data "$TRAIN" --val "$VAL" --out "$RUN" --variant "$v" \
        --epochs "$EPOCHS" --steps-per-epoch "$STEPS" --batch "$BATCH" --lr "$LR" \
        --seed "$SEED" --threads 1 --keep-every "$KEEP" --no-progress $EXTRA $RESUME
    [ "$SHIP" = 1 ] || continue
    python - <<PY
# ship the weights as float16 (half the size; the loader converts back to float32)
from uwdepth.refine.model import load_model, save_checkpoint, read_checkpoint
m, _ = load_model("$RUN/model.pt")
trained = read_checkpoint("$RUN/model.pt").get("trained", {})
save_checkpoint("refine/weights/$v.pt", m, half=True, extra={"trained": trained})
PY
done
