"""``uwdepth prior``: physics-prior depth maps for images and folders.

Per image and method it writes ``<stem>_<method>.npy`` (float32 HxW **relative depth**, larger =
farther, arbitrary scale; not metric, not disparity) and ``<stem>_<method>.png`` (colourised, near =
yellow, far = blue, the colour range written on the bar).
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HELP = "physics-prior relative depth (ULAD, UDCP, MIP, ...) for images or folders"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR", help="image files and/or folders of images")
    p.add_argument("--method", default="ulad",
                   help="comma-separated methods, or 'all' (default: ulad); see `uwdepth prior --list`")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--patch", type=int, default=None, help="patch size for patch-based priors (default: each method's)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--workers", type=int, default=1, help="worker processes for folders (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def parse_methods(spec: str) -> list[str]:
    import uwprior
    from uwprior.errors import InputError

    names = list(uwprior.METHODS) if spec.strip() == "all" else [m.strip() for m in spec.split(",") if m.strip()]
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
    from uwprior.io import read_rgb, save_image, save_npy
    from uwprior.viz import depth_png

    rgb = read_rgb(path, gray=gray)
    if float(rgb.max() - rgb.min()) < 1e-6:
        from uwprior.errors import InputError

        raise InputError(f"{path}: image is constant (all black or saturated); no prior can read depth from it")
    stem = Path(path).stem
    results = []
    for m in methods:  # compute all first: a failure leaves no outputs for this image
        opts = {} if patch is None or m in ("rmi",) else {"patch": patch}
        results.append((m, uwprior.estimate(rgb, m, **opts).depth))
    for m, depth in results:
        save_npy(Path(out) / f"{stem}_{m}.npy", depth.astype("float32"), overwrite=overwrite)
        save_image(Path(out) / f"{stem}_{m}.png", depth_png(depth, label=f"{m}\nrelative\ndepth"),
                   overwrite=overwrite)
    return path


def run(args) -> int:
    from tqdm import tqdm

    from uwprior.errors import InputError
    from uwprior.io import check_writable, list_images

    methods = parse_methods(args.method)
    images = list_images(args.inputs)
    stems = [p.stem for p in images]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise InputError(f"two inputs share the stem {dup!r}; their outputs would collide")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    check_writable([p for im in images for p in _outputs(im, out, methods)], overwrite=args.overwrite)
    out.mkdir(parents=True, exist_ok=True)
    work = [(str(p), str(out), methods, args.patch, args.gray, args.overwrite) for p in images]
    bar = tqdm(total=len(work), desc="prior", unit="img", disable=len(work) < 2)
    if args.workers <= 1 or len(work) < 2:
        for w in work:
            process_image(*w)
            bar.update()
    else:
        n = min(args.workers, len(work), os.cpu_count() or 1)
        with ProcessPoolExecutor(max_workers=n) as pool:
            futures = [pool.submit(process_image, *w) for w in work]
            try:
                for f in as_completed(futures):
                    f.result()
                    bar.update()
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    bar.close()
    print(f"wrote {len(methods) * len(images) * 2} files for {len(images)} image(s) x {len(methods)} method(s) to {out}")
    return 0
