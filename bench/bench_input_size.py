"""The network's internal resolution at inference: accuracy and time per size (prints numbers).

    python bench/bench_input_size.py --data ../shared/data/underwater/flsea_dev,runs/data/val_tum2,runs/data/val_murky \
        [--sizes 192x256,240x320,288x384,360x480] [--model refine/weights/fused.pt]

The shipped networks were trained at 240x320 (``ModelConfig.input_size``) and resize every image
to it. This runs the same weights at other sizes (the AIS patch scaled with the height, odd, as
``prior_patch`` 7 at 240 rows) and scores each on every folder with the protocol of
``bench/learning_curve.py`` (per-image least-squares scale + shift, mean abs_rel and Spearman of
relative depth, larger = farther), plus the median ``DepthNet.infer`` time of one 480x640 frame
at one thread. A size other than the training one is only worth it if it helps on folders the
network was not trained on, at a cost inside the speed budget.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="comma-separated dataset folders")
    ap.add_argument("--sizes", default="192x256,240x320,288x384,360x480")
    ap.add_argument("--model", default=None, help="checkpoint (default: the shipped fused)")
    ap.add_argument("--max-images", type=int, default=60)
    a = ap.parse_args(argv)
    import numpy as np
    import torch

    from uwdepth.refine.model import DEFAULT_WEIGHTS, Preprocess, load_model
    from uwprior.evaluation import evaluate
    from uwprior.io import read_rgb

    torch.set_num_threads(1)
    net, _ = load_model(a.model or DEFAULT_WEIGHTS)
    net.eval()
    base = net.config
    folders = [d for d in a.data.split(",") if d]
    img = read_rgb(ROOT / "data_samples" / "underwater" / "rgb" / "0000.png")
    import cv2

    img = cv2.resize(img, (640, 480), interpolation=cv2.INTER_LINEAR)
    print(f"model {Path(a.model or DEFAULT_WEIGHTS).name} (trained at {base.input_size[0]}x{base.input_size[1]}, "
          f"patch {base.prior_patch}); load average {os.getloadavg()[0]:.2f}")
    print("size patch ms/frame " + " ".join(f"{Path(d).name}:abs_rel/rho" for d in folders))
    for spec in a.sizes.split(","):
        h, w = (int(v) for v in spec.lower().split("x"))
        patch = max(3, int(round(base.prior_patch * h / base.input_size[0])) | 1)
        net.config = dataclasses.replace(base, input_size=(h, w), prior_patch=patch)
        net.preprocess = Preprocess(net.config)
        net.infer(img)
        ts = []
        for _ in range(7):
            t = time.perf_counter()
            net.infer(img)
            ts.append(time.perf_counter() - t)
        cells = []
        for d in folders:
            m = evaluate(d, {"net": net.infer}, align="lstsq", max_images=a.max_images,
                         on_invalid="skip").mean("net")
            cells.append(f"{m['abs_rel']:.3f}/{m['spearman']:.3f}")
        print(f"{h}x{w} {patch} {1000 * float(np.median(ts)):.1f} " + " ".join(cells), flush=True)
    net.config = base
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
