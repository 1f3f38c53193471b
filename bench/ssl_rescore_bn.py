"""Re-score an SSL DepthNet checkpoint with its BatchNorm statistics recomputed ("precise BN").

For checkpoints written with ``precise_bn=0`` (or before ``TrainConfig.precise_bn`` existed):
prints held-out Pearson rho (the ``bench/ssl_ablation.py`` held-out frames and metrics) as saved,
then after replacing every BatchNorm's running mean/variance by the exact statistics over 200
training frames (seeds 0-19 x 10 frames of the same renderer, no augmentation).

    OMP_NUM_THREADS=1 python bench/ssl_rescore_bn.py RUN/gradient/model.pt
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ssl_ablation import render, score  # noqa: E402


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: ssl_rescore_bn.py MODEL.pt", file=sys.stderr)
        return 2
    from uwdepth.refine.ssl import load_depthnet
    from uwdepth.refine.ssl.data import _resize, enhance

    torch.set_num_threads(1)
    m = load_depthnet(argv[0])
    test = render(range(1000, 1008), 6, (128, 160))
    r = score(m, test)
    print(f"as saved:   rho {r['pearson']:.3f} abs_rel {r['abs_rel']:.3f}", flush=True)
    frames = [_resize(f, m.size) for _, fr, _, _ in render(range(20), 10, (128, 160)) for f in fr]
    if m.cfg.enh_fp:
        frames = [enhance(f) for f in frames]
    x = torch.from_numpy(np.ascontiguousarray(np.stack(frames).transpose(0, 3, 1, 2)))
    bns = [b for b in m.net.modules() if isinstance(b, torch.nn.BatchNorm2d)]
    for b in bns:
        b.reset_running_stats()
        b.momentum = None
    m.net.train()
    with torch.no_grad():
        for i in range(0, len(x), 8):
            m.net(x[i:i + 8])
    m.net.eval()
    r = score(m, test)
    per = ", ".join(f"{k} {v:.2f}" for k, v in r["pearson_per_sequence"].items())
    print(f"precise BN: rho {r['pearson']:.3f} abs_rel {r['abs_rel']:.3f} ({per})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
