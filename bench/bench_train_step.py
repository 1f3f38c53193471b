"""Time of one supervised training step, by part (prints numbers; no assertions).

    python bench/bench_train_step.py [--variant fused] [--batch 4] [--threads 2] [--steps 12]
                                     [--data DIR] [--coords] [--rgb-width W] [--prior-width W]
                                     [--decoder-channels C,C,C,C] [--input-size HxW]

One step of ``uwdepth train`` (:mod:`uwdepth.refine.train`) at 240x320 (or ``--input-size``): loading ``--batch``
augmented samples with their prior maps (``DepthFolders``, as the loader does with
``--workers 0``), forward, the Eq. (11) loss, backward with gradient clipping, AdamW and the
schedule step (``runs.optimizer_step``). Without ``--data`` a folder of 16 procedural renders is
made first (``uwprior.synth``, seed 5). Medians over ``--steps`` steps after two warm-up steps;
the load average is printed (on a shared machine compare numbers at similar load), and the CPU
time (all threads) of a whole step beside its wall time.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="fused")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--data", default=None)
    ap.add_argument("--coords", action="store_true", help="row/column input channels (the shipped fused has them)")
    ap.add_argument("--rgb-width", type=float, default=None)
    ap.add_argument("--prior-width", type=float, default=None)
    ap.add_argument("--decoder-channels", default=None, help="e.g. 128,96,64,48 (as uwdepth train)")
    ap.add_argument("--input-size", default=None, help="network input size HxW (as uwdepth train; default 240x320)")
    ap.add_argument("--layout", choices=("channels_last", "contiguous"), default="channels_last",
                    help="memory format of weights and inputs (uwdepth train uses channels_last)")
    args = ap.parse_args()
    from uwdepth.cli.train import decoder_channels, input_size
    from uwprior.errors import InputError

    try:
        chans = decoder_channels(args.decoder_channels) if args.decoder_channels else None
        size = input_size(args.input_size) if args.input_size else None
    except InputError as exc:
        ap.error(str(exc))
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    from uwdepth.refine.config import config_for
    from uwdepth.refine.data import DepthFolders, collate
    from uwdepth.refine.losses import relative_target, total_loss
    from uwdepth.refine.model import DepthNet
    from uwdepth.refine.runs import optimizer_step, warmup_cosine

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            from uwprior import synth

            data = str(Path(tmp) / "train")
            synth.write_dataset(data, kind="procedural", n=16, seed=5, size=(240, 320), water="random")
        torch.manual_seed(0)
        fields = {"coords": True} if args.coords else {}
        for name in ("rgb_width", "prior_width"):
            if getattr(args, name) is not None:
                fields[name] = getattr(args, name)
        if chans:
            fields["decoder_channels"] = chans
        if size:
            fields["input_size"] = size
        cfg = config_for(args.variant, **fields)
        model = DepthNet(cfg)
        model.train()
        fmt = torch.channels_last if args.layout == "channels_last" else torch.contiguous_format
        model = model.to(memory_format=fmt)
        ds = DepthFolders([data], model.preprocess, size=tuple(cfg.input_size), augment=True, seed=0)
        try:  # the optimiser uwdepth train builds (older versions: plain AdamW)
            from uwdepth.refine.train import make_optimizer
        except ImportError:
            def make_optimizer(m, **kw):
                return torch.optim.AdamW(m.parameters(), **kw)
        opt = make_optimizer(model, lr=1e-4, weight_decay=5e-3)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: warmup_cosine(s, 1000, 10))
        parts = {k: [] for k in ("data", "forward", "loss", "backward+step", "step (wall)", "step (cpu)")}
        for i in range(args.steps + 2):
            c0, t0 = time.process_time(), time.perf_counter()
            batch = collate([ds[(i * args.batch + j) % len(ds)] for j in range(args.batch)])
            t1 = time.perf_counter()
            depth = batch["depth"]
            mask = depth > 0
            target = relative_target(depth, mask)
            rgb, prior = (batch[k].contiguous(memory_format=fmt) if k in batch else None for k in ("rgb", "prior"))
            pred = model(rgb if cfg.uses_rgb else None, prior)["depth"]
            t2 = time.perf_counter()
            loss, _ = total_loss(batch["rgb"], pred, target, mask)
            t3 = time.perf_counter()
            optimizer_step(loss, model, opt, sched)
            t4 = time.perf_counter()
            if i >= 2:
                for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0, time.process_time() - c0)):
                    parts[k].append(1000.0 * v)
    n_par = sum(p.numel() for p in model.parameters())
    from uwdepth.cli._runtime import cpu_description

    print(f"CPU: {cpu_description()}")
    print(f"one training step, {args.variant} ({n_par / 1e6:.3f} M parameters; {fields or 'preset'}), batch {args.batch}, {cfg.input_size[0]}x{cfg.input_size[1]}, {args.layout}, "
          f"{torch.get_num_threads()} threads, median of {args.steps}; load average {os.getloadavg()[0]:.2f}")
    for k, v in parts.items():
        print(f"  {k:14s} {statistics.median(v):7.1f} ms   (min {min(v):.1f})")


if __name__ == "__main__":
    main()
