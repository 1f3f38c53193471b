"""``uwdepth adapt``: fine-tune the shipped network on the user's own video, without ground truth.

The shipped ``fused`` network (both encoders, fusion, decoder) is trained further on the frames
with the self-supervised objective of Yang et al. 2022 (PoseNet alongside) plus a keep-close term
to its own original predictions (:mod:`uwdepth.refine.ssl.adapt`). Writes into ``--out RUN``:
``model.pt`` (for ``uwdepth predict --model RUN/model.pt``; output relative depth in [1e-4, 1],
larger = farther, like the shipped model; the weights averaged over the last ~10 steps,
``--average``), ``checkpoint.pt`` (the last step's weights + PoseNet and optimiser, for
``--resume``), ``config.json`` and ``log.jsonl`` (loss terms every 10 steps).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ._args import add_frames_source, nonneg_float, nonneg_int, positive_float, positive_int, size_hw

HELP = "fine-tune the shipped network on your own video, self-supervised (no ground truth)"

#: default --keep-close (the same as uwdepth.refine.ssl.adapt.DEFAULT_KEEP_CLOSE, kept here so that
#: building the parser does not import torch)
DEFAULT_KEEP_CLOSE = 1.0
#: default --geometry (uwdepth.refine.ssl.adapt.DEFAULT_GEOMETRY, likewise)
DEFAULT_GEOMETRY = 0.0
#: default --geometry-parallax (uwdepth.refine.ssl.adapt.GEOMETRY_PARALLAX, likewise)
GEOMETRY_PARALLAX = 0.0
#: default --geometry-far (uwdepth.refine.ssl.adapt.GEOMETRY_FAR, likewise)
GEOMETRY_FAR = 1.0
#: default --geometry-flow (uwdepth.refine.ssl.adapt.GEOMETRY_FLOW, likewise)
GEOMETRY_FLOW = "medium"
#: --geometry-mode choices and default (uwdepth.refine.ssl.adapt.GEOMETRY_MODES, GEOMETRY_MODE, likewise)
GEOMETRY_MODES = ("shape", "order")
GEOMETRY_MODE = "shape"
#: default --average (uwdepth.refine.ssl.adapt.DEFAULT_AVERAGE, likewise)
DEFAULT_AVERAGE = 0.9
#: horizontal field of view assumed when neither --intrinsics nor dataset.json gives the camera
DEFAULT_FOV_DEG = 60.0



def add_arguments(p) -> None:
    add_frames_source(p, intrinsics_help="default: dataset.json's, else a "
                                         f"{DEFAULT_FOV_DEG:g} degree horizontal field of view, centred")
    p.add_argument("--base", default="shipped:fused", metavar="WEIGHTS",
                   help="network to start from: shipped:fused (default), shipped:rgb, or a checkpoint path")
    p.add_argument("--keep-close", type=nonneg_float, default=DEFAULT_KEEP_CLOSE, metavar="W",
                   help="weight of the term tying the network to its starting predictions "
                        f"(mean |log D - log D_ref| after a median scale; default {DEFAULT_KEEP_CLOSE:g})")
    p.add_argument("--average", type=nonneg_float, default=DEFAULT_AVERAGE, metavar="DECAY",
                   help="RUN/model.pt holds a moving average of the weights with this decay, in [0, 1) "
                        f"(cancels Adam's step-to-step jitter; 0: the last step's; default {DEFAULT_AVERAGE:g})")
    p.add_argument("--stride", type=positive_int, default=1, help="keep every N-th frame (default 1)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="at most this many frames (after --stride)")
    p.add_argument("--size", type=size_hw, default=None,
                   help="adaptation size HxW, multiples of 8 (default: the network's own input size, 240x320)")
    p.add_argument("--steps", type=positive_int, default=1000, help="optimiser steps (default 1000)")
    p.add_argument("--time-limit", type=positive_float, default=None, metavar="MIN",
                   help="stop (after saving) once this many minutes have passed since the command started "
                        "(flow and priors included)")
    p.add_argument("--batch-size", type=positive_int, default=4, help="frame triplets per step (default 4)")
    p.add_argument("--lr", type=positive_float, default=5e-5,
                   help="Adam learning rate of the depth network (default 5e-5)")
    p.add_argument("--poses", choices=("posenet", "pnp"), default="posenet",
                   help="camera motion between frames: posenet (trained alongside, Yang et al. 2022; default) or "
                        "pnp (PnP of the current depth against the optical flow, every step)")
    p.add_argument("--geometry", type=nonneg_float, default=DEFAULT_GEOMETRY, metavar="W",
                   help="weight of a term pulling the depth towards what the video's own two-view geometry "
                        "triangulates (essential matrix from the optical flow); default 0: off; 10 gains "
                        "where the video has much parallax and the network is weak: docs/adaptation-experiments.md")
    p.add_argument("--geometry-gap", type=positive_int, default=2, metavar="N",
                   help="frames between a frame and the two it is triangulated against (default 2)")
    p.add_argument("--geometry-parallax", type=nonneg_float, default=GEOMETRY_PARALLAX, metavar="DEG",
                   help=f"in the geometry term, pixels whose two rays meet at less than about this angle "
                        f"weigh less (their depth is less certain); 0: all alike (default {GEOMETRY_PARALLAX:g}; "
                        f"5 was measured and not better: docs/adaptation-experiments.md)")
    p.add_argument("--geometry-far", type=positive_float, default=GEOMETRY_FAR, metavar="Q",
                   help="in the geometry term, drop each frame's triangulated pixels beyond this quantile of its "
                        f"triangulated depth (far targets are often too near); 1: keep all (default {GEOMETRY_FAR:g}; "
                        "0.75 was measured and not better: docs/adaptation-experiments.md)")
    from uwprior.metrics import DIS_PRESETS  # numpy only: cheap at parser build

    p.add_argument("--geometry-flow", choices=DIS_PRESETS, default=GEOMETRY_FLOW,
                   help="DIS optical-flow preset the geometry targets are triangulated from: medium (default) "
                        "or full (down to full resolution, ~3x the flow time; docs/adaptation-experiments.md)")
    p.add_argument("--geometry-mode", choices=GEOMETRY_MODES, default=GEOMETRY_MODE,
                   help="what the geometry term asks: the targets' log depth up to a scale (shape, default) or only "
                        "the depth order of pixel pairs whose targets differ by over 10%% (order; docs/adaptation-experiments.md)")
    p.add_argument("--pose-lr", type=positive_float, default=1e-4, help="Adam learning rate of PoseNet (default 1e-4)")
    p.add_argument("--pose-warmup", type=nonneg_int, default=50, metavar="N",
                   help="first N steps train PoseNet only, against the starting network's depth (default 50)")
    p.add_argument("--lr-warmup", type=nonneg_int, default=20, metavar="N",
                   help="the depth network's lr rises linearly over its first N steps (default 20)")
    p.add_argument("--lambda-s", type=nonneg_float, default=1e-3, help="edge-aware smoothness weight (default 1e-3)")
    p.add_argument("--lambda-c", type=nonneg_float, default=0.05, help="depth/flow consistency weight (default 0.05)")
    p.add_argument("--no-consistency", action="store_true", help="drop the depth/flow consistency term and mask M")
    p.add_argument("--no-gradient", action="store_true", help="drop the Sobel gradient term")
    p.add_argument("--flow", choices=("dis", "farneback"), default="dis", help="OpenCV optical flow (default dis)")
    p.add_argument("--seed", type=int, default=0, help="seed of PoseNet's initialisation and the batches (default 0)")
    p.add_argument("--save-every", type=positive_int, default=100, help="checkpoint every N steps (default 100)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--resume", action="store_true", help="continue RUN/checkpoint.pt")
    p.add_argument("--overwrite", action="store_true", help="start afresh in an existing RUN folder")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def _dataset_kind(root) -> str | None:
    """The ``kind`` a frame folder's ``dataset.json`` states (``uwdepth simulate``), or None."""
    import json

    try:
        return json.loads((Path(root) / "dataset.json").read_text()).get("kind")
    except (OSError, ValueError, AttributeError, TypeError):
        return None


