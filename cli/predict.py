"""``uwdepth predict``: depth from the shipped (or a given) network for images, folders, videos.

Writes, per image, ``<stem>_depth.npy`` (float32; **relative** depth, larger = farther, in
[1e-4, 1], unless ``--sparse`` fixes the metric scale, then **metres**), ``<stem>_depth.png``
(colourised, fixed range), ``<stem>_depth_mm.png`` (16-bit millimetres, metric only),
``<stem>_depth.json`` (what the numbers mean) and, with ``--intrinsics``, ``<stem>.ply``; a video
gives ``<stem>_depth.mp4`` and ``<stem>_depth.json``. The list of outputs, their ranges and the
set writer are in :mod:`uwdepth.cli.outputs`; the network in :mod:`uwdepth.refine.infer`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ._args import finite_float, nonneg_int, positive_int
from .outputs import METRIC_RANGE, RELATIVE_RANGE

HELP = "network depth for images, folders or videos (shipped model, no flags needed)"

#: what ``--sparse-missing`` may say to do with an image that has no ``<stem>.csv``
SPARSE_MISSING = ("error", "relative")


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR|VIDEO")
    p.add_argument("--out", default="out/predict", help="output folder (default: out/predict)")
    p.add_argument("--model", default=None, metavar="PATH",
                   help="checkpoint (default: the shipped fused model inside the package)")
    p.add_argument("--sparse", default=None, metavar="CSV|DIR",
                   help="known ranges row,col,depth_m (a CSV for one image, or a folder of "
                        "<stem>.csv): output becomes metric")
    p.add_argument("--sparse-method", default=None, metavar="M",
                   help="how --sparse ranges become metric depth: spline (default, the best measured: "
                        "a robust thin-plate spline of the points in log depth), learned (the "
                        "shipped completion network refines it), local (spline of the points' ratio "
                        "to the network's relative depth, weighted by leave-one-out), affine (one "
                        "scale + shift of the network's relative depth), interp (the points alone, "
                        "linear over their triangulation)")
    p.add_argument("--sparse-missing", choices=SPARSE_MISSING, default="error",
                   help="--sparse DIR without <stem>.csv for some images: refuse (default), or write "
                        "those as relative depth with a warning per image")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics in pixels of the input image; writes <stem>.ply")
    p.add_argument("--ply", action="store_true", help="write a point cloud (needs --intrinsics; images only)")
    p.add_argument("--ply-stride", type=positive_int, default=2,
                   help="keep every n-th pixel in the PLY (default 2)")
    p.add_argument("--vmin", type=finite_float, default=None,
                   help=f"colour range start (default {RELATIVE_RANGE[0]:g} relative, "
                        f"{METRIC_RANGE[0]:g} m metric)")
    p.add_argument("--vmax", type=finite_float, default=None,
                   help=f"colour range end (default {RELATIVE_RANGE[1]:g} relative, "
                        f"{METRIC_RANGE[1]:g} m metric)")
    p.add_argument("--frames", action="store_true", help="video: also save every frame's .npy")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--flip-tta", action="store_true",
                   help="horizontal-flip test-time averaging: average the depth of the image and of "
                        "its mirror image (off by default; README, 'Learned depth', gives its measured "
                        "effect and cost)")
    p.add_argument("--threads", type=nonneg_int, default=0,
                   help="torch CPU threads (default 0: torch's default, one per core)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--skip-existing", action="store_true",
                   help="keep inputs whose outputs all exist, do the rest (resume an interrupted run)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def resolve_sparse(spec: str | None, images: list, *, missing: str = "error") -> dict:
    """Map each image to its sparse-range CSV, or to ``None`` (relative output).

    ``spec``: one CSV (exactly one image) or a folder of ``<stem>.csv``. With a folder, images
    without a CSV are refused unless ``missing == "relative"``. Returns ``{}`` without ``spec``.
    """
    from uwprior.errors import InputError

    if spec is None:
        return {}
    p = Path(spec)
    if not p.is_dir():
        if len(images) != 1:
            raise InputError("--sparse CSV applies to one image; pass a folder of <stem>.csv for several")
        return {images[0]: p}
    found = {img: (p / f"{img.stem}.csv" if (p / f"{img.stem}.csv").is_file() else None) for img in images}
    lacking = [img for img, c in found.items() if c is None]
    if len(lacking) == len(images):
        raise InputError(f"{p}: no <stem>.csv matches any input image")
    if lacking and missing == "error":
        raise InputError(f"{p}: no {lacking[0].stem}.csv for {lacking[0]} ({len(lacking)} of {len(images)} "
                         "images lack one); their depth would be relative among metric outputs "
                         "(pass --sparse-missing relative to write them anyway)")
    return found


def _check_colour_range(kinds: set, vmin, vmax) -> None:
    from uwprior.errors import InputError

    from .outputs import colour_range

    for kind in sorted(kinds):
        lo, hi = colour_range(kind, vmin, vmax)
        if not lo < hi:
            raise InputError(f"--vmin/--vmax: the {kind} colour range [{lo:g}, {hi:g}] is empty "
                             "(vmin must be below vmax)")


def run(args) -> int:
    from uwprior.errors import InputError
    from uwprior.io import VIDEO_EXTS, check_min_size, list_images, read_rgb, read_sparse

    from . import outputs as o

    out = Path(args.out)
    o.check_out_folder(out)
    files = list_images(args.inputs, allow_video=True)
    videos = [f for f in files if f.suffix.lower() in VIDEO_EXTS]
    images = [f for f in files if f not in videos]
    if args.ply and not args.intrinsics:
        raise InputError("--ply needs --intrinsics fx,fy,cx,cy")
    if (args.ply or args.intrinsics) and not images:
        raise InputError("--ply/--intrinsics: point clouds are written for images only, and every "
                         "input is a video")
    stems = [f.stem for f in files]
    if len(set(stems)) != len(stems):
        raise InputError("two inputs share a file stem; their outputs would collide")
    csv = resolve_sparse(args.sparse, images, missing=args.sparse_missing)
    sparse = {img: read_sparse(c) for img, c in csv.items() if c is not None}
    colour_kinds = {"metric" if f in sparse else "relative" for f in images} | ({"relative"} if videos else set())
    _check_colour_range(colour_kinds, args.vmin, args.vmax)
    from uwdepth.refine.infer import parse_intrinsics

    intr = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    wanted = {f: o.Wanted(metric=f in sparse, ply=intr is not None) for f in images}
    plan = o.plan_outputs({**{f: o.image_paths(out, f.stem, wanted[f]) for f in images},
                           **{v: o.video_paths(out, v.stem, frames_npy=args.frames) for v in videos}},
                          overwrite=args.overwrite, skip_existing=args.skip_existing)
    for f in plan.skipped:
        print(f"uwdepth predict: {f}: outputs exist, skipped (--skip-existing)", file=sys.stderr)
    for f in plan.redone:
        print(f"uwdepth predict: warning: {f}: only part of its outputs exist; writing them again",
              file=sys.stderr)
    for v in videos:
        if intr is not None:
            print(f"uwdepth predict: warning: {v}: no point cloud for a video (--ply/--intrinsics "
                  "apply to images)", file=sys.stderr)
    from ._runtime import set_torch_threads
    from uwdepth.refine.infer import Predictor

    set_torch_threads(args.threads)
    from uwdepth.refine.infer import DEFAULT_SPARSE_METHOD, SPARSE_METHODS

    method = args.sparse_method or DEFAULT_SPARSE_METHOD
    if method not in SPARSE_METHODS:
        raise InputError(f"--sparse-method {method!r}: choose from {', '.join(SPARSE_METHODS)}")
    if args.sparse_method and not args.sparse:
        raise InputError("--sparse-method needs --sparse")
    predictor = Predictor(args.model, sparse_method=method, flip_tta=args.flip_tta)
    todo = [f for f in images if f in plan.todo]
    with o.FolderProgress("predict", len(todo), disable=args.no_progress or len(todo) < 2) as progress:
        for f in todo:
            rgb = read_rgb(f, gray=args.gray)
            check_min_size(rgb, name=str(f))
            if float(rgb.max() - rgb.min()) < 1e-6:
                raise InputError(f"{f}: image is constant (all black or saturated); no depth to read")
            if csv and f not in sparse:
                progress.warn(f"{f}: no sparse CSV; written as relative depth")
            pred = predictor(rgb, sparse=sparse.get(f), name=str(csv.get(f) or f))
            lo, hi = o.colour_range(pred.kind, args.vmin, args.vmax)
            o.write_image(out, f.stem, o.Rendered(rgb, pred.depth, pred.kind, pred.info, lo, hi,
                                                  intrinsics=intr, ply_stride=args.ply_stride),
                          overwrite=plan.todo[f])
            progress.update()
    for v in [v for v in videos if v in plan.todo]:
        res = o.write_video(v, out, predictor, vmin=args.vmin, vmax=args.vmax, frames_npy=args.frames,
                            overwrite=plan.todo[v], progress=not args.no_progress)
        if res["ended_early"]:
            print(f"uwdepth predict: warning: {v} ended early after {res['frames']} of "
                  f"{res['expected'] or '?'} frames; the {res['frames']} frames are in {res['video']}",
                  file=sys.stderr)
    n_metric = sum(1 for f in todo if f in sparse)
    kinds = (f"{n_metric} metric (--sparse), {len(todo) - n_metric} relative" if sparse
             else "relative depth")
    skipped = f"; {len(plan.skipped)} skipped (outputs exist)" if plan.skipped else ""
    print(f"wrote depth for {len(todo)} image(s) [{kinds}] and {len(plan.todo) - len(todo)} video(s) "
          f"to {out}{skipped}; see <stem>_depth.json")
    return 0
