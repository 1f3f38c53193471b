"""``uwdepth prior``: physics-prior depth maps for images and folders.

Per image and method it writes ``<stem>_<method>.npy`` (float32 HxW **relative depth**, larger =
farther, arbitrary scale; not metric, not disparity) and ``<stem>_<method>.png`` (colourised, near =
yellow, far = blue, the colour range written on the bar). An image's files are written as one set:
all of them appear, or none does, so ``--skip-existing`` can finish an interrupted folder run.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from ._args import positive_int

HELP = "physics-prior relative depth (ULAD, UDCP, MIP, ...) for images or folders"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR", help="image files and/or folders of images")
    import uwprior

    p.add_argument("--method", default="ulad",
                   help=f"comma-separated methods ({', '.join(uwprior.METHODS)}), or 'all' = every one "
                        "but ais, whose depth is ULAD's AD, identical to ulad (default: ulad)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--patch", type=positive_int, default=None,
                   help="patch size for patch-based priors (default: each method's)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--workers", type=positive_int, default=1, help="worker processes for folders (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--skip-existing", action="store_true",
                   help="keep images whose outputs all exist, do the rest (resume an interrupted run)")


#: methods whose depth map is another method's, bit for bit: ``ais`` is ULAD's AD channel
#: (ULAD-Depth, Eq. 3) plus lightness and gradient, and its ``.depth`` is that AD map
SAME_DEPTH_AS = {"ais": "ulad"}


def _all_methods() -> list[str]:
    import uwprior

    return [m for m in uwprior.METHODS if m not in SAME_DEPTH_AS]


def parse_methods(spec: str) -> list[str]:
    import uwprior
    from uwprior.errors import InputError

    names = _all_methods() if spec.strip() == "all" else [m.strip() for m in spec.split(",") if m.strip()]
    if not names:
        raise InputError("no method given")
    for m in names:
        if m not in uwprior.METHODS:
            raise InputError(f"unknown method {m!r}; choose from {', '.join(uwprior.METHODS)} or 'all'")
    return names


def _outputs(image: Path, out: Path, methods: list[str]) -> list[Path]:
    return [out / f"{image.stem}_{m}{ext}" for m in methods for ext in (".npy", ".png")]


def process_image(path: str, out: str, methods: list[str], patch: int | None, gray: str,
                  overwrite: bool) -> str:
    """Compute and write every method for one image (runs in a worker process)."""
    import uwprior
    from uwprior.errors import InputError
    from uwprior.io import atomic_write_set, check_min_size, image_writer, npy_writer, read_rgb
    from uwprior.viz import depth_png

    rgb = read_rgb(path, gray=gray)
    check_min_size(rgb, name=path)
    if float(rgb.max() - rgb.min()) < 1e-6:
        raise InputError(f"{path}: image is constant (all black or saturated); no prior can read depth from it")
    items = []
    for m, (npy, png) in zip(methods, _pairs(_outputs(Path(path), Path(out), methods))):
        opts = {} if patch is None or m in ("rmi",) else {"patch": patch}
        try:
            depth = uwprior.estimate(rgb, m, **opts).depth
        except InputError as exc:  # e.g. --patch larger than the image: say which image
            raise InputError(f"{path}: {m}: {exc}") from None
        items += [(npy, npy_writer(depth.astype("float32"))),
                  (png, image_writer(depth_png(depth, label=f"{m}\nrelative\ndepth"), ".png"))]
    atomic_write_set(items, overwrite=overwrite)  # all of this image's files, or none
    return path


def _pairs(paths: list) -> list:
    return list(zip(paths[::2], paths[1::2]))


def run(args) -> int:
    import sys

    from uwprior.errors import InputError
    from uwprior.io import list_images

    from .outputs import FolderProgress, check_out_folder, plan_outputs

    methods = parse_methods(args.method)
    images = list_images(args.inputs)
    stems = [p.stem for p in images]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise InputError(f"two inputs share the stem {dup!r}; their outputs would collide")
    out = Path(args.out)
    check_out_folder(out)
    plan = plan_outputs({im: _outputs(im, out, methods) for im in images},
                        overwrite=args.overwrite, skip_existing=args.skip_existing)
    for im in plan.redone:
        print(f"uwdepth prior: warning: {im}: only part of its outputs exist; writing them again",
              file=sys.stderr)
    work = [(str(p), str(out), methods, args.patch, args.gray, plan.todo[p]) for p in images if p in plan.todo]
    with FolderProgress("prior", len(work), disable=len(work) < 2) as progress:
        if args.workers <= 1 or len(work) < 2:
            for w in work:
                process_image(*w)
                progress.update()
        else:
            n = min(args.workers, len(work), os.cpu_count() or 1)
            with ProcessPoolExecutor(max_workers=n) as pool:
                futures = [pool.submit(process_image, *w) for w in work]
                try:
                    for f in as_completed(futures):
                        f.result()
                        progress.update()
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    skipped = f"; {len(plan.skipped)} image(s) skipped (outputs exist)" if plan.skipped else ""
    print(f"wrote {len(methods) * len(work) * 2} files for {len(work)} image(s) x {len(methods)} "
          f"method(s) to {out}{skipped}")
    return 0
