"""``uwdepth predict``: depth from the shipped (or a given) network for images, folders, videos.

Writes ``<stem>_depth.npy`` (float32; **relative** depth, larger = farther, in [1e-4, 1], unless
``--sparse`` fixes the metric scale, then **metres**), ``<stem>_depth.png`` (colourised, fixed
range: [0, 1] relative or ``--vmin/--vmax`` metres, default 0-10 m), ``<stem>_depth_mm.png``
(16-bit millimetres, metric only), ``<stem>_depth.json`` (what the numbers mean) and, with
``--intrinsics``, ``<stem>.ply``. A video gives ``<stem>_depth.mp4``. See :mod:`uwdepth.refine.infer`.
"""

from __future__ import annotations

import sys
from pathlib import Path

HELP = "network depth for images, folders or videos (shipped model, no flags needed)"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR|VIDEO")
    p.add_argument("--out", default="out/predict", help="output folder (default: out/predict)")
    p.add_argument("--model", default=None, metavar="PATH",
                   help="checkpoint (default: the shipped fused model inside the package)")
    p.add_argument("--sparse", default=None, metavar="CSV|DIR",
                   help="known ranges row,col,depth_m (a CSV for one image, or a folder of "
                        "<stem>.csv): output becomes metric")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics in pixels of the input image; writes <stem>.ply")
    p.add_argument("--ply", action="store_true", help="write a point cloud (needs --intrinsics)")
    p.add_argument("--ply-stride", type=int, default=2, help="keep every n-th pixel in the PLY (default 2)")
    p.add_argument("--vmin", type=float, default=None, help="colour range start (default 0)")
    p.add_argument("--vmax", type=float, default=None, help="colour range end (default 1 relative, 10 m metric)")
    p.add_argument("--frames", action="store_true", help="video: also save every frame's .npy")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--no-progress", action="store_true")


def _sparse_for(spec: str | None, images: list, read_sparse):
    from uwprior.errors import InputError

    if spec is None:
        return {}
    p = Path(spec)
    if p.is_dir():
        found = {img: p / f"{img.stem}.csv" for img in images if (p / f"{img.stem}.csv").is_file()}
        if not found:
            raise InputError(f"{p}: no <stem>.csv matches any input image")
        return {img: read_sparse(c) for img, c in found.items()}
    if len(images) != 1:
        raise InputError("--sparse CSV applies to one image; pass a folder of <stem>.csv for several")
    return {images[0]: read_sparse(p)}


def run(args) -> int:
    import os

    # Spinning OpenMP threads made 2-thread inference 50x slower on a machine whose cores are
    # busy (bench/bench_refine.py); let idle threads sleep unless the user chose otherwise.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from uwprior.errors import InputError
    from uwprior.io import VIDEO_EXTS, check_writable, list_images, read_rgb, read_sparse

    files = list_images(args.inputs, allow_video=True)
    videos = [f for f in files if f.suffix.lower() in VIDEO_EXTS]
    images = [f for f in files if f not in videos]
    if args.ply and not args.intrinsics:
        raise InputError("--ply needs --intrinsics fx,fy,cx,cy")
    stems = [f.stem for f in files]
    if len(set(stems)) != len(stems):
        raise InputError("two inputs share a file stem; their outputs would collide")
    sparse = _sparse_for(args.sparse, images, read_sparse)
    out = Path(args.out)
    import torch

    from uwdepth.refine.infer import (Predictor, image_outputs, parse_intrinsics, predict_video,
                                      write_image_outputs)

    intr = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    if args.ply_stride < 1:
        raise InputError("--ply-stride must be >= 1")
    check_writable([p for f in images for p in image_outputs(out, f.stem, metric=f in sparse,
                                                              ply=intr is not None)],
                   overwrite=args.overwrite)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    predictor = Predictor(args.model)
    from tqdm import tqdm

    for f in tqdm(images, desc="predict", unit="image", disable=args.no_progress or len(images) < 2):
        rgb = read_rgb(f, gray=args.gray)
        if float(rgb.max() - rgb.min()) < 1e-6:
            raise InputError(f"{f}: image is constant (all black or saturated); no depth to read")
        pred = predictor(rgb, sparse=sparse.get(f))
        write_image_outputs(out, f.stem, rgb, pred, vmin=args.vmin, vmax=args.vmax,
                            intrinsics=intr, ply_stride=args.ply_stride, overwrite=args.overwrite)
    for v in videos:
        res = predict_video(v, out, predictor, vmin=args.vmin, vmax=args.vmax,
                            frames_npy=args.frames, overwrite=args.overwrite,
                            progress=not args.no_progress)
        if res["ended_early"]:
            print(f"uwdepth predict: warning: {v} ended early after {res['frames']} of "
                  f"{res['expected'] or '?'} frames; the {res['frames']} frames are in {res['video']}",
                  file=sys.stderr)
    print(f"wrote depth for {len(images)} image(s) and {len(videos)} video(s) to {out} "
          f"(relative depth unless --sparse; see <stem>_depth.json)")
    return 0
