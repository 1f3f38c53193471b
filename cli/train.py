"""``uwdepth train``: supervised training of the refine network on dataset folders.

Example (the shipped model was made by ``refine/weights/train_default.sh``)::

    uwdepth train --data runs/synth_a,runs/synth_b --val data/underwater/flsea_dev --out runs/fused

The same command under ``torchrun --nproc_per_node N`` trains with DistributedDataParallel
(gloo on CPU, nccl on GPU). Files written to the run folder: see :mod:`uwdepth.refine.train`.
Validation folders are only scored, never trained on.
"""

from __future__ import annotations

from pathlib import Path

from ._args import nonneg_float, nonneg_int, positive_float, positive_int

HELP = "train the fusion network on dataset folders (resumable, DDP under torchrun)"


def decoder_channels(text: str) -> tuple:
    """``"96,64,48,32"`` -> (96, 64, 48, 32): 4 or 5 positive decoder widths (ModelConfig.decoder_channels),
    else :class:`InputError` naming ``--decoder-channels``."""
    from uwprior.errors import InputError

    try:
        chans = tuple(int(c) for c in text.split(","))
    except ValueError:
        chans = ()
    if len(chans) not in (4, 5) or min(chans) < 1:
        raise InputError(f"--decoder-channels {text!r}: expected 4 or 5 positive integers, e.g. 96,64,48,32")
    return chans


def input_size(text: str, option: str = "--input-size") -> tuple:
    """``"240x320"`` -> (240, 320): the network input size (ModelConfig.input_size), else
    :class:`InputError` naming ``option``."""
    from uwprior.errors import InputError

    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"{option} {text!r}: expected HxW, e.g. 240x320") from None
    return h, w


def add_arguments(p) -> None:
    p.add_argument("--data", action="append", required=True, metavar="DIR[,DIR...]",
                   help="training dataset folder(s); comma-separated and/or repeated")
    p.add_argument("--val", default=None, metavar="DIR", help="dataset folder scored after every epoch")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder (checkpoints, log)")
    p.add_argument("--variant", default="fused", help="fused (default), rgb, prior or ulad-paper")
    p.add_argument("--prior-maps", default=None,
                   help="comma-separated prior maps for the prior encoder (default: ais)")
    p.add_argument("--fusion-16", action="store_true", help="also fuse at 1/16 resolution")
    p.add_argument("--coords", action="store_true",
                   help="give the network each pixel's row and column as two more input channels")
    p.add_argument("--rgb-width", type=positive_float, default=None, metavar="W",
                   help="channel multiplier of the RGB encoder (default 0.75; ModelConfig.rgb_width)")
    p.add_argument("--prior-width", type=positive_float, default=None, metavar="W",
                   help="channel multiplier of the prior encoder (default 0.5; ModelConfig.prior_width)")
    p.add_argument("--decoder-channels", default=None, metavar="C,C,C,C",
                   help="decoder widths, 4 entries end at 1/4 resolution, 5 at 1/2 (default 96,64,48,32)")
    p.add_argument("--input-size", default=None, metavar="HxW",
                   help="network input (and training crop) size (default 240x320)")
    p.add_argument("--low-res", default=None, metavar="HxW:N",
                   help="train the first N epochs at HxW (e.g. 120x160:38; about 2.7x faster steps than "
                        "240x320), the rest at --input-size, in one schedule (progressive resizing)")
    p.add_argument("--ema", default=None, metavar="D[,D...]",
                   help="also keep an exponential moving average of the weights with each decay "
                        "(e.g. 0.999), written as RUN/ema_<D>.pt after every epoch; training is unchanged")
    p.add_argument("--camera-aug", type=float, default=0.0, metavar="P",
                   help="probability that a training sample also gets camera degradations: defocus or "
                        "motion blur and JPEG re-encoding (default 0: off)")
    p.add_argument("--roll", default=None, metavar="P:DEG",
                   help="with probability P roll a training sample about the optical axis by an angle "
                        "uniform in +-DEG degrees (e.g. 0.5:90; corners that leave the frame are not "
                        "scored; default off)")
    p.add_argument("--epochs", type=positive_int, default=10, help="epochs (passes over the data; default 10)")
    p.add_argument("--batch", type=positive_int, default=8, help="images per step and process (default 8)")
    p.add_argument("--lr", type=positive_float, default=None, help="peak learning rate (default 1e-4, the paper's)")
    p.add_argument("--weight-decay", type=nonneg_float, default=None, help="AdamW weight decay (default 5e-3)")
    p.add_argument("--warmup", type=nonneg_int, default=100,
                   help="linear warm-up steps before the cosine decay (default 100)")
    p.add_argument("--steps-per-epoch", type=nonneg_int, default=0,
                   help="cap steps per epoch (default 0: one pass over the data)")
    p.add_argument("--loss-weight", action="append", default=[], metavar="NAME=W",
                   help="override a loss weight: Eq. 11's l2, silog, attenuation, edge, or the "
                        "off-by-default ssi, grad (scale-and-shift-invariant, gradient matching)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the initialisation, sample order and augmentation (default 0)")
    p.add_argument("--workers", type=nonneg_int, default=0,
                   help="data-loader worker processes (default 0: load in the training process)")
    p.add_argument("--threads", type=nonneg_int, default=0,
                   help="torch CPU threads per process (default 0: torch's default, one per core; "
                        "with the default passive OpenMP threads 1 was faster than 2 on a 2-core "
                        "machine; on an idle machine of your own set OMP_WAIT_POLICY=ACTIVE: README, "
                        "'Learned depth')")
    p.add_argument("--val-max", type=positive_int, default=50,
                   help="score at most this many validation images (default 50)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                   help="auto (default): cuda when available, else cpu")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from last.pt")
    p.add_argument("--overwrite", action="store_true", help="start over in a non-empty --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--stop-after", type=nonneg_int, default=0, metavar="N",
                   help="run at most N epochs now, then stop as if killed (continue with --resume)")
    p.add_argument("--time-limit", type=positive_float, default=None, metavar="MIN",
                   help="start no epoch that would end more than MIN minutes after the start (judged by "
                        "the slowest epoch so far; the first always runs); continue with --resume")
    p.add_argument("--keep-every", type=nonneg_int, default=0, metavar="N",
                   help="also keep RUN/epoch_<e>.pt every N epochs (learning curves; default 0: only the last)")
    p.add_argument("--save-rank-weights", action="store_true",
                   help="each process also saves its final weights as RUN/rank<r>.pt (DDP checks)")


