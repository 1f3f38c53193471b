"""Score a training run's snapshots on several dataset folders: the learning curve of issue 11.

    python bench/learning_curve.py runs/fused_x3 [runs/fused_survey_x3 ...] \
        --data ../shared/data/underwater/flsea_dev,runs/data/val_tum2,runs/sparse_data/val \
        [--extra refine/weights/fused.pt] [--out runs/curve.json] [--view forward]

For every ``RUN/epoch_*.pt`` (``uwdepth train --keep-every``) and ``RUN/model.pt`` (and every
``--extra`` checkpoint) prints the mean per-image abs_rel and Spearman rho after per-image
least-squares scale + shift alignment (the protocol of ``uwdepth evaluate --align lstsq``) on
each folder, plus the image-row baseline for reference, and the training step of the snapshot.
Depth is relative (larger = farther); ground truth in metres, every valid pixel scored.
Single-threaded (``OMP_NUM_THREADS=1``), so it can run beside a training run.

``--view forward`` scores only the frames of a synthetic folder whose ``meta/<stem>.json`` says
``view.mode`` is ``forward`` (the procedural renders mix forward- and down-looking cameras; down
views vary so little in depth that their Spearman rho is near noise for every method: issue 11,
refine/weights/README.md); a folder without such metadata (flsea_dev, the in-air ``val_tum2``) is
scored whole. The folder names then carry ``[forward: n]``, the frames kept.

An ``--extra`` entry ``A.pt+B.pt`` scores the ensemble of those checkpoints: the mean of their
relative depths per image (each as its network gives it, in [1e-4, 1]; no per-image
normalisation), then aligned as one prediction (issue 11: are two training seeds together better
than either?).

Each folder's label carries the number of frames scored; a last column gives the unweighted mean
over the synthetic folders (``dataset.json`` medium "synthetic ..."), the number recipes and
checkpoints are chosen on; flsea_dev is reported, never averaged in.

``--row-agreement`` also prints, per folder, the mean per-image Spearman rho between each
network's prediction and the image row (farther = higher in the frame, the row baseline) over
every pixel: 1 = the network ranks pixels exactly as the row baseline does. The shipped
network scores 0.94-0.99 here while the ground truth agrees with the row by 0.65-0.84 (issue 11:
the row shortcut; ``uwdepth train --roll`` is meant to break it).

``--degrade jpeg:Q`` / ``blur:S`` / ``motion:L`` feeds every network (not the row baseline,
which ignores the image) a JPEG re-encoding at quality Q, a Gaussian blur of sigma S px or a
horizontal motion blur of L px of each frame at its own resolution
(:func:`uwdepth.refine.data.jpeg_roundtrip`, ``defocus_blur``, ``motion_blur``: those of ``uwdepth train --camera-aug``):
how much do the camera's degradations cost a network, and does ``--camera-aug`` buy it back?

``--roll-tta DEG`` scores each network with roll test-time averaging instead: it also predicts
the frame rolled by -DEG and +DEG degrees about the image centre (:func:`uwdepth.refine.data.roll_camera`,
reflected borders), rolls those depths back and averages the three where they cover the pixel
(issue 11: if the network leans on the image row, averaging over rolls might lean less; three
network passes per frame).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def view_stems(root, mode: str, max_images: int) -> set | None:
    """Stems among the first ``max_images`` of a dataset folder whose ``meta/<stem>.json`` has
    ``view.mode == mode``; None where no frame has a view mode (score the folder whole)."""
    from uwprior.io import open_dataset

    ds = open_dataset(root)
    stems, known = set(), False
    for stem in ds.stems[:max_images]:
        meta = Path(root) / "meta" / f"{stem}.json"
        view = json.loads(meta.read_text()).get("view", {}) if meta.is_file() else {}
        if isinstance(view, dict) and "mode" in view:
            known = True
            if view["mode"] == mode:
                stems.add(stem)
    return stems if known else None


def ensemble(nets):
    """``rgb -> DepthResult``: the mean of the networks' relative depths (seed ensembles)."""
    from uwprior.result import DepthResult

    def infer(rgb):
        depth = sum(n.infer(rgb).depth for n in nets) / len(nets)
        return DepthResult(depth.astype("float32"), "relative", {"variant": "ensemble"})

    return infer


