"""Is a self-supervised model limited by its objective or by learning? Loss of the truth vs the model.

For triplets of the training sequences of ``bench/ssl_ablation.py`` (same seeds, waters and camera
effects), evaluates the model's own loss terms (photometric Eq. 2 after min-reprojection and
auto-masking, depth/flow consistency Eqs. 5-6) for (a) the checkpoint's DepthNet and PoseNet
and (b) the renderer's ground-truth depth and camera motion (scaled to the checkpoint's depth
range). If (b) is far lower than (a), the objective does prefer the true geometry and the model
has not found it.

    OMP_NUM_THREADS=1 python bench/ssl_diagnose.py out/ssl_ablation/gradient/checkpoint.pt
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ssl_ablation import EFFECTS, WATERS  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", help="checkpoint.pt of a train-ssl run (needs the PoseNet)")
    p.add_argument("--seqs", type=int, default=5, help="training sequences 0, 2, 4, ... to use")
    args = p.parse_args(argv)

    import uwdepth.refine.ssl.train as T
    from uwdepth.refine.ssl.data import Sequence, TripletSet, _resize
    from uwprior.synth.sequence import render_sequence

    from uwdepth.refine.runs import read_checkpoint

    ck = read_checkpoint(args.checkpoint, kinds=(T.CHECKPOINT_KIND,))
    if "pose_state" not in ck:
        raise SystemExit(f"{args.checkpoint}: no PoseNet state (pass checkpoint.pt, not model.pt)")
    d = dict(ck["config"]["train"])
    cfg = T.TrainConfig.from_dict(d | {"init_encoder": None, "augment": False})
    depth_net, pose_net = T.build_models(cfg)
    depth_net.load_state_dict(ck["depth_state"])
    pose_net.load_state_dict(ck["pose_state"])
    depth_net.eval(), pose_net.eval()
    mc = cfg.model.depth
    lo, hi = 1.0 / mc.max_depth, 1.0 / mc.min_depth
    size = (cfg.height, cfg.width)

    class TrueDepth(torch.nn.Module):  # DepthNet stand-in returning the true disparity at every scale
        config = mc

        def __init__(self, depth):
            super().__init__()
            self.d = depth

        def forward(self, x):
            disp = (1.0 / self.d - lo) / (hi - lo)
            return [torch.nn.functional.interpolate(disp, scale_factor=0.5 ** s, mode="area") if s else disp
                    for s in range(mc.scales)]

    rows = []
    for s in range(0, 2 * args.seqs, 2):
        fr = list(render_sequence(s, 5, (128, 160), water=WATERS[s % len(WATERS)], mode="forward",
                                  fish=False, speed_m=0.15, effects=EFFECTS))
        ts = TripletSet([Sequence(f"seq{s}", [f["rgb"].astype(np.float32) for f in fr], fr[0]["camera"].K)], size)
        for t in (1, 2, 3):
            batch = ts.batch([t - 1])
            gt = fr[t]["depth"]
            valid = gt > 0
            scale = 3.0 / float(np.median(gt[valid]))  # into the net's range; translation scaled alike
            dd = _resize(np.where(valid, gt, 1e4).astype(np.float32)[..., None].repeat(3, 2), size)[..., 0]
            dd = np.clip(dd * scale, mc.min_depth, mc.max_depth)
            poses = []
            for j in (t - 1, t + 1):
                M = np.linalg.inv(fr[j]["pose"]) @ fr[t]["pose"]
                M[:3, 3] *= scale
                poses.append(torch.from_numpy(M).float()[None])
            orig = T.predict_poses
            T.predict_poses = lambda _net, _frames: poses
            try:
                with torch.no_grad():
                    truth = T.compute_losses(TrueDepth(torch.from_numpy(dd)[None, None]), None, batch, cfg)
            finally:
                T.predict_poses = orig
            with torch.no_grad():
                model = T.compute_losses(depth_net, pose_net, batch, cfg)
            rows.append((truth.photometric, model.photometric, truth.consistency, model.consistency))
    r = np.mean(rows, 0)
    print(f"{len(rows)} training triplets; loss terms of the truth vs the model")
    print(f"photometric  truth {r[0]:.4f}  model {r[1]:.4f}")
    print(f"consistency  truth {r[2]:.3f}  model {r[3]:.3f}  (Eqs. 5-6, summed over both sources)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