#: what a run writes before its first checkpoint; a folder holding only these is not a run yet
PRE_CHECKPOINT_FILES = ("options.json", "log.jsonl")


def check_inputs(opts) -> None:
    """Everything that can be checked before the first step, so that no epoch is lost to a bad
    ``--val`` image found only when it is scored, or to a device that is not there."""
    import torch

    from uwprior.errors import InputError
    from uwprior.io import check_min_size, open_dataset

    if opts.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: this torch build or machine has no CUDA device "
                         f"(torch {torch.__version__}); use --device cpu")
    for root in opts.data:
        # the first frame of each folder: a problem shared by the whole folder (16-bit depth without
        # a dataset.json depth_scale, gray images, depth of another size) is found before any step
        ds = open_dataset(root, require_depth=True)
        check_min_size(ds.load(ds.stems[0]).rgb, name=str(ds.rgb_paths[ds.stems[0]]))
    if opts.val is not None:
        from uwprior.io import valid_mask

        ds = open_dataset(opts.val, require_depth=True)
        scored = [ds.load(stem) for stem in ds.stems[:opts.val_max]]  # the images validation will score
        if not any(valid_mask(s.depth).any() for s in scored):  # validation would refuse it after epoch 1
            raise InputError(f"--val {opts.val}: no image with valid depth to score (every depth pixel of the "
                             f"first {len(scored)} image(s) is 0, NaN, inf or negative)")


def clear_unstarted_run(out: Path) -> bool:
    """Remove what a run that never saved a checkpoint left (``options.json``, ``log.jsonl``), so
    that the folder does not count as an existing run. Returns whether anything was removed."""
    if not out.is_dir():
        return False
    from uwdepth.refine.runs import LOCK

    names = {p.name for p in out.iterdir()} - {LOCK}
    if not names or not names <= set(PRE_CHECKPOINT_FILES):
        return False
    for n in names:
        (out / n).unlink()
    return True


def remove_failed_start(out: Path, created: bool) -> None:
    """After a run that failed before its first checkpoint: remove what it wrote (``options.json``,
    ``log.jsonl``) and this process's run lock, and the folder itself when this invocation
    created it, so that bad input leaves no half-made run behind. A folder with a checkpoint, or
    with any file of someone else's, is left as it is."""
    import os

    from uwdepth.refine.runs import LOCK

    if not out.is_dir():
        return
    names = {p.name for p in out.iterdir()}
    if not names <= {*PRE_CHECKPOINT_FILES, LOCK}:
        return
    for n in names & set(PRE_CHECKPOINT_FILES):
        (out / n).unlink(missing_ok=True)
    lock = out / LOCK  # this process's lock (else released at exit): the run is over
    try:
        if lock.is_file() and int(lock.read_text().strip() or 0) == os.getpid():
            lock.unlink()
    except (OSError, ValueError):
        pass
    if created:
        try:
            out.rmdir()
        except OSError:  # not empty (a lock of another process): leave it
            pass


