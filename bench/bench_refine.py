"""Speed and memory of the refine network (prints numbers; no assertions).

    python bench/bench_refine.py [--threads 2] [--repeats 10]

* ms per 480x640 frame through ``model.infer`` (resize, prior maps, network, resize back), the
  shipped default model and every variant, and ``ulad-paper`` (the released ULAD-Depth sizes,
  random weights, which run at 480x640) in the same process;
* parameter counts;
* one training step (forward, Eq. 11 loss, backward, AdamW) at batch 4, 240x320;
* peak RSS of ``uwdepth predict IMAGE`` in a fresh subprocess (ru_maxrss of the child).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IMAGE = ROOT / "data_samples" / "underwater" / "rgb" / "0000.png"


def _median_ms(fn, repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1000.0 * statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--no-rss", action="store_true")
    ap.add_argument("--wait-policy", choices=("PASSIVE", "ACTIVE", "default"), default="PASSIVE",
                    help="OMP_WAIT_POLICY (default PASSIVE: on a machine whose cores are shared, "
                         "spinning OpenMP threads make 2-thread runs up to 50x slower)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    if args.wait_policy != "default":
        os.environ["OMP_WAIT_POLICY"] = args.wait_policy
    import cv2
    import torch

    from uwprior.io import read_rgb
    from uwdepth.refine.config import config_for
    from uwdepth.refine.losses import relative_target, total_loss
    from uwdepth.refine.model import WEIGHTS_DIR, count_parameters, create_model, load_model

    torch.set_num_threads(args.threads)
    rgb = cv2.resize(read_rgb(IMAGE), (640, 480), interpolation=cv2.INTER_LINEAR)
    from uwdepth.cli._runtime import cpu_description

    print(f"CPU: {cpu_description()}")
    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, load average "
          f"{os.getloadavg()[0]:.2f} (other processes on the machine)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, input 480x640 "
          f"({IMAGE.name} resized), median of {args.repeats}")
    print("\n## ms per 480x640 frame, model.infer incl. prior maps and resizing")
    results = {}
    for name in ("fused", "rgb", "prior"):
        path = WEIGHTS_DIR / f"{name}.pt"
        if path.is_file():
            model, _ = load_model(path)
            results[name] = (_median_ms(lambda: model.infer(rgb), args.repeats), count_parameters(model))
            print(f"{name:11s} shipped   {results[name][0]:8.1f} ms   {results[name][1] / 1e6:.3f} M params")
    paper, _ = create_model(config_for("ulad-paper"))
    paper.eval()
    reps = max(3, args.repeats // 3)
    results["ulad-paper"] = (_median_ms(lambda: paper.infer(rgb), reps, warmup=1), count_parameters(paper))
    print(f"{'ulad-paper':11s} random    {results['ulad-paper'][0]:8.1f} ms   "
          f"{results['ulad-paper'][1] / 1e6:.3f} M params  (runs at 480x640)")
    if "fused" in results:
        print(f"speed-up fused vs ulad-paper: {results['ulad-paper'][0] / results['fused'][0]:.1f}x")
        from uwdepth.refine.model import prior_stack

        c = load_model(WEIGHTS_DIR / "fused.pt")[0].config
        small = cv2.resize(rgb, (c.input_size[1], c.input_size[0]), interpolation=cv2.INTER_AREA)
        ms = _median_ms(lambda: prior_stack(small, c.prior_maps, patch=c.prior_patch,
                                            ais_variant=c.ais_variant), args.repeats)
        print(f"  of which the AIS prior stack at {c.input_size[0]}x{c.input_size[1]}: {ms:.1f} ms")

    print("\n## one training step, batch 4, 240x320 (forward + Eq. 11 loss + backward + AdamW)")
    for name in ("fused", "rgb", "prior"):
        model, _ = create_model(config_for(name))
        model.train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=5e-3)
        g = torch.Generator().manual_seed(0)
        img = torch.rand(4, 3, 240, 320, generator=g)
        prior = torch.rand(4, model.config.prior_channels, 240, 320, generator=g) if model.config.uses_prior else None
        depth = torch.rand(4, 1, 240, 320, generator=g) * 5 + 0.5
        mask = depth > 0
        target = relative_target(depth, mask)

        def step():
            pred = model(img if model.config.uses_rgb else None, prior)["depth"]
            loss, _ = total_loss(img, pred, target, mask)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        print(f"{name:11s} {_median_ms(step, max(3, args.repeats // 2), warmup=1):8.1f} ms per step")

    if not args.no_rss and (WEIGHTS_DIR / "fused.pt").is_file():
        print("\n## peak RSS of `uwdepth predict IMAGE` (fresh process)")
        with tempfile.TemporaryDirectory() as tmp:
            env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "uwdepth.cli.main", "predict", str(IMAGE),
                                "--out", tmp, "--no-progress", "--threads", str(args.threads)],
                               env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t
            rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
            print(f"exit {r.returncode}, wall {wall:.1f} s (incl. imports), peak RSS {rss:.0f} MB")
            if r.returncode:
                print(r.stderr.strip()[-500:])


if __name__ == "__main__":
    main()