def roll_averaged(infer, deg: float):
    """``rgb -> DepthResult``: the mean of ``infer`` on the frame and on it rolled by -deg and +deg,
    each rolled back (nearest pixels outside a rolled view's frame are left out of the mean)."""
    import cv2

    from uwdepth.refine.data import roll_camera
    from uwprior.io import as_float_rgb
    from uwprior.result import DepthResult

    def back(img, angle):
        h, w = img.shape
        m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(-angle), 1.0)
        return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def run(rgb):
        rgb = as_float_rgb(rgb)
        total = infer(rgb).depth.astype(np.float64)
        count = np.ones_like(total)
        for angle in (-deg, deg):
            rolled, cover = roll_camera(rgb, np.ones(rgb.shape[:2], np.float32), angle)
            depth = back(np.ascontiguousarray(infer(rolled).depth, np.float32), angle)
            ok = (back(cover, angle) > 0.999) & (depth > 0)
            total[ok] += depth[ok]
            count[ok] += 1
        return DepthResult((total / count).astype(np.float32), "relative", {"variant": f"roll-tta {deg:g}"})

    return run


def row_agreement(depth) -> float:
    """Spearman rho between a relative depth map and the image row (farther = higher up), over a
    fixed subsample of 20 000 pixels (:func:`uwprior.baselines.row_agreement`)."""
    from uwprior.baselines import row_agreement as agreement

    return agreement(depth, max_pixels=20000)


