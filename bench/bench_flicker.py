"""Flicker and accuracy of per-frame vs temporally consistent network depth on sequences (prints numbers).

    uwdepth simulate --sequence 40 --sequences 3 --seed 500 --fish --out SEQS
    python bench/bench_flicker.py SEQS/seq_0000 SEQS/seq_0001 SEQS/seq_0002 [--smooth 0.5] [--threads 2] [--repeat 3]

For each sequence folder (``rgb/``, ``depth/``, ``poses.txt``, intrinsics in ``dataset.json``)
the shipped network (``uwdepth predict``'s default model) predicts every frame; the variants are

* ``per-frame``: the network's relative depth of each frame as it is (what ``predict`` wrote
  before issue 13);
* ``consistent``: :class:`uwprior.temporal.VideoDepth` (chained robust scale + shift through DIS
  flow, one scale for the video: ``predict VIDEO``'s default);
* ``consistent+smooth``: the same with ``smooth`` (``predict --temporal-smooth``);
* ``consistent+window``: ``consistent`` followed by :class:`uwprior.temporal.TemporalWindow`
  (radius ``--window``, the flow-guided mean of frames k-R..k+R: ``predict VIDEO``'s default);
* ``truth`` and ``constant``: ground truth and a constant map, the floor and a sanity row.

Scores: ``flicker`` = :func:`uwprior.metrics.sequence_flicker` with the pose correspondence (one
least-squares scale + shift per sequence fitted to ground truth <= 20 m, then mean over
consecutive pairs of |D~_{k+1} - D_k| / D_k); ``flow flicker`` = the same through DIS flow (no
poses, no ground-truth alignment, true depth change included); ``rho`` = mean over frames of
Pearson's r of the prediction *before* alignment with ground truth <= 20 m.

Times (ms per frame of the network, and of each variant on top of it): a warm-up on the first
frames of the first sequence, not timed, runs the network and every variant first (torch's
first-call costs, the prior maps' Numba kernels, OpenCV's flow); then each is timed ``--repeat``
times (default 3) and the median is printed with [min-max]; the scores are those of the first
repeat's outputs. The machine's load average is printed before and after: on a shared machine,
compare only times taken at similar load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

MAX_DEPTH = 20.0
#: frames of the first sequence the warm-up runs through
WARMUP_FRAMES = 3


def _timed(fn, repeat: int):
    """``(result of the first call, seconds of each call)`` of ``repeat`` calls of ``fn``."""
    first, secs = None, []
    for i in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        secs.append(time.perf_counter() - t0)
        if i == 0:
            first = out
    return first, secs


def _ms(secs, frames: int) -> str:
    """Median ms per frame of ``secs`` over ``frames`` frames, with [min-max]."""
    ms = [1000 * t / frames for t in secs]
    return f"{statistics.median(ms):.0f} ms/frame [{min(ms):.0f}-{max(ms):.0f}]"


def _load() -> str:
    a = os.getloadavg()
    return f"{a[0]:.2f} / {a[1]:.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sequences", nargs="+")
    ap.add_argument("--smooth", type=float, default=0.3)
    ap.add_argument("--leak", type=float, default=None, help="VideoDepth leak (default uwprior.temporal.LEAK)")
    ap.add_argument("--leak-shift", type=float, default=None, help="VideoDepth leak_shift (default LEAK_SHIFT)")
    ap.add_argument("--window", type=int, default=None, help="TemporalWindow radius (default WINDOW_RADIUS)")
    ap.add_argument("--window-smooth", type=float, default=0.0,
                    help="smooth of the VideoDepth before the window (predict --temporal-smooth with the window)")
    ap.add_argument("--agree", type=float, default=None, help="TemporalWindow agree (default WINDOW_AGREE)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--model", default=None)
    ap.add_argument("--camera", choices=("none", "dataset", "default"), default="none",
                    help="move warped depth by the camera motion (PnP on the flow, uwprior.temporal.warp_depth): "
                         "intrinsics from dataset.json, or a default of --fov degrees; none = flow-only warp")
    ap.add_argument("--fov", type=float, default=60.0, help="--camera default: horizontal field of view (deg)")
    ap.add_argument("--repeat", "--repeats", dest="repeat", type=int, default=3,
                    help="timed runs of the network and of each variant; the median is printed (default 3)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    load0 = _load()
    import torch

    torch.set_num_threads(args.threads)
    from uwdepth.refine.infer import Predictor
    from uwprior.io import open_dataset
    from uwprior.metrics import evaluate_depth, sequence_flicker
    from uwprior.synth.camera import read_poses
    from uwprior.temporal import WINDOW_AGREE, WINDOW_RADIUS, TemporalWindow, VideoDepth

    predictor = Predictor(args.model)
    names = ("per-frame", "consistent", "consistent+smooth", "consistent+window", "truth", "constant")
    radius = WINDOW_RADIUS if args.window is None else args.window
    agree = WINDOW_AGREE if args.agree is None else args.agree
    rows = {n: [] for n in names}
    leaks = {k: v for k, v in (("leak", args.leak), ("leak_shift", args.leak_shift)) if v is not None}

    def network(rgbs):
        return [predictor(rgb).depth for rgb in rgbs]

    def consistent(rgbs, raw, cam, **kw):
        vd = VideoDepth(**kw, **leaks, K=cam)
        return [vd(rgb, d) for rgb, d in zip(rgbs, raw)]

    def windowed(rgbs, raw, cam):
        vd, win = VideoDepth(**leaks, K=cam, smooth=args.window_smooth), TemporalWindow(radius, agree=agree, K=cam)
        smoothed = []
        for rgb, d in zip(rgbs, raw):
            depth = vd(rgb, d)
            smoothed += [o for _, o in win.push(vd.last_gray, depth, vd.last_flows)]
        return smoothed + [o for _, o in win.flush()]

    print(f"load average before {load0} (1 / 5 min); times: median of {args.repeat} repeat(s) [min-max]")
    for i, folder in enumerate(args.sequences):
        ds = open_dataset(folder)
        poses = read_poses(ds.root / "poses.txt")
        k = ds.intrinsics
        K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
        samples = [ds.load(s) for s in ds.stems]
        from uwprior.temporal import default_camera
        cam = {"none": None, "dataset": K, "default": default_camera(*samples[0].rgb.shape[:2], args.fov)}[args.camera]
        rgbs, gts = [s.rgb for s in samples], [s.depth for s in samples]
        if i == 0:  # first calls: torch, the prior maps' Numba kernels, OpenCV's flow
            t0 = time.perf_counter()
            few = rgbs[:WARMUP_FRAMES]
            warm = network(few)
            consistent(few, warm, cam)
            consistent(few, warm, cam, smooth=args.smooth)
            windowed(few, warm, cam)
            print(f"warm-up (not timed): the network and every variant on {len(few)} frame(s) of "
                  f"{ds.root.name}, {time.perf_counter() - t0:.1f} s")
        raw, t_net = _timed(lambda: network(rgbs), args.repeat)
        out = {"per-frame": raw, "truth": gts, "constant": [np.ones_like(g) for g in gts]}
        for name, kw in (("consistent", {}), ("consistent+smooth", {"smooth": args.smooth})):
            out[name], secs = _timed(lambda: consistent(rgbs, raw, cam, **kw), args.repeat)
            print(f"{ds.root.name}: {name}: {_ms(secs, len(rgbs))} on top of the network's "
                  f"{_ms(t_net, len(rgbs))}")
        out["consistent+window"], secs = _timed(lambda: windowed(rgbs, raw, cam), args.repeat)
        print(f"{ds.root.name}: consistent+window (radius {radius}, agree {agree:g}): {_ms(secs, len(rgbs))} "
              "on top of the network")
        for name in names:
            fl = sequence_flicker(out[name], gts, poses=poses, K=K, max_depth=MAX_DEPTH)
            ff = sequence_flicker(out[name], rgbs=rgbs)
            rho = (float(np.mean([evaluate_depth(d, g, max_depth=MAX_DEPTH)["pearson"]
                                  for d, g in zip(out[name], gts)])) if name != "constant" else 0.0)
            rows[name].append((fl["flicker"], ff["flicker"], rho))
            print(f"{ds.root.name}: {name:18s} flicker {fl['flicker']:.4f}  flow flicker {ff['flicker']:.4f}  "
                  f"rho {rho:.3f}")
    print(f"\n| variant | flicker (pose) | flow flicker | rho (<= {MAX_DEPTH:g} m) |\n|---|---|---|---|")
    for name in names:
        a = np.array(rows[name])
        print(f"| {name} | {a[:, 0].mean():.4f} | {a[:, 1].mean():.4f} | {a[:, 2].mean():.3f} |")
    base = np.array(rows["per-frame"]).mean(0)
    for name in ("consistent", "consistent+smooth", "consistent+window"):
        a = np.array(rows[name]).mean(0)
        print(f"{name}: flicker x{a[0] / base[0]:.2f} of per-frame, rho {a[2] - base[2]:+.3f}; "
              f"target (flicker <= 0.5x, rho no worse) {'met' if a[0] <= 0.5 * base[0] and a[2] >= base[2] - 1e-3 else 'NOT met'}")
    print(f"load average after {_load()} (1 / 5 min)")


if __name__ == "__main__":
    main()
