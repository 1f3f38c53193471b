"""Supervised training loop (ULAD-Depth, Sec. III-C and IV-A-2), resumable, DDP-ready.

``train(TrainOptions(...))`` or ``uwdepth train --data DIR[,DIR] --val DIR --out RUN``:

* AdamW (weight decay 5e-3), learning rate 1e-4 with linear warm-up and cosine decay, as in the
  paper; loss Eq. (11) on relative depth (ground truth / its per-image max, see
  :func:`uwdepth.refine.losses.relative_target`).
* A run folder ``RUN/`` holds ``options.json``, ``log.jsonl`` (one line per epoch: losses and
  validation metrics after least-squares alignment), ``last.pt`` (everything needed to resume)
  and ``model.pt`` (weights + config only: the file to ship or pass to ``--model``), both
  rewritten atomically after every epoch. ``--resume`` continues from ``last.pt`` after a kill
  (at the start of the epoch that was interrupted), on the same ``--data`` (compared as absolute
  folders, ``options.json`` ``data_resolved``); ``last.pt`` keeps its epoch's log line, so a line
  a kill lost between the checkpoint and the log is restored (and lines past it dropped).
* Seeded: the model init, the sample order (per epoch) and every augmentation draw derive from
  ``seed``; a resumed run gives the same weights as an uninterrupted one up to floating-point
  rounding (CPU kernels are not bit-reproducible between processes, and the attenuation loss's
  rank-based pixel choice can amplify such differences).
* Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1) the same loop runs with
  DistributedDataParallel, gloo on CPU and nccl on GPU; rank 0 validates and writes files,
  buffers (BatchNorm statistics) are broadcast from rank 0 after every epoch so all ranks hold
  identical weights.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from uwprior.errors import InputError
from uwprior.io import open_dataset

from .config import ModelConfig, config_for
from .data import Augment, DepthFolders, collate
from .losses import ALL_LOSS_WEIGHTS, relative_target, total_loss
from .model import DepthNet, count_parameters, save_checkpoint
from .runs import RunFolder, optimizer_step, warmup_cosine

#: AdamW settings of the paper (ULAD-Depth, Sec. IV-A-2: lr 1e-4, cosine schedule; wd 5e-3)
DEFAULT_LR = 1e-4
DEFAULT_WEIGHT_DECAY = 5e-3
#: validation metrics written to ``log.jsonl`` (as ``val_<name>``)
VAL_METRICS = ("abs_rel", "rmse", "a1", "spearman")


@dataclass
class TrainOptions:
    """Options of one training run (stored in ``RUN/options.json``).

    ``data``: training dataset folders; ``val``: a dataset folder scored after every epoch
    (at most ``val_max`` images, full resolution through ``model.infer``, lstsq alignment);
    ``out``: the run folder. ``steps_per_epoch`` = 0 means one pass over the data per epoch.
    ``model`` holds :class:`ModelConfig` field overrides for ``variant``. ``stop_after`` > 0
    ends this invocation after that many epochs, exactly as a kill after the checkpoint would
    (continue with ``resume``); the schedule still spans ``epochs``. ``keep_every`` > 0 also
    keeps ``RUN/epoch_<e>.pt`` (the ``model.pt`` of every ``keep_every``-th epoch) for
    learning curves. ``low_res`` = ``((h, w), n)`` trains the first ``n`` epochs at ``h x w``
    instead of the model's ``input_size`` (progressive resizing: crops resized to it, the prior
    maps computed there with a patch scaled alike, :func:`low_res_preprocess`), in the same
    schedule; the model, its checkpoints and the later epochs stay at ``input_size``.
    ``ema`` = decays (e.g. ``(0.999,)``): also keep an exponential moving average of the weights
    and BatchNorm statistics for each (:func:`ema_model`), written as ``RUN/ema_<decay>.pt``
    beside ``model.pt`` after every epoch (and ``RUN/epoch_<e>_ema_<decay>.pt`` with
    ``keep_every``); the training itself is unchanged. ``camera_aug`` = probability that a
    training sample also gets the camera's degradations (blur, JPEG; :class:`Augment` ``camera``;
    0 = off, the shipped recipe). ``roll`` = ``(p, degrees)``: with probability p a training
    sample is rolled about the optical axis by an angle uniform in +-degrees (:class:`Augment`
    ``roll``; ``(0, 0)`` = off, the shipped recipe). ``time_limit`` > 0 (minutes of wall time
    from the start of this invocation): start no epoch that would end after it, judged by the
    slowest epoch of this invocation so far (training, validation and saving); the first epoch
    always runs, so a limit shorter than one epoch is exceeded by it. The run stops as
    ``stop_after`` does (continue with ``resume``).
    """

    data: list
    out: str
    val: str | None = None
    variant: str = "fused"
    model: dict = field(default_factory=dict)
    epochs: int = 10
    batch: int = 8
    lr: float = DEFAULT_LR
    weight_decay: float = DEFAULT_WEIGHT_DECAY
    warmup: int = 100
    steps_per_epoch: int = 0
    seed: int = 0
    workers: int = 0
    threads: int = 0
    val_max: int = 50
    loss_weights: dict = field(default_factory=dict)
    resume: bool = False
    overwrite: bool = False
    progress: bool = True
    device: str = "auto"
    save_rank_weights: bool = False
    stop_after: int = 0
    keep_every: int = 0
    low_res: tuple | None = None
    ema: tuple = ()
    camera_aug: float = 0.0
    roll: tuple = (0.0, 0.0)
    time_limit: float = 0.0

    def model_config(self) -> ModelConfig:
        return config_for(self.variant, **self.model)


def _dist_env() -> tuple[int, int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0"))


def validate(model: DepthNet, root: str, *, max_images: int = 50) -> dict:
    """Mean metrics over a dataset folder: ``model.infer`` at full resolution, least-squares
    scale-and-shift alignment, through the same :func:`uwprior.evaluation.evaluate` as
    ``uwdepth evaluate`` (images without valid depth are skipped)."""
    from uwprior.evaluation import evaluate

    report = evaluate(root, {"model": model.infer}, align="lstsq", max_images=max_images, on_invalid="skip")
    mean = report.mean("model")
    return {k: mean[k] for k in VAL_METRICS} | {"n": report.n_images}


def low_res_preprocess(cfg: ModelConfig, size: tuple):
    """The :class:`~uwdepth.refine.model.Preprocess` of ``cfg`` at another ``size``: the prior
    maps' patch (``prior_patch``, in pixels) scaled by the height ratio to the nearest odd size
    >= 3, so that it covers about the same part of the scene (7 px at 240 rows -> 3 px at 120)."""
    from dataclasses import replace

    from .model import Preprocess

    p = cfg.prior_patch * size[0] / cfg.input_size[0]
    patch = max(3, 2 * int(round((p - 1) / 2)) + 1)
    return Preprocess(replace(cfg, input_size=tuple(size), prior_patch=patch))


def make_optimizer(model: torch.nn.Module, *, lr: float = DEFAULT_LR,
                   weight_decay: float = DEFAULT_WEIGHT_DECAY) -> torch.optim.Optimizer:
    """AdamW of the paper; the fused implementation (one kernel for all parameters: 5 ms instead
    of 16 ms per step on CPU here, the same update up to float rounding)."""
    return torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay, fused=True)


def ema_model(model: torch.nn.Module, decay: float) -> torch.optim.swa_utils.AveragedModel:
    """An exponential moving average of ``model``'s parameters and buffers (Polyak averaging),
    ``torch.optim.swa_utils.AveragedModel`` with ``update_parameters(model)`` after every step.

    The decay after ``n`` updates is ``min(decay, n / (n + 1))``: the plain mean of all weights
    so far until ``n`` reaches ``1 / (1 - decay)``, then the exponential average, so that the
    random initial weights do not linger in the average of a short run (with 0.999 from the start
    they would still weigh exp(-2.7) = 7 % after 2 700 steps). Integer buffers (BatchNorm's
    ``num_batches_tracked``) are copied, not averaged.
    """
    if not 0.0 < decay < 1.0:
        raise InputError(f"EMA decay must lie in (0, 1), got {decay}")

    def update(avg: list, cur: list, n: torch.Tensor) -> None:
        d = min(decay, float(n) / (float(n) + 1.0))
        if avg[0].is_floating_point():
            torch._foreach_lerp_(avg, cur, 1.0 - d)
        else:
            for a, c in zip(avg, cur):
                a.copy_(c)

    return torch.optim.swa_utils.AveragedModel(model, multi_avg_fn=update, use_buffers=True)


def ema_name(decay: float) -> str:
    """File stem of an EMA checkpoint: ``ema_0.999``."""
    return f"ema_{decay:g}"


def _channels_last(x: torch.Tensor) -> torch.Tensor:
    return x.contiguous(memory_format=torch.channels_last)


def _broadcast_buffers(model: torch.nn.Module) -> None:
    for b in model.buffers():
        dist.broadcast(b, src=0)


def train(opts: TrainOptions) -> dict:
    """Run (or resume) a training run; returns the last epoch's log record."""
    rank, world, local_rank = _dist_env()
    distributed = world > 1
    if opts.threads > 0:
        torch.set_num_threads(opts.threads)
    use_cuda = opts.device == "cuda" or (opts.device == "auto" and torch.cuda.is_available())
    device = torch.device(f"cuda:{local_rank}" if use_cuda else "cpu")
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo")
    try:
        return _train(opts, rank, world, device, distributed)
    finally:
        if distributed and dist.is_initialized():
            dist.destroy_process_group()