def run(args) -> int:
    import time
    from pathlib import Path

    t_start = time.time()
    from uwprior.errors import InputError

    out = Path(args.out)
    if args.resume and args.overwrite:
        raise InputError("--resume and --overwrite exclude each other")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    from uwdepth.refine.runs import LOCK

    if not args.resume and not args.overwrite and out.is_dir() and any(p.name != LOCK for p in out.iterdir()):
        raise InputError(f"{out}: holds files already (pass --resume to continue or --overwrite to restart)")
    if args.resume and not (out / "checkpoint.pt").is_file():
        raise InputError(f"{out / 'checkpoint.pt'}: nothing to resume")

    from dataclasses import replace

    import torch
    from tqdm import tqdm

    from uwdepth.refine.ssl.adapt import (GEOMETRY_MIN_VIDEO_COVER, SIZE_MULTIPLE, AdaptConfig, AdaptData, adapt,
                                          load_base)
    from uwdepth.refine.ssl.data import TripletSet, check_memory, load_sequences

    torch.set_num_threads(args.threads)
    h, w = args.size if args.size is not None else (None, None)
    cfg = AdaptConfig(height=h, width=w, batch_size=args.batch_size, steps=args.steps, lr=args.lr,
                      pose_lr=args.pose_lr, seed=args.seed, stride=args.stride, keep_close=args.keep_close,
                      pose_warmup=args.pose_warmup, lr_warmup=args.lr_warmup,
                      consistency=not args.no_consistency, gradient=not args.no_gradient, lambda_s=args.lambda_s, lambda_c=args.lambda_c,
                      flow_method=args.flow, save_every=args.save_every, base=args.base, poses=args.poses,
                      geometry=args.geometry, geometry_gap=args.geometry_gap,
                      geometry_parallax=args.geometry_parallax, geometry_far=args.geometry_far,
                      geometry_flow=args.geometry_flow, geometry_mode=args.geometry_mode, average=args.average)
    base = load_base(cfg.base)  # a bad --base fails before the frames are read
    if args.resume:  # a broken checkpoint fails now, not after the flow and the priors
        from uwdepth.refine.runs import read_checkpoint

        read_checkpoint(out / "checkpoint.pt")
    if cfg.height is None:
        h, w = (int(v) for v in base.config.input_size)
        cfg = replace(cfg, height=h, width=w)  # checked like --size
    seqs = load_sequences(video=args.video, frames=args.frames, intrinsics=args.intrinsics,
                          stride=args.stride, max_frames=args.max_frames, fallback_fov=DEFAULT_FOV_DEG,
                          size=(cfg.height, cfg.width))  # each frame shrunk as read: memory follows the size
    for s in seqs:
        kind = _dataset_kind(s.root)
        if kind is not None and kind != "sequence":
            print(f"adapt: warning: {s.name}: its dataset.json says kind {kind!r}: independent views, not "
                  "consecutive frames of a video; the flow and pose terms assume a moving camera",
                  file=sys.stderr)
        if s.default_K:
            print(f"adapt: {s.name}: no intrinsics given; assuming a {DEFAULT_FOV_DEG:g} degree horizontal "
                  f"field of view (fx = fy = {s.K[0, 0]:.1f} px, centred); pass --intrinsics for your camera")
    n_frames = sum(len(s.frames) for s in seqs)
    check_memory(n_frames, (cfg.height, cfg.width),  # and the priors, reference depth, targets
                 extra_bytes_per_pixel=4 * (base.config.prior_channels + 1) + (8 if cfg.geometry > 0 else 0))
    bar = None if args.quiet else (lambda it, d: tqdm(it, desc=d, unit="seq" if d == "flow" else "frame"))
    from uwdepth.refine.runs import claim, clear_run_files

    claim(out)  # the inputs are read: from here this run writes the folder, and no other run may
    if args.overwrite:
        clear_run_files(out)  # the earlier run's model, checkpoint, log and config (nothing else)
    triplets = TripletSet(seqs, (cfg.height, cfg.width), flow_method=cfg.flow_method, flow_th=cfg.flow_th,
                          photo_th=cfg.photo_th, progress=None if bar is None else (lambda s: bar(s, "flow")),
                          multiple=SIZE_MULTIPLE)
    for s in seqs:  # the triplets hold their own copy of every frame: not kept twice
        s.frames = []
    data = AdaptData(triplets, base, progress=None if bar is None else (lambda s: bar(s, "prior")),
                     geometry_gap=cfg.geometry_gap if cfg.geometry > 0 else None,
                     geometry_parallax=cfg.geometry_parallax, geometry_far=cfg.geometry_far,
                     geometry_flow=cfg.geometry_flow)
    for si, cover in data.geo_cover.items():
        used = "" if cover >= GEOMETRY_MIN_VIDEO_COVER else (
            f": below {GEOMETRY_MIN_VIDEO_COVER:.0%}, too little to trust; no geometry term for this video")
        print(f"adapt: {seqs[si].name}: the two-view geometry determines {cover:.0%} of its frames' pixels{used}")
    print(f"adapt: {len(seqs)} sequence(s), {n_frames} frames, {len(triplets)} triplets at "
          f"{cfg.height}x{cfg.width}; start {cfg.base}, keep-close {cfg.keep_close:g}")
    limit = None  # the whole command counts: flow, priors and the optimisation
    if args.time_limit is not None:
        limit = max(0.0, 60.0 * args.time_limit - (time.time() - t_start))
    res = adapt(triplets, cfg, out, resume=args.resume, progress=not args.quiet, data=data, time_limit_s=limit)
    print(f"adapt: step {res['step']}, loss {res.get('loss', float('nan')):.4f}, "
          f"keep {res.get('keep', float('nan')):.4f}, {res['seconds']:.0f} s -> {out / 'model.pt'}")
    return 0
