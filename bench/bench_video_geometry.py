"""How much depth a video's own motion carries: two-view triangulation vs the shipped network (prints numbers).

    python bench/bench_video_geometry.py                      # canyon, wall, rocks; seeds 500-502
    python bench/bench_video_geometry.py --kinds wall --gap 4

``uwdepth adapt`` (issue 13) teaches the network from the video alone, through view synthesis; it
can only teach what the frames' geometry determines. This measures that ceiling on the sequences
``bench/bench_adapt.py`` renders (same kinds, seeds and size). For frame pairs (k, k + gap),
every third k, on the DIS-flow correspondences that are forward-backward consistent
(:func:`uwprior.metrics.flow_correspondence`, at most 3 000 evenly spaced pixels per pair), the
depth of frame k is triangulated (``cv2.triangulatePoints``, z-depth in frame k) from

* ``estimated pose``: the essential matrix of the correspondences (``cv2.findEssentialMat``,
  RANSAC 0.5 px, known intrinsics) and ``cv2.recoverPose`` -- what a monocular method sees;
* ``true pose``: the rendered camera poses -- the best any view-synthesis objective could do
  with these correspondences;

and compared with the rendered z-depth <= 20 m at the same pixels (Pearson and Spearman ρ, mean
over pairs), beside the shipped ``fused`` network's relative depth at the same pixels. Where the
triangulation is worse than the network, the video cannot teach the network better depth.

A second table scores the targets of ``uwdepth adapt --geometry`` themselves
(:func:`uwprior.temporal.triangulated_depth` of frame k against k - G and k + G, G =
``--target-gap``, every pixel it determines; same frames k): the fraction of the frame they
cover, their Pearson / Spearman ρ against the rendered depth there, and the network's on the
same pixels.

A third table splits those target pixels of each frame into quartiles of the rendered depth and
gives, per quartile, the mean signed and the median absolute error of log depth after one median
scale per frame (``log Z - log z``, negative = nearer than rendered), for the targets and for the
network on the same pixels, and the targets' median parallax (degrees; mean over frames): where
far targets are biased, the geometry term pulls the far depth the wrong way.

``--flow NAME`` replaces the DIS flow (medium preset) that every table and ``uwdepth adapt`` use
by another OpenCV flow in this process (:data:`FLOWS`), to ask whether the far targets' bias is
the flow's: ``dis-full`` (DIS at full resolution, patch stride 2: the ``full`` preset of
:func:`uwprior.metrics.dis_flow`, ``uwdepth adapt --geometry-flow full``), ``dis-full-novar`` (the same
without the variational refinement, the smoothing step), ``deepflow``, ``rlof``, ``pca``,
``farneback`` (``cv2.optflow``, opencv-contrib).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

MAX_DEPTH = 20.0
POINTS = 3000


def _triangulate(K, R, t, p1, p2) -> np.ndarray:
    import cv2

    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([R, t.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, p1.T, p2.T)
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[2] / X[3]


def _scores(z, gt, net) -> tuple:
    from uwprior.metrics import pearson, spearman

    ok = np.isfinite(z) & (z > 0) & (gt > 0) & (gt <= MAX_DEPTH)
    if ok.sum() < 50:
        return (np.nan,) * 4
    return (pearson(z[ok], gt[ok]), spearman(z[ok], gt[ok]), pearson(net[ok], gt[ok]), spearman(net[ok], gt[ok]))


def _quartile_errors(z, gt, net, parallax) -> np.ndarray:
    """(4, 5): per quartile of ``gt`` (near to far) the mean and median |.| of the log error of
    ``z`` and of ``net``, each median-scaled over all the pixels given, and the median
    ``parallax`` (NaN when too few pixels)."""
    out = np.full((4, 5), np.nan)
    if len(gt) < 200:
        return out
    errs = []
    for x in (z, net):
        e = np.log(np.maximum(x, 1e-9)) - np.log(gt)
        errs.append(e - np.median(e))
    q = np.digitize(gt, np.quantile(gt, [0.25, 0.5, 0.75]))
    for i in range(4):
        s = q == i
        out[i] = (errs[0][s].mean(), np.median(np.abs(errs[0][s])), errs[1][s].mean(), np.median(np.abs(errs[1][s])),
                  np.median(parallax[s]))
    return out


def _dis(finest: int, stride: int, var_iters: int):
    def flow(a, b, **_):
        import cv2

        from uwprior.metrics import _gray8

        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setFinestScale(finest)
        dis.setPatchStride(stride)
        dis.setVariationalRefinementIterations(var_iters)
        return dis.calc(_gray8(a), _gray8(b), None)
    return flow


def _contrib(name: str):
    def flow(a, b, **_):
        import cv2

        from uwprior.metrics import _gray8

        ga, gb = _gray8(a), _gray8(b)
        if name == "deepflow":
            return cv2.optflow.createOptFlow_DeepFlow().calc(ga, gb, None)
        if name == "pca":
            return cv2.optflow.createOptFlow_PCAFlow().calc(ga, gb, None)
        if name == "rlof":
            return cv2.optflow.calcOpticalFlowDenseRLOF(cv2.cvtColor(ga, cv2.COLOR_GRAY2BGR),
                                                        cv2.cvtColor(gb, cv2.COLOR_GRAY2BGR), None)
        return cv2.calcOpticalFlowFarneback(ga, gb, None, 0.5, 4, 15, 5, 7, 1.5, 0)
    return flow


def _preset(name: str):
    from uwprior.metrics import dis_flow  # the library's own, bound before main() replaces it

    return lambda a, b, **_: dis_flow(a, b, preset=name)


#: ``--flow`` alternatives to :func:`uwprior.metrics.dis_flow` (``dis``: that one, unchanged)
FLOWS = {"dis": None, "dis-full": _preset("full"), "dis-full-novar": _dis(0, 2, 0),
         "deepflow": _contrib("deepflow"), "rlof": _contrib("rlof"), "pca": _contrib("pca"),
         "farneback": _contrib("farneback")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default="canyon,wall,rocks", help="scene kinds, one sequence each")
    ap.add_argument("--seed", type=int, default=500, help="seed of the first sequence (+1 for each next)")
    ap.add_argument("--mode", default="forward", choices=("forward", "down", "lateral"),
                    help="camera view of the sequences (simulate --sequence --mode; default forward)")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--gap", type=int, default=2, help="frames between the two views (default 2)")
    ap.add_argument("--target-gap", type=int, default=2,
                    help="frame gap of the adapt --geometry targets in the second table (default 2, adapt's)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--work", default=None, help="folder for the sequences (default: a temporary one)")
    ap.add_argument("--flow", default="dis", choices=tuple(FLOWS),
                    help="optical flow for every table (default dis: uwprior.metrics.dis_flow)")
    args = ap.parse_args()
    if FLOWS[args.flow] is not None:
        import uwprior.metrics

        uwprior.metrics.dis_flow = FLOWS[args.flow]  # flow_correspondence looks it up at each call

    import cv2
    import torch

    torch.set_num_threads(args.threads)
    from uwdepth.refine.infer import Predictor
    from uwprior.io import open_dataset
    from uwprior.metrics import flow_correspondence
    from uwprior.synth import write_dataset
    from uwprior.synth.camera import read_poses
    from uwprior.temporal import triangulated_depth

    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_geometry_"))
    net = Predictor(None)
    table = []
    for i, kind in enumerate(k.strip() for k in args.kinds.split(",")):
        seed = args.seed + i
        folder = work / (f"{kind}_{seed}" + ("" if args.mode == "forward" else f"_{args.mode}"))
        if not (folder / "dataset.json").is_file():
            write_dataset(folder, kind="sequence", n=args.frames, seed=seed, size=(240, 320), scene_kind=kind,
                          mode=args.mode, overwrite=True)
        ds = open_dataset(folder)
        if len(ds.stems) != args.frames:
            # a folder an earlier run rendered with other options: refused, not scored
            raise SystemExit(f"{folder}: rendered earlier with {len(ds.stems)} frames"
                             f"; give another --work folder")
        k = ds.intrinsics
        K = np.array([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
        poses = read_poses(ds.root / "poses.txt")  # camera-to-world
        samples = [ds.load(s) for s in ds.stems]
        est, true, flow_px, base_m, tgt, quart = [], [], [], [], [], []
        for a in range(0, len(samples) - args.gap, 3):
            b = a + args.gap
            mx, my, valid = flow_correspondence(samples[a].rgb, samples[b].rgb)
            ys, xs = np.nonzero(valid)
            if len(ys) < 50:
                continue
            sel = np.linspace(0, len(ys) - 1, min(POINTS, len(ys))).astype(int)
            ys, xs = ys[sel], xs[sel]
            p1 = np.stack([xs, ys], 1).astype(np.float64)
            p2 = np.stack([mx[ys, xs], my[ys, xs]], 1).astype(np.float64)
            gt = samples[a].depth[ys, xs]
            dn = net.relative(samples[a].rgb)
            d = dn[ys, xs]
            others = [samples[j].rgb for j in (a - args.target_gap, a + args.target_gap) if 0 <= j < len(samples)]
            r = triangulated_depth(samples[a].rgb, others, K, return_parallax=True)
            z, theta = r if r is not None else (None, None)
            g = samples[a].depth
            if z is None:
                tgt.append((0.0,) + (np.nan,) * 4)
            else:
                cov = np.isfinite(z) & (g > 0) & (g <= MAX_DEPTH)
                tgt.append((float(np.isfinite(z).mean()),) + _scores(z[cov], g[cov], dn[cov]))
                quart.append(_quartile_errors(z[cov], g[cov], dn[cov], theta[cov]))
            flow_px.append(float(np.median(np.hypot(*(p2 - p1).T))))
            T = np.linalg.inv(poses[b]) @ poses[a]  # frame a's camera -> frame b's
            base_m.append(float(np.linalg.norm(T[:3, 3])))
            true.append(_scores(_triangulate(K, T[:3, :3], T[:3, 3], p1, p2), gt, d))
            try:  # degenerate correspondences (e.g. an over-smooth flow) make the solver assert
                E, inl = cv2.findEssentialMat(p1, p2, K, cv2.RANSAC, 0.999, 0.5)
            except cv2.error:
                E = None
            if E is None or E.shape[0] < 3:
                est.append((np.nan,) * 4)
                continue
            _, R, t, m = cv2.recoverPose(E[:3], p1, p2, K, mask=inl.copy())
            m = m.ravel() > 0
            z = np.full(len(p1), np.nan)
            z[m] = _triangulate(K, R, t, p1[m], p2[m])
            est.append(_scores(z, gt, d))
        e, t = np.nanmean(np.array(est), 0), np.nanmean(np.array(true), 0)
        name = folder.name
        print(f"{name}: {len(true)} pairs, gap {args.gap}, median flow {np.median(flow_px):.1f} px, "
              f"baseline {np.median(base_m):.2f} m", flush=True)
        qm = np.nanmean(np.array(quart), 0) if quart else np.full((4, 5), np.nan)
        table.append((name, e, t, np.nanmean(np.array(tgt), 0), qm))

    print(f"\n| sequence | estimated pose: Pearson / Spearman | true pose | shipped `fused` (same pixels) |\n|---|---|---|---|")
    for name, e, t, _, _ in table:
        print(f"| {name} | {e[0]:.3f} / {e[1]:.3f} | {t[0]:.3f} / {t[1]:.3f} | {t[2]:.3f} / {t[3]:.3f} |")
    print(f"(z-depth <= {MAX_DEPTH:g} m, flow-consistent pixels of frame k, pairs k, k+{args.gap}; sequences in {work})")
    print(f"\n| sequence | adapt --geometry targets: cover | Pearson / Spearman | shipped `fused` (same pixels) |"
          f"\n|---|---|---|---|")
    for name, _, _, g, _ in table:
        print(f"| {name} | {g[0]:.2f} | {g[1]:.3f} / {g[2]:.3f} | {g[3]:.3f} / {g[4]:.3f} |")
    print(f"(triangulated_depth of frame k against k-{args.target_gap} and k+{args.target_gap})")
    print("\n| sequence | depth quartile | targets: mean / median abs log error | shipped `fused` (same pixels) | parallax (median) |"
          "\n|---|---|---|---|---|")
    for name, _, _, _, q in table:
        for i, label in enumerate(("nearest", "2nd", "3rd", "farthest")):
            print(f"| {name if i == 0 else ''} | {label} | {q[i, 0]:+.3f} / {q[i, 1]:.3f} | {q[i, 2]:+.3f} / {q[i, 3]:.3f} | {q[i, 4]:.1f}° |")
    print("(log Z - log z after one median scale per frame, on the target pixels of the second table; mean over frames)")


if __name__ == "__main__":
    import sys

    from uwprior.errors import InputError

    try:
        main()
    except InputError as exc:  # a wrong --kinds or --work folder: one line, exit 1
        sys.exit(f"bench_video_geometry: {exc}")