#: options that a resumed run must keep (the optimiser's and scheduler's state would silently win
#: over a new --lr, and the others change what the continuation trains on); --epochs may grow
RESUME_FIXED = ("lr", "weight_decay", "warmup", "steps_per_epoch", "loss_weights", "low_res", "camera_aug", "roll")


def resume_changes(options_json: Path, opts: "TrainOptions") -> list:
    """``"name: before -> now"`` for each :data:`RESUME_FIXED` option that differs from the run's
    ``options.json``, and ``--data`` as absolute folders (options a run of an older version did not
    record are not compared)."""
    import json

    if not Path(options_json).is_file():
        return []
    try:
        stored = json.loads(Path(options_json).read_text())
        before = stored["options"]
    except (OSError, ValueError, KeyError, TypeError):
        return []
    now = json.loads(json.dumps(asdict(opts)))  # tuples as lists, as they were stored
    changed = [f"--{k.replace('_', '-')}: {before[k]!r} -> {now[k]!r}" for k in RESUME_FIXED
               if k in before and before[k] != now[k]]
    data = stored.get("data_resolved")  # absolute: the paths as typed depend on the folder run from
    if data is not None and data != resolved_data(opts.data):
        changed.append(f"--data: {','.join(map(str, before.get('data', data)))} -> "
                       f"{','.join(map(str, opts.data))} (other folders, or another order)")
    return changed