def run(args) -> int:
    import os
    import sys

    from uwprior.errors import InputError
    from uwdepth.refine.train import DEFAULT_LR, DEFAULT_WEIGHT_DECAY, TrainOptions, train

    if args.resume and args.overwrite:  # as train-ssl and adapt
        raise InputError("--resume and --overwrite exclude each other")

    data = [d.strip() for item in args.data for d in item.split(",") if d.strip()]
    if not data:
        raise InputError("--data: no folder given")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder (--out names the run folder)")
    model = {}
    if args.prior_maps:
        model["prior_maps"] = tuple(m.strip() for m in args.prior_maps.split(",") if m.strip())
        import uwprior

        for m in model["prior_maps"]:
            if m != "ais" and m not in uwprior.METHODS:
                raise InputError(f"--prior-maps: unknown map {m!r}; choose ais or one of "
                                 f"{', '.join(uwprior.METHODS)}")
    if args.input_size:
        model["input_size"] = input_size(args.input_size)
    low_res = None
    if args.low_res:
        text, _, n = args.low_res.partition(":")
        try:
            n = int(n)
        except ValueError:
            n = -1
        if n < 0:
            raise InputError(f"--low-res {args.low_res!r}: expected HxW:N (N epochs at HxW), e.g. 120x160:38")
        low_res = (input_size(text, "--low-res"), n)
        if n >= args.epochs:
            raise InputError(f"--low-res {args.low_res!r}: N must be below --epochs ({args.epochs}): "
                             "the last epochs train at the model's input size")
    ema = ()
    if args.ema:
        try:
            ema = tuple(sorted({float(d) for d in args.ema.split(",") if d.strip()}))
        except ValueError:
            ema = (-1.0,)
        if not ema or not all(0.0 < d < 1.0 for d in ema):
            raise InputError(f"--ema {args.ema!r}: expected decays in (0, 1), e.g. 0.999 or 0.998,0.9995")
    for name in ("rgb_width", "prior_width"):
        if getattr(args, name) is not None:
            model[name] = float(getattr(args, name))
    if args.decoder_channels:
        model["decoder_channels"] = decoder_channels(args.decoder_channels)
    if args.fusion_16:
        model["fusion"] = ((16, 1), (32, 1))
    if args.coords:
        model["coords"] = True
    weights = {}
    for item in args.loss_weight:
        name, _, val = item.partition("=")
        try:
            weights[name.strip()] = float(val)
        except ValueError:
            raise InputError(f"--loss-weight {item!r}: expected NAME=NUMBER") from None
    roll = (0.0, 0.0)
    if args.roll:
        p_text, _, deg_text = args.roll.partition(":")
        try:
            roll = (float(p_text), float(deg_text))
        except ValueError:
            raise InputError(f"--roll {args.roll!r}: expected P:DEG, e.g. 0.5:90") from None
    opts = TrainOptions(data=data, out=args.out, val=args.val, variant=args.variant, model=model,
                        epochs=args.epochs, batch=args.batch,
                        lr=DEFAULT_LR if args.lr is None else args.lr,
                        weight_decay=DEFAULT_WEIGHT_DECAY if args.weight_decay is None else args.weight_decay,
                        warmup=args.warmup, steps_per_epoch=args.steps_per_epoch,
                        loss_weights=weights, seed=args.seed, workers=args.workers,
                        threads=args.threads, val_max=args.val_max, device=args.device,
                        resume=args.resume, overwrite=args.overwrite,
                        progress=not args.no_progress, save_rank_weights=args.save_rank_weights,
                        stop_after=args.stop_after, keep_every=args.keep_every, low_res=low_res,
                        ema=ema, camera_aug=args.camera_aug, roll=roll,
                        time_limit=0.0 if args.time_limit is None else args.time_limit)
    from uwdepth.refine.config import VARIANTS

    if args.variant not in VARIANTS:
        raise InputError(f"--variant: unknown {args.variant!r}; choose from {', '.join(VARIANTS)}")
    check_inputs(opts)
    rank0 = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 touches the folder
    if rank0:
        from uwdepth.refine.runs import claim, clear_run_files

        if out.is_dir():  # before anything is removed: another live run into this folder is refused
            claim(out)    # (a new folder is claimed when the run creates it, after the checks)
        if args.overwrite and not args.resume and clear_run_files(out):
            print(f"uwdepth train: {out}: --overwrite: removed the earlier run's checkpoints and log",
                  file=sys.stderr)
    if rank0 and not args.resume and not args.overwrite and clear_unstarted_run(out):
        print(f"uwdepth train: {out}: removed options.json/log.jsonl of a run that saved no checkpoint",
              file=sys.stderr)
    created = not out.exists()
    try:
        train(opts)
    except BaseException:  # bad input found mid-run (a gray frame, ...), Ctrl-C, ...: no half-made run
        if rank0 and not args.resume:
            remove_failed_start(out, created)
        raise
    return 0
