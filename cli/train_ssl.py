"""``uwdepth train-ssl``: self-supervised depth from monocular underwater video (Yang et al. 2022).

Writes into ``--out RUN``: ``model.pt`` (DepthNet, loadable by ``uwdepth predict --model`` via
:func:`uwdepth.refine.ssl.load_depthnet`; output relative depth, larger = farther, no metric
scale), ``checkpoint.pt`` (both networks + optimiser, for ``--resume``), ``config.json`` and
``log.jsonl`` (loss terms every 10 steps).
"""

from __future__ import annotations

from ._args import add_frames_source, nonneg_float, nonneg_int, positive_float, positive_int, size_hw

HELP = "self-supervised depth network from monocular video or frames (Yang et al. 2022)"



def add_arguments(p) -> None:
    add_frames_source(p, intrinsics_help="required unless dataset.json provides them")
    p.add_argument("--stride", type=positive_int, default=1, help="keep every N-th frame (default 1)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="at most this many frames per sequence (after --stride)")
    p.add_argument("--size", type=size_hw, default=(128, 160), help="training size HxW, multiples of 32 (default 128x160)")
    p.add_argument("--steps", type=positive_int, default=2000, help="optimiser steps (default 2000)")
    p.add_argument("--batch-size", type=positive_int, default=4, help="frame triplets per step (default 4)")
    p.add_argument("--lr", type=positive_float, default=1e-4, help="Adam learning rate (paper: 1e-4)")
    p.add_argument("--lr-schedule", choices=("constant", "step", "cosine"), default="step",
                   help="step: x0.1 for the last quarter of --steps (Monodepth2, default); cosine: to lr/100")
    p.add_argument("--no-augment", action="store_true",
                   help="no random flips and brightness/contrast/saturation jitter (default: on)")
    p.add_argument("--lambda-s", type=nonneg_float, default=1e-3,
                   help="edge-aware smoothness weight (default Monodepth2's 1e-3, what bench/ssl_ablation.py "
                        "measured; the paper gives 1e-4)")
    p.add_argument("--lambda-c", type=nonneg_float, default=0.05,
                   help="depth/optical-flow consistency weight (default 0.05, what bench/ssl_ablation.py "
                        "measured best; the paper gives 8e-3)")
    p.add_argument("--precise-bn", type=nonneg_int, default=256, metavar="N",
                   help="recompute the saved DepthNet's BatchNorm statistics over N training frames (0: off)")
    p.add_argument("--seed", type=int, default=0, help="seed of initialisation, sampling and augmentation (default 0)")
    p.add_argument("--encoder", choices=("mnv4", "resnet18"), default="mnv4",
                   help="mnv4: refine.blocks MobileNetV4-style (CPU); resnet18: the paper's backbone shape")
    p.add_argument("--scales", type=int, choices=(1, 2, 3, 4), default=4,
                   help="disparity scales in the loss (Monodepth2 / paper: 4; 1 is ~2x faster on a CPU)")
    p.add_argument("--init-depth", type=positive_float, default=None,
                   help="initial depth the untrained DepthNet predicts (default: sigmoid 0.5, Monodepth2)")
    p.add_argument("--init-encoder", metavar="WEIGHTS", default=None,
                   help="start DepthNet's encoder from a supervised refine model: shipped:rgb, shipped:fused "
                        "or a path (then the run is not video-only: that encoder saw synthetic depth)")
    p.add_argument("--enh-fp", action="store_true", help="also feed CLAHE-enhanced frames to the networks (ablation)")
    p.add_argument("--no-enh-bp", action="store_true", help="compute the loss on raw frames instead of CLAHE-enhanced")
    p.add_argument("--no-consistency", action="store_true", help="drop the depth/flow consistency term and mask M")
    p.add_argument("--no-gradient", action="store_true", help="drop the Sobel gradient term")
    p.add_argument("--flow", choices=("dis", "farneback"), default="dis", help="OpenCV optical flow (default dis)")
    p.add_argument("--save-every", type=positive_int, default=200, help="checkpoint every N steps (default 200)")
    p.add_argument("--time-limit", type=positive_float, default=None, metavar="MIN",
                   help="stop (after saving) once this many minutes have passed")
    p.add_argument("--threads", type=positive_int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--resume", action="store_true", help="continue RUN/checkpoint.pt")
    p.add_argument("--overwrite", action="store_true", help="start afresh in an existing RUN folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from pathlib import Path

    from uwprior.errors import InputError

    out = Path(args.out)
    if args.resume and args.overwrite:
        raise InputError("--resume and --overwrite exclude each other")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not args.resume and not args.overwrite and any((out / n).exists() for n in ("checkpoint.pt", "model.pt")):
        raise InputError(f"{out}: holds a run already (pass --resume to continue or --overwrite to restart)")

    import torch
    from tqdm import tqdm

    from uwdepth.refine.ssl.data import TripletSet, check_memory, load_sequences
    from uwdepth.refine.ssl.nets import DepthNetConfig, ModelConfig, PoseNetConfig
    from uwdepth.refine.ssl.train import TrainConfig, refine_encoder_width, train

    torch.set_num_threads(args.threads)
    h, w = args.size
    try:
        width = 1.0 if args.init_encoder is None else refine_encoder_width(args.init_encoder)
        if args.init_encoder is not None and args.encoder != "mnv4":
            raise InputError("--init-encoder needs --encoder mnv4")
        depth_cfg = DepthNetConfig(encoder=args.encoder, width=width, scales=args.scales,
                                   init_depth=args.init_depth)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    model = ModelConfig(depth=depth_cfg, pose=PoseNetConfig(encoder=args.encoder))
    cfg = TrainConfig(height=h, width=w, batch_size=args.batch_size, steps=args.steps, lr=args.lr,
                      seed=args.seed, stride=args.stride, enh_bp=not args.no_enh_bp, enh_fp=args.enh_fp,
                      consistency=not args.no_consistency, gradient=not args.no_gradient,
                      flow_method=args.flow, save_every=args.save_every, model=model,
                      lr_schedule=args.lr_schedule, augment=not args.no_augment,
                      init_encoder=args.init_encoder, lambda_s=args.lambda_s,
                      lambda_c=args.lambda_c, precise_bn=args.precise_bn)
    seqs = load_sequences(video=args.video, frames=args.frames, intrinsics=args.intrinsics,
                          stride=args.stride, max_frames=args.max_frames,
                          size=(h, w))  # each frame shrunk as read: memory follows the training size
    n_frames = sum(len(s.frames) for s in seqs)
    check_memory(n_frames, (h, w))
    from uwdepth.refine.runs import claim, clear_run_files

    claim(out)  # the inputs are read: from here this run writes the folder, and no other run may
    if args.overwrite:
        clear_run_files(out)  # the earlier run's model, checkpoint, log and config (nothing else)
    triplets = TripletSet(seqs, (h, w), flow_method=cfg.flow_method, flow_th=cfg.flow_th,
                          photo_th=cfg.photo_th,
                          progress=None if args.quiet else (lambda s: tqdm(s, desc="flow", unit="seq")))
    for s in seqs:  # the triplets hold their own copy of every frame: not kept twice
        s.frames = []
    print(f"train-ssl: {len(seqs)} sequence(s), {n_frames} frames, {len(triplets)} triplets at {h}x{w}")
    res = train(triplets, cfg, out, resume=args.resume, progress=not args.quiet,
                time_limit_s=None if args.time_limit is None else 60.0 * args.time_limit)
    print(f"train-ssl: step {res['step']}, loss {res.get('loss', float('nan')):.4f}, "
          f"{res['seconds']:.0f} s -> {out / 'model.pt'}")
    return 0