def resolved_data(folders) -> list:
    """The training folders as absolute paths (``options.json`` ``data_resolved``): what a resumed
    run's ``--data`` is compared with, whatever folder it is started from."""
    return [str(Path(d).resolve()) for d in folders]


def make_loader(dataset, sampler, *, batch: int, workers: int) -> DataLoader:
    """The training loader: full batches in the sampler's order, ``workers`` loading processes.
    The workers are started anew every epoch (not persistent): a persistent worker keeps the copy
    of the dataset it was started with, so it would repeat the first epoch's augmentation draws
    (:meth:`DepthFolders.set_epoch`) and crop size (``--low-res``) in every later epoch."""
    return DataLoader(dataset, batch_size=batch, sampler=sampler, drop_last=True, num_workers=workers,
                      collate_fn=collate, persistent_workers=False)


def _train(opts, rank, world, device, distributed) -> dict:
    t_start = time.time()
    if opts.batch < 1 or opts.epochs < 1:
        raise InputError("--batch and --epochs must be >= 1")
    unknown = set(opts.loss_weights) - set(ALL_LOSS_WEIGHTS)
    if unknown:
        raise InputError(f"unknown loss weights {sorted(unknown)}; choose from {list(ALL_LOSS_WEIGHTS)}")
    run = RunFolder(opts.out, resume=opts.resume, overwrite=opts.overwrite, resume_file="last.pt",
                    check=rank == 0)
    out = run.path
    try:
        cfg = opts.model_config()
    except (TypeError, ValueError) as exc:
        raise InputError(f"invalid model options: {exc}") from None
    state = None
    if opts.resume:
        state = run.load_resume(kinds=("refine-depthnet",),
                                needs=("config", "state_dict", "optimizer", "scheduler", "train"))
        try:
            ck_cfg = ModelConfig.from_dict(state["config"])
        except (TypeError, ValueError) as exc:
            raise InputError(f"{out / 'last.pt'}: invalid model config in checkpoint ({exc})") from None
        if ck_cfg != cfg:
            diff = ", ".join(f"{k}: {a!r} in the run vs {b!r} now" for k, (a, b) in ck_cfg.diff(cfg).items())
            raise InputError(f"{out / 'last.pt'}: run was trained with another config ({diff})")
        if state["train"]["batch"] != opts.batch or state["train"]["seed"] != opts.seed:
            raise InputError(f"{out}: --batch/--seed differ from the run being resumed "
                             f"({state['train']['batch']}/{state['train']['seed']})")
        changed = resume_changes(out / "options.json", opts)
        if changed:
            raise InputError(f"{out}: the run being resumed was started with other training options ("
                             + "; ".join(changed) + "); resume with the same ones, or start a new --out")
    torch.manual_seed(opts.seed)
    # channels-last weights and inputs: ~12 % less CPU time per step on CPU, same losses up to float
    # rounding; checkpoints are written contiguous (save_checkpoint), so files do not change
    model = DepthNet(cfg).to(device).to(memory_format=torch.channels_last)
    size = tuple(cfg.input_size)
    if not 0.0 <= opts.camera_aug <= 1.0:
        raise InputError(f"--camera-aug {opts.camera_aug}: expected a probability in [0, 1]")
    if len(opts.roll) != 2 or not 0.0 <= opts.roll[0] <= 1.0 or not 0.0 <= opts.roll[1] <= 180.0:
        raise InputError(f"--roll {opts.roll}: expected P:DEG, P in [0, 1], DEG in [0, 180]")
    train_ds = DepthFolders(opts.data, model.preprocess, size=size, augment=True, seed=opts.seed,
                            aug=Augment(camera=float(opts.camera_aug), roll=float(opts.roll[0]),
                                        roll_deg=float(opts.roll[1])))
    low_epochs = 0
    if opts.low_res is not None:
        low_size, low_epochs = tuple(opts.low_res[0]), int(opts.low_res[1])
        if len(low_size) != 2 or min(low_size) < 32 or low_epochs < 0:
            raise InputError(f"--low-res: expected HxW >= 32 and epochs >= 0, got {opts.low_res}")
        low_pre = low_res_preprocess(cfg, low_size)
    if len(train_ds) < opts.batch * world:
        raise InputError(f"{len(train_ds)} training images are fewer than one batch of "
                         f"{opts.batch} x {world} process(es)")
    if opts.val is not None:
        open_dataset(opts.val, require_depth=True)  # fail early on a bad folder
    sampler = DistributedSampler(train_ds, num_replicas=world, rank=rank, shuffle=True,
                                 seed=opts.seed, drop_last=True)
    loader = make_loader(train_ds, sampler, batch=opts.batch, workers=opts.workers)
    steps_per_epoch = len(loader) if opts.steps_per_epoch <= 0 else min(opts.steps_per_epoch, len(loader))
    total = steps_per_epoch * opts.epochs
    opt = make_optimizer(model, lr=opts.lr, weight_decay=opts.weight_decay)
    warmup = min(opts.warmup, total // 4 + 1)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: warmup_cosine(s, total, warmup))
    start_epoch, step = 0, 0
    emas = {float(d): ema_model(model, float(d)) for d in opts.ema}
    if state is not None:
        saved = state.get("ema", {})
        if set(saved) != {ema_name(d) for d in emas}:
            raise InputError(f"{out}: --ema differs from the run being resumed "
                             f"({', '.join(sorted(saved)) or 'none'})")
        model.load_state_dict(state["state_dict"])
        for d, e in emas.items():
            e.load_state_dict(saved[ema_name(d)])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start_epoch, step = state["train"]["epoch"] + 1, state["train"]["step"]
        torch.set_rng_state(state["train"]["torch_rng"])
    net = model
    if distributed:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    if rank == 0:
        run.mkdir()
        if state is not None:  # the log as the checkpoint left it (a kill can leave it behind)
            run.resume_log("epoch", start_epoch, missing=state["train"].get("record"))
        if state is None:
            run.save_json("options.json", {"options": asdict(opts), "data_resolved": resolved_data(opts.data),
                                           "model": cfg.to_dict(),
                                           "world_size": world, "parameters": count_parameters(model),
                                           "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])})
    weights = {**ALL_LOSS_WEIGHTS, **opts.loss_weights}
    record = {}
    from tqdm import tqdm

    last = opts.epochs if opts.stop_after <= 0 else min(opts.epochs, start_epoch + opts.stop_after)
    if rank == 0 and start_epoch >= opts.epochs:
        print(f"uwdepth train: {run.path}: nothing to do, the run has done {start_epoch} of --epochs "
              f"{opts.epochs} (pass a larger --epochs to continue it)", file=sys.stderr)
    slowest = 0.0  # seconds of the slowest epoch of this invocation (--time-limit)
    for epoch in range(start_epoch, last):
        t0 = time.time()
        stop = opts.time_limit > 0 and epoch > start_epoch and t0 - t_start + slowest > 60.0 * opts.time_limit
        if distributed and opts.time_limit > 0:  # rank 0's clock decides for all: no rank waits alone
            flag = torch.tensor([int(stop)], device=device)
            dist.broadcast(flag, 0)
            stop = bool(flag.item())
        if stop:
            if rank == 0:
                print(f"uwdepth train: {run.path}: --time-limit {opts.time_limit:g} min: stopped after epoch "
                      f"{epoch} of {opts.epochs} ({(t0 - t_start) / 60:.1f} min; the next epoch would take "
                      f"about {slowest / 60:.1f} min); continue with --resume", file=sys.stderr, flush=True)
            break
        sampler.set_epoch(epoch)
        train_ds.set_epoch(epoch)
        if epoch < low_epochs:  # progressive resizing: the early epochs on smaller crops
            train_ds.size, train_ds.preprocess = low_size, low_pre
        else:
            train_ds.size, train_ds.preprocess = size, model.preprocess
        net.train()
        sums: dict = {}
        n_valid = torch.zeros((), dtype=torch.int64, device=device)  # depth pixels trained on (no sync per step)
        bar = tqdm(total=steps_per_epoch, desc=f"epoch {epoch + 1}/{opts.epochs}", unit="step",
                   disable=rank != 0 or not opts.progress, mininterval=2.0, file=sys.stderr)
        for i, batch in zip(range(steps_per_epoch), loader):  # range first: no batch loaded past the last step
            rgb = _channels_last(batch["rgb"].to(device)) if cfg.uses_rgb else None
            prior = _channels_last(batch["prior"].to(device)) if cfg.uses_prior else None
            depth = batch["depth"].to(device)
            image = batch["rgb"].to(device)
            mask = depth > 0
            n_valid += mask.sum()
            target = relative_target(depth, mask)
            pred = net(rgb, prior)["depth"]
            loss, parts = total_loss(image, pred, target, mask, weights=weights)
            optimizer_step(loss, model, opt, sched)
            for e in emas.values():
                e.update_parameters(model)
            step += 1
            for k, v in {"loss": float(loss.detach()), **parts}.items():
                sums[k] = sums.get(k, 0.0) + v
            bar.update(1)
            bar.set_postfix(loss=f"{sums['loss'] / (i + 1):.3f}", refresh=False)
        bar.close()
        if distributed:
            dist.all_reduce(n_valid)
        if int(n_valid) == 0:  # every loss term was 0: nothing was learnt, and a model.pt would say otherwise
            raise InputError(f"epoch {epoch + 1}: no valid depth pixel (> 0) in any training sample: check the "
                             "--data depth maps (all 0, NaN, inf or negative?)")
        if distributed:
            _broadcast_buffers(model)
        record = {"epoch": epoch + 1, "step": step, "lr": sched.get_last_lr()[0],
                  "size": "x".join(str(v) for v in train_ds.size),
                  "train_seconds": round(time.time() - t0, 1),
                  **{f"train_{k}": v / steps_per_epoch for k, v in sums.items()}}
        if rank == 0:
            if opts.val is not None:
                model.eval()
                record.update({f"val_{k}": v for k, v in validate(model, opts.val, max_images=opts.val_max).items()})
            _save(out, model, opt, sched, opts, epoch, step, emas, record)
            if opts.keep_every > 0 and (epoch + 1) % opts.keep_every == 0:
                import shutil
                _copy_atomic(out / "model.pt", out / f"epoch_{epoch + 1:03d}.pt")
                for d in emas:
                    _copy_atomic(out / f"{ema_name(d)}.pt", out / f"epoch_{epoch + 1:03d}_{ema_name(d)}.pt")
            run.log(record)
            print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                           for k, v in record.items()), flush=True)
        if distributed:
            dist.barrier()
        slowest = max(slowest, time.time() - t0)
    if opts.save_rank_weights:
        torch.save(model.state_dict(), out / f"rank{rank}.pt")
    return record


def _copy_atomic(src: Path, dst: Path) -> None:
    """Copy under a temporary name and rename: an interrupted copy leaves no half checkpoint."""
    import shutil

    from uwprior.io import atomic_write

    atomic_write(dst, lambda tmp: shutil.copyfile(src, tmp), overwrite=True)


def _save(out: Path, model, opt, sched, opts, epoch: int, step: int, emas: dict, record: dict) -> None:
    # ``record``: this epoch's log line, kept so that a resume can restore a line a kill lost
    train_state = {"epoch": epoch, "step": step, "batch": opts.batch, "seed": opts.seed,
                   "torch_rng": torch.get_rng_state(), "record": dict(record)}
    save_checkpoint(out / "last.pt", model, extra={"optimizer": opt.state_dict(),
                                                  "scheduler": sched.state_dict(),
                                                  "train": train_state,
                                                  "ema": {ema_name(d): e.state_dict() for d, e in emas.items()}})
    trained = {"epochs": epoch + 1, "steps": step, "data": [str(d) for d in opts.data],
               "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    save_checkpoint(out / "model.pt", model, extra={"trained": trained})
    for d, e in emas.items():
        save_checkpoint(out / f"{ema_name(d)}.pt", e.module, extra={"trained": {**trained, "ema": d}})
