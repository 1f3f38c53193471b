"""``uwdepth prior``: physics-prior depth maps for images and folders.

Per image and method it writes ``<stem>_<method>.npy`` (float32 HxW **relative depth**, larger =
farther, arbitrary scale; not metric, not disparity), ``<stem>_<method>.png`` (colourised, near =
yellow, far = blue, the colour range written on the bar) and ``<stem>_<method>.json`` (what the
numbers mean, the PNG's colour range, the method's background light B and options). An image's
files are written as one set: all of them appear, or none does, so ``--skip-existing`` can finish
an interrupted folder run.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from . import batch
from ._args import positive_odd_int

HELP = "physics-prior relative depth (ULAD, UDCP, MIP, ...; larger = farther) for images or folders"


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR|LIST.txt",
                   help="image files, folders of images and/or .txt/.lst lists of image paths (one per line)")
    import uwprior

    p.add_argument("--method", default="ulad",
                   help=f"comma-separated methods ({', '.join(uwprior.METHODS)}), or 'all' = every one "
                        "but ais, whose depth is ULAD's AD, identical to ulad (default: ulad)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--patch", type=positive_odd_int, default=None,
                   help="patch side in pixels for patch-based priors, odd (default: each method's)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    batch.add_arguments(p, progress=False, threads_help=(
        "frames computed at once in this process, one per thread (default 0: one per core); "
        "the kernels release the GIL"))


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


EXTS = (".npy", ".png", ".json")


def _outputs(out: Path, name: str, methods) -> list[Path]:
    return [out / f"{name}_{m}{ext}" for m in methods for ext in EXTS]


def prior_meta(path: str, res, lo: float, hi: float) -> dict:
    """The ``<stem>_<method>.json`` record of one prior's outputs."""
    b = None if res.background is None else [round(float(v), 6) for v in res.background]
    return {"input": path, "method": res.method,
            "npy": "float32 HxW relative depth: larger = farther, arbitrary scale and offset "
                   "(not metric, not disparity)",
            "png": "the same map colourised for viewing: near = yellow, far = dark blue over png_range",
            "png_range": [lo, hi], "png_range_note": "2-98 percentiles of this map (per image)",
            "background_light_rgb": b,
            "background_light_note": "B of I = J t + B (1 - t): R, G, B in [0, 1] in the input's own encoding (the priors "
                                     "read the pixel values as stored; an sRGB image is not linearised)"
                                     if b is not None else "this method estimates no background light",
            "params": {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in res.params.items()}}


def process_image(path: str, outputs: list[Path], methods, patch: int | None, gray: str,
                  overwrite: bool) -> list:
    """Compute every method for one image and write ``outputs`` (``.npy``, ``.png``, ``.json`` per
    method); returns one-line warnings (a gray image stored as colour)."""
    import uwprior
    from uwprior.errors import InputError
    from uwprior.io import (atomic_write_set, check_min_size, colourless, colourless_note, image_writer,
                            is_constant, json_writer, npy_writer, read_rgb)
    from uwprior.viz import depth_png, depth_range

    rgb = read_rgb(path, gray=gray)
    check_min_size(rgb, name=path)
    if is_constant(rgb):
        raise InputError(f"{path}: image is constant (all black or saturated); no prior can read depth from it")
    # as predict: a gray file copied into R, G, B is said so in the JSON; gray stored as colour is warned about
    replicated = gray == "replicate" and bool((rgb[..., 0] == rgb[..., 1]).all() and (rgb[..., 1] == rgb[..., 2]).all())
    notes = [colourless_note(path)] if not replicated and colourless(rgb) else []
    extra = {"input_note": "gray, copied into R, G, B (--gray replicate): no colour, so no attenuation cue"} if replicated else {}
    items = []
    for m, (npy, png, meta) in zip(methods, _groups(outputs)):
        opts = {} if patch is None or m in ("rmi",) else {"patch": patch}
        try:
            res = uwprior.estimate(rgb, m, **opts)
        except InputError as exc:  # e.g. --patch larger than the image: say which image
            raise InputError(f"{path}: {m}: {exc}") from None
        depth = res.depth
        lo, hi = depth_range(depth)
        items += [(npy, npy_writer(depth.astype("float32"))),
                  (png, image_writer(depth_png(depth, vmin=lo, vmax=hi, label=f"{m}\nrelative\ndepth"), ".png")),
                  (meta, json_writer({**prior_meta(path, res, lo, hi), **extra,
                                      **({"warnings": notes} if notes else {})}))]
    atomic_write_set(items, overwrite=overwrite)  # all of this image's files, or none
    return notes


def _groups(paths: list) -> list:
    k = len(EXTS)
    return list(zip(*(paths[i::k] for i in range(k))))


@dataclass(frozen=True)
class PriorJob(batch.FrameJob):
    """``prior`` for one frame (the per-frame job of :mod:`uwdepth.cli.batch`)."""

    out: str
    methods: tuple
    patch: int | None = None
    gray: str = "error"
    command = "prior"

    def outputs(self, frame) -> list[Path]:
        return _outputs(Path(self.out), frame.name, self.methods)

    def write(self, state, frame, *, overwrite: bool) -> list:
        return process_image(frame.path, self.outputs(frame), self.methods, self.patch, self.gray, overwrite)


def run(args) -> int:
    from .outputs import check_out_folder

    methods = parse_methods(args.method)
    out = Path(args.out).absolute()
    found = batch.collect_inputs(args.inputs, recursive=args.recursive, exclude=out)
    check_out_folder(out)
    job = PriorJob(str(out), tuple(methods), args.patch, args.gray)
    frames = [batch.Frame(str(p.absolute()), name) for p, name in found]
    threads = 1 if args.workers > 1 or args.scheduler or args.fail_fast else batch.in_flight(args.threads)[0]
    summary = batch.run_job(job, frames, overwrite=args.overwrite, skip_existing=args.skip_existing,
                            workers=args.workers, scheduler=args.scheduler, fail_fast=args.fail_fast,
                            threads=threads)
    skipped = f"; {summary.skipped} image(s) skipped (outputs exist)" if summary.skipped else ""
    print(f"wrote {len(methods) * summary.done * len(EXTS)} files for {summary.done} image(s) x {len(methods)} "
          f"method(s) to {args.out} (relative depth, larger = farther; not metric){skipped}"
          + (f"; {batch.describe(summary, len(frames))}" if summary.failed else ""))
    return 2 if summary.failed else 0