def degrader(spec: str | None):
    """``rgb -> rgb`` for a ``--degrade`` spec (``jpeg:Q``, ``blur:S``, ``motion:L``), or None."""
    if not spec:
        return None
    from uwdepth.refine.data import defocus_blur, jpeg_roundtrip, motion_blur

    kind, _, val = spec.partition(":")
    try:
        v = float(val)
    except ValueError:
        raise SystemExit(f"--degrade {spec!r}: expected jpeg:Q, blur:S or motion:L") from None
    if kind == "jpeg" and 1 <= v <= 100:
        return lambda rgb: jpeg_roundtrip(rgb, int(v))
    if kind == "blur" and v > 0:
        return lambda rgb: defocus_blur(rgb, v)
    if kind == "motion" and v >= 1:
        return lambda rgb: motion_blur(rgb, int(v), 0.0)
    raise SystemExit(f"--degrade {spec!r}: expected jpeg:Q (1-100), blur:S (> 0) or motion:L (>= 1)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="*", help="run folders of uwdepth train")
    ap.add_argument("--data", required=True, help="comma-separated dataset folders to score on")
    ap.add_argument("--extra", default="", help="comma-separated further checkpoints (e.g. the shipped one)")
    ap.add_argument("--max-images", type=int, default=60, help="score at most this many images per folder")
    ap.add_argument("--max-depth", type=float, default=None, help="score only ground truth up to this (m)")
    ap.add_argument("--out", default=None, help="also write the numbers as JSON")
    ap.add_argument("--view", default=None, help="score only frames of this view.mode (e.g. forward) where the metadata says")
    ap.add_argument("--degrade", default=None, metavar="jpeg:Q|blur:S|motion:L",
                    help="degrade each frame before the networks see it (the camera's JPEG or blur)")
    ap.add_argument("--roll-tta", type=float, default=0.0, metavar="DEG",
                    help="average each network over the frame rolled by -DEG, 0, +DEG degrees (test-time)")
    ap.add_argument("--row-agreement", action="store_true",
                    help="also print each network's Spearman rho with the image row (the row shortcut)")
    a = ap.parse_args(argv)
    degrade = degrader(a.degrade)

    import torch

    from uwdepth.refine.model import load_model, read_checkpoint
    from uwprior.evaluation import BaselineMethod, evaluate

    torch.set_num_threads(1)
    folders = [d for d in a.data.split(",") if d]
    ckpts = []
    for run in a.runs:
        ckpts += sorted(Path(run).glob("epoch_*.pt"))
        if (Path(run) / "model.pt").is_file():
            ckpts.append(Path(run) / "model.pt")
    ckpts += [Path(p) for p in a.extra.split(",") if p]
    keep = {d: view_stems(d, a.view, a.max_images) for d in folders} if a.view else {}

    def mean(report, method, d):
        """Mean per-image abs_rel / Spearman of ``method`` over the frames kept in folder ``d``."""
        if keep.get(d) is None:  # the whole folder: the report's own means
            m = report.mean(method)
            return {"abs_rel": m["abs_rel"], "spearman": m["spearman"], "n": report.n_images}
        rows = [r for r in report.methods[method]["images"] if r["image"] in keep[d]]
        return {k: sum(r[k] for r in rows) / len(rows) if rows else float("nan")
                for k in ("abs_rel", "spearman")} | {"n": len(rows)}

    rows = []
    base = {}
    for d in folders:
        r = evaluate(d, {"row": BaselineMethod("row")}, align="lstsq", max_images=a.max_images,
                     max_depth=a.max_depth, on_invalid="skip")
        base[d] = mean(r, "row", d)
    from uwprior.io import open_dataset

    synthetic = []
    for d in folders:
        ds = open_dataset(d)
        if len(ds.stems) > a.max_images:
            print(f"note: {Path(d).name}: the first {a.max_images} of {len(ds.stems)} frames are scored "
                  "(--max-images)", flush=True)
        if str(ds.meta.get("medium", "")).startswith("synthetic"):
            synthetic.append(d)
    label = {d: Path(d).name + (f"[{a.view}: {len(keep[d])}]" if keep.get(d) is not None else f"[{base[d]['n']}]")
             for d in folders}
    syn_label = f" synthetic-mean[{len(synthetic)} folders, unweighted]:abs_rel/rho" if synthetic else ""

    def syn_mean(sc):
        if not synthetic:
            return ""
        return (f" {np.mean([sc[d]['abs_rel'] for d in synthetic]):.3f}"
                f"/{np.mean([sc[d]['spearman'] for d in synthetic]):.3f}")
    print("checkpoint step " + " ".join(f"{label[d]}:abs_rel/rho" for d in folders) + syn_label)
    print("row-baseline - " + " ".join(f"{base[d]['abs_rel']:.3f}/{base[d]['spearman']:.3f}" for d in folders)
          + syn_mean(base), flush=True)
    for ck in ckpts:
        nets = [load_model(p)[0].eval() for p in str(ck).split("+")]
        step = "+".join(str(read_checkpoint(p).get("trained", {}).get("steps", "?")) for p in str(ck).split("+"))
        infer = nets[0].infer if len(nets) == 1 else ensemble(nets)
        if a.roll_tta:
            infer = roll_averaged(infer, a.roll_tta)
        if degrade is not None:
            infer = (lambda f: lambda rgb: f(degrade(rgb)))(infer)
        scores = {}
        for d in folders:
            seen = []  # the predictions, for --row-agreement

            def score_infer(rgb, infer=infer, seen=seen):
                res = infer(rgb)
                if a.row_agreement:
                    seen.append(res)
                return res

            r = evaluate(d, {"net": score_infer}, align="lstsq", max_images=a.max_images, max_depth=a.max_depth,
                         on_invalid="skip")
            scores[d] = mean(r, "net", d)
            if a.row_agreement:  # every frame of the folder the network saw (not only --view ones)
                scores[d]["row_rho"] = float(np.mean([row_agreement(res.depth) for res in seen]))
        rows.append({"checkpoint": str(ck), "step": step, "scores": scores})
        print(f"{ck} {step} " + " ".join(f"{scores[d]['abs_rel']:.3f}/{scores[d]['spearman']:.3f}"
                                        + (f" (row {scores[d]['row_rho']:.3f}"
                                           + (", all frames" if keep.get(d) is not None else "") + ")"
                                           if a.row_agreement else "")
                                        for d in folders) + syn_mean(scores), flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({"baseline_row": base, "checkpoints": rows, "view": a.view,
                                           "command": " ".join(sys.argv)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
