"""``uwdepth predict``: depth from the shipped (or a given) network for images, folders, videos.

Writes, per image, ``<stem>_depth.npy`` (float32; **relative** depth, larger = farther, in
[1e-4, 1], unless ``--sparse`` fixes the metric scale, then **metres**), ``<stem>_depth.png``
(colourised, fixed range), ``<stem>_depth_mm.png`` (16-bit millimetres, metric only),
``<stem>_depth.json`` (what the numbers mean) and, with ``--intrinsics``, ``<stem>.ply``; a video
(or ``--sequence DIR``, a folder of frames) gives ``<stem>_depth.mp4``, ``<stem>_depth.json`` and
``<stem>_consistency.png``, every frame in the first frame's relative scale
(:class:`uwprior.temporal.VideoDepth`; ``--temporal-smooth`` adds flow-guided smoothing). The list of outputs, their ranges and the
set writer are in :mod:`uwdepth.cli.outputs`; the network in :mod:`uwdepth.refine.infer`.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from . import batch
from ._args import finite_float, nonneg_int, positive_int
from .outputs import METRIC_RANGE, RELATIVE_RANGE

HELP = ("network depth for images, folders or videos (shipped model, no flags needed): relative depth, "
        "larger = farther, or metres with --sparse")

#: ``--temporal-smooth`` without a value: the EMA weight of the flow-warped previous depth that
#: lowered flicker most without costing rho in bench/bench_flicker.py (README, "Video").
TEMPORAL_SMOOTH = 0.3
#: ``--temporal-window`` default: radius of :class:`uwprior.temporal.TemporalWindow` (its
#: WINDOW_RADIUS; kept here as a literal so that ``--help`` does not import the library)
WINDOW_RADIUS = 2
#: the largest ``--temporal-window``: the window's flows grow with R squared in time and memory
#: (R = 12 took 41 s and +58 MB against 21 s at R = 2 on 30 frames of 120x160, so several GB at
#: 1080p), and flow between frames 2R apart is rarely right
MAX_WINDOW_RADIUS = 10
#: a written depth video's frame rate when the input has none (:data:`uwprior.io.DEFAULT_FPS`), and
#: the range ``--fps`` accepts (:data:`uwprior.io.FPS_RANGE`); literals, so that ``--help`` does not
#: import the library (a test checks they agree)
DEFAULT_FPS = 10.0
FPS_RANGE = (0.1, 1000.0)
#: what ``--sparse-missing`` may say to do with an image that has no ``<stem>.csv``
SPARSE_MISSING = ("error", "relative")


def window_radius(text: str) -> int:
    """``--temporal-window``: an integer in 0..:data:`MAX_WINDOW_RADIUS`."""
    import argparse

    value = nonneg_int(text)
    if value > MAX_WINDOW_RADIUS:
        raise argparse.ArgumentTypeError(f"at most {MAX_WINDOW_RADIUS} (frames k-R..k+R; cost and memory "
                                         f"grow with R squared), got {text}")
    return value


def frame_rate(text: str) -> float:
    """``--fps``: a frame rate in :data:`uwprior.io.FPS_RANGE`."""
    import argparse
    import math

    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and FPS_RANGE[0] <= value <= FPS_RANGE[1]):
        raise argparse.ArgumentTypeError(f"a frame rate of {FPS_RANGE[0]:g}-{FPS_RANGE[1]:g} frames per second, "
                                         f"got {text}")
    return value


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="*", metavar="IMAGE|DIR|LIST.txt|VIDEO")
    p.add_argument("--sequence", action="append", default=[], metavar="DIR",
                   help="a folder of frames (or a dataset folder's rgb/) as one video, frames in natural "
                        "name order (frame_2 before frame_10): written like a video, <DIR name>_depth.mp4 (repeatable)")
    p.add_argument("--temporal-smooth", type=float, nargs="?", const=TEMPORAL_SMOOTH, default=0.0,
                   metavar="W", help="videos and --sequence: blend each frame's depth with the previous "
                        "depth warped by optical flow (DIS, forward-backward checked), weight W in [0, 1) "
                        f"(default off; the flag alone: {TEMPORAL_SMOOTH:g})")
    p.add_argument("--temporal-window", type=window_radius, default=WINDOW_RADIUS, metavar="R",
                   help="videos and --sequence: each written frame is the flow-guided mean of frames "
                        f"k-R..k+R (default {WINDOW_RADIUS}; 0 = off; at most {MAX_WINDOW_RADIUS}; see README, Video)")
    p.add_argument("--fps", type=frame_rate, default=None, metavar="F",
                   help="frame rate of the written depth videos (default: the video's own; a --sequence "
                        f"folder has none: {DEFAULT_FPS:g})")
    p.add_argument("--temporal-motion", choices=("camera", "flow"), default="camera",
                   help="videos and --sequence: move each flow-warped depth by the camera's motion "
                        "between the frames, found from the flow (PnP; camera from --intrinsics, the "
                        "sequence's dataset.json, else a 60 degree horizontal field of view), or by the "
                        "flow alone (default camera; README, Video)")
    p.add_argument("--out", default="out/predict", help="output folder (default: out/predict)")
    p.add_argument("--model", default=None, metavar="PATH",
                   help="checkpoint (default: the shipped fused model inside the package)")
    p.add_argument("--sparse", default=None, metavar="CSV|DIR",
                   help="known depths (z-depth along the optical axis, m; not range along the ray) as "
                        "a CSV row,col,depth_m at full-resolution pixel coordinates of the image (a CSV "
                        "for one image, or a folder of <stem>.csv): output becomes metric depth in metres")
    p.add_argument("--sparse-method", default=None, metavar="M",
                   help="how --sparse depths become a dense metric map: spline (default, the best measured: "
                        "a robust thin-plate spline of the points in log depth), learned (the "
                        "shipped completion network refines it), local (spline of the points' ratio "
                        "to the network's relative depth, weighted by leave-one-out), affine (one "
                        "scale + shift of the network's relative depth), interp (the points alone, "
                        "linear over their triangulation)")
    p.add_argument("--sparse-missing", choices=SPARSE_MISSING, default="error",
                   help="--sparse DIR without <stem>.csv for some images: refuse (default), or write "
                        "those as relative depth with a warning per image")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics in pixels of the input image (at its full resolution); "
                        "pixel (row i, col j) is centred at (u, v) = (j, i), u right, v down, as uwdepth "
                        "simulate's dataset.json states; writes <stem>.ply for images, and is the "
                        "camera of --temporal-motion camera for videos")
    p.add_argument("--ply", action="store_true",
                   help="insist on point clouds: refuse the run unless --intrinsics is given and some "
                        "input is an image (--intrinsics alone already writes <stem>.ply for images)")
    p.add_argument("--ply-stride", type=positive_int, default=2,
                   help="keep every n-th pixel in the PLY (default 2)")
    p.add_argument("--vmin", type=finite_float, default=None,
                   help=f"colour range start (default {RELATIVE_RANGE[0]:g} relative, "
                        f"{METRIC_RANGE[0]:g} m metric)")
    p.add_argument("--vmax", type=finite_float, default=None,
                   help=f"colour range end (default {RELATIVE_RANGE[1]:g} relative, "
                        f"{METRIC_RANGE[1]:g} m metric)")
    p.add_argument("--frames", action="store_true",
                   help="video: also save every frame's .npy as <stem>_depth/<index>.npy (000000.npy on)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--flip-tta", action="store_true",
                   help="horizontal-flip test-time averaging: average the depth of the image and of "
                        "its mirror image (off by default; README, 'Learned depth', gives its measured "
                        "effect and cost)")
    batch.add_arguments(p, threads_help=(
        "CPU threads (default 0: one per core). A folder of images runs that many frames at once "
        "(at most 4; the other threads are shared out), each with one torch thread (on 2 cores "
        "whole commands 2.2x faster than 2 torch threads on one frame: README, 'Learned depth'); a video's "
        "frames, one after another, get all the torch threads; with --workers N, cores / N per worker"))


def resolve_sparse(spec: str | None, images: list, *, missing: str = "error", names: dict | None = None) -> dict:
    """Map each image to its sparse-range CSV, or to ``None`` (relative output).

    ``spec``: one CSV (exactly one image) or a folder of ``<stem>.csv``. With a folder, images
    without a CSV are refused unless ``missing == "relative"``. ``names``: each image's output
    name (``d1/a`` under ``--recursive``); the folder is searched for ``<name>.csv`` first (the
    same subfolders), then for ``<stem>.csv``, which is refused when several images share the
    stem (one CSV would be given to all of them). Returns ``{}`` without ``spec``.
    """
    from collections import Counter

    from uwprior.errors import InputError

    if spec is None:
        return {}
    p = Path(spec)
    if not p.is_dir():
        if len(images) != 1:
            raise InputError("--sparse CSV applies to one image; pass a folder of <stem>.csv for several")
        return {images[0]: p}
    names = names or {}
    stems = Counter(img.stem for img in images)

    def lookup(img):
        mirrored = p / f"{names.get(img, img.stem)}.csv"
        if mirrored.is_file():
            return mirrored
        flat = p / f"{img.stem}.csv"
        if not flat.is_file():
            return None
        if stems[img.stem] > 1:
            raise InputError(f"{flat}: {stems[img.stem]} input images are named {img.stem}; put each one's "
                             f"CSV at its own path under {p} (e.g. {names.get(img, img.stem)}.csv)")
        return flat
    found = {img: lookup(img) for img in images}
    lacking = [img for img, c in found.items() if c is None]
    if len(lacking) == len(images):
        raise InputError(f"{p}: no <stem>.csv matches any input image")
    if lacking and missing == "error":
        raise InputError(f"{p}: no {lacking[0].stem}.csv for {lacking[0]} ({len(lacking)} of {len(images)} "
                         "images lack one); their depth would be relative among metric outputs "
                         "(pass --sparse-missing relative to write them anyway)")
    return found


def _check_video_names(inputs: list) -> None:
    """Refuse two video files named on the command line that share a stem (their outputs would
    collide), before :func:`uwdepth.cli.batch.collect_inputs` suggests ``--recursive``, which takes
    no videos."""
    from uwprior.errors import InputError
    from uwprior.io import VIDEO_EXTS

    seen: dict = {}
    for v in map(Path, inputs):
        if v.suffix.lower() not in VIDEO_EXTS or not v.is_file():
            continue
        if v.stem in seen:
            if seen[v.stem].resolve() == v.resolve():
                raise InputError(f"{v}: the same video is named twice")
            raise InputError(f"{seen[v.stem]} and {v} share the output name {v.stem!r}; their outputs would "
                             "collide (rename one, or run them into different --out folders)")
        seen[v.stem] = v


def _check_colour_range(kinds: set, vmin, vmax) -> None:
    from uwprior.errors import InputError

    from .outputs import colour_range

    for kind in sorted(kinds):
        lo, hi = colour_range(kind, vmin, vmax)
        if not lo < hi:
            raise InputError(f"--vmin/--vmax: the {kind} colour range [{lo:g}, {hi:g}] is empty "
                             "(vmin must be below vmax)")


@dataclass(frozen=True)
class PredictJob(batch.FrameJob):
    """``predict`` for one image (the per-frame job of :mod:`uwdepth.cli.batch`); a frame's
    ``data`` is ``(sparse points, their CSV's name)`` or ``None`` (relative depth)."""

    out: str
    model: str | None
    sparse_method: str
    threads: int = 0
    gray: str = "error"
    vmin: float | None = None
    vmax: float | None = None
    intrinsics: tuple | None = None
    ply_stride: int = 2
    flip_tta: bool = False
    command = "predict"

    def outputs(self, frame) -> list[Path]:
        from . import outputs as o

        wanted = o.Wanted(metric=frame.data is not None, ply=self.intrinsics is not None)
        return o.image_paths(Path(self.out), frame.name, wanted)

    def kind(self, frame) -> str:
        return "relative" if frame.data is None else "metric"

    def current(self, frame) -> bool:
        from . import outputs as o

        return o.written_kind(Path(self.out), frame.name) == self.kind(frame)

    def load(self):
        from ._runtime import set_torch_threads
        from uwdepth.refine.infer import Predictor

        set_torch_threads(self.threads)
        return Predictor(self.model, sparse_method=self.sparse_method, flip_tta=self.flip_tta)

    def write(self, predictor, frame, *, overwrite: bool) -> list:
        import numpy as np

        from uwprior.errors import InputError
        from uwprior.io import check_min_size, colourless, colourless_note, is_constant, read_rgb

        from . import outputs as o

        f = frame.path
        rgb = read_rgb(f, gray=self.gray)
        check_min_size(rgb, name=str(f))
        if is_constant(rgb):
            raise InputError(f"{f}: image is constant (all black or saturated); no depth to read")
        points, csv_name = frame.data if frame.data is not None else (None, None)
        pred = predictor(rgb, sparse=points, name=str(csv_name or f))
        info = {**pred.info, **({"sparse_csv": str(csv_name)} if csv_name else {})}
        if self.gray == "replicate" and np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 1], rgb[..., 2]):
            info["input"] = "gray, copied into R, G, B (--gray replicate): no colour, so no attenuation cue"
        notes = []
        if "input" not in info and colourless(rgb):
            notes.append(colourless_note(str(f), network=True))
            info["input"] = "R = G = B (a gray image stored as colour): no colour, so no attenuation cue"
        if self.intrinsics is not None:
            note = intrinsics_note(self.intrinsics, rgb.shape[:2], str(f))
            if note:
                notes.append(note)
        lo, hi = o.colour_range(pred.kind, self.vmin, self.vmax)
        o.write_image(Path(self.out), frame.name, o.Rendered(rgb, pred.depth, pred.kind, info, lo, hi,
                                                             intrinsics=self.intrinsics,
                                                             ply_stride=self.ply_stride),
                      overwrite=overwrite)
        return notes


def intrinsics_note(intrinsics, shape: tuple, name: str) -> str | None:
    """A one-line warning when ``fx, fy, cx, cy`` do not fit an image of ``shape`` (H, W)
    (:func:`uwprior.io.intrinsics_problem`: principal point outside, implausible field of view);
    None when they fit."""
    from uwprior.io import intrinsics_problem

    problem = intrinsics_problem(*(float(v) for v in intrinsics[:4]), shape)
    return None if problem is None else f"{name}: --intrinsics {problem[1]}: the point cloud will be skewed"


def run(args) -> int:
    from uwprior.errors import InputError
    from uwprior.io import VIDEO_EXTS, read_sparse

    from . import outputs as o

    out = Path(args.out).absolute()
    o.check_out_folder(out)
    if not args.inputs and not args.sequence:
        raise InputError("nothing to predict: name images, folders or videos, or --sequence DIR")
    if not 0.0 <= args.temporal_smooth < 1.0:
        raise InputError(f"--temporal-smooth {args.temporal_smooth:g}: the weight must be in [0, 1)")
    seqs = []
    for d in args.sequence:
        if not Path(d).is_dir():
            raise InputError(f"--sequence {d}: not a folder")
        if not o.FolderFrames(Path(d), exclude=out).isOpened():
            raise InputError(f"--sequence {d}: the folder holds no images")
        seqs.append(Path(d))
    _check_video_names(args.inputs)
    found = (batch.collect_inputs(args.inputs, recursive=args.recursive, allow_video=True, exclude=out)
             if args.inputs else [])
    names = {f: name for f, name in found}
    files = list(names)
    videos = [f for f in files if f.suffix.lower() in VIDEO_EXTS] + seqs
    if len({o.video_stem(v) for v in videos}) < len(videos):
        raise InputError("two videos/--sequence folders share a name; their outputs would collide")
    images = [f for f in files if f not in videos]
    if args.ply and not args.intrinsics:
        raise InputError("--ply needs --intrinsics fx,fy,cx,cy")
    if args.ply and not images:
        raise InputError("--ply: point clouds are written for images only, and every input is a video")
    if args.sparse and videos and not images:
        raise InputError("--sparse: videos and --sequence folders take no sparse points (only images do)")
    csv = resolve_sparse(args.sparse, images, missing=args.sparse_missing, names=names)
    sparse = {img: read_sparse(c) for img, c in csv.items() if c is not None}
    colour_kinds = {"metric" if f in sparse else "relative" for f in images} | ({"relative"} if videos else set())
    _check_colour_range(colour_kinds, args.vmin, args.vmax)
    from uwdepth.refine.infer import parse_intrinsics

    intr = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    vid_out = {v: o.video_paths(out, o.video_stem(v), frames_npy=args.frames) for v in videos}
    img_out = {p for f in images for p in o.image_paths(out, names[f], o.Wanted(metric=f in sparse, ply=bool(intr)))}
    for v, paths in vid_out.items():
        clash = img_out.intersection(paths)
        if clash:
            raise InputError(f"{v} and an image input would both write {sorted(clash)[0]}; give them "
                             "different names (or run them into different --out folders)")
    plan = o.plan_outputs(vid_out,
                          overwrite=args.overwrite, skip_existing=args.skip_existing)
    for f in plan.skipped:
        print(f"uwdepth predict: {f}: outputs exist, skipped (--skip-existing)", file=sys.stderr)
    for f in plan.redone:
        print(f"uwdepth predict: warning: {f}: only part of its outputs exist; writing them again",
              file=sys.stderr)
    for v in videos:
        if args.sparse:
            print(f"uwdepth predict: warning: {v}: videos take no sparse points (--sparse applies to "
                  "images); written as relative depth", file=sys.stderr)
        if args.ply:
            print(f"uwdepth predict: warning: {v}: no point cloud for a video (--ply applies to "
                  "images; --intrinsics is the video's camera for --temporal-motion)", file=sys.stderr)
    from ._runtime import set_torch_threads
    from uwdepth.refine.infer import Predictor

    torch_threads = set_torch_threads(args.threads)
    from uwdepth.refine.infer import DEFAULT_SPARSE_METHOD, SPARSE_METHODS

    method = args.sparse_method or DEFAULT_SPARSE_METHOD
    if method not in SPARSE_METHODS:
        raise InputError(f"--sparse-method {method!r}: choose from {', '.join(SPARSE_METHODS)}")
    if args.sparse_method and not args.sparse:
        raise InputError("--sparse-method needs --sparse")
    predictor = Predictor(args.model, sparse_method=method, flip_tta=args.flip_tta)
    threads = args.threads or (max(1, (os.cpu_count() or 1) // args.workers) if args.workers > 1 else 0)
    # in this process, a folder of images runs one frame per thread, each with one torch thread:
    # with small convolutions, torch's threads wait on each other (and, with the passive wait
    # policy of _runtime, sleep and wake between layers) more than they work
    in_flight = 1
    if args.workers == 1 and not args.scheduler and not args.fail_fast and len(images) > 1:
        in_flight, per_frame = batch.in_flight(args.threads)
        if in_flight > 1:
            set_torch_threads(per_frame)
    model = str(Path(args.model).absolute()) if args.model else None  # the same file on every worker
    job = PredictJob(str(out), model, method, threads, args.gray, args.vmin, args.vmax, intr,
                     args.ply_stride, flip_tta=args.flip_tta)
    frames = [batch.Frame(str(f.absolute()), names[f],
                          (sparse[f], str(csv[f])) if f in sparse else None) for f in images]
    for f in images:
        if csv and f not in sparse:
            print(f"uwdepth predict: warning: {f}: no sparse CSV; written as relative depth", file=sys.stderr)
    summary = batch.run_job(job, frames, overwrite=args.overwrite, skip_existing=args.skip_existing,
                            workers=args.workers, scheduler=args.scheduler, fail_fast=args.fail_fast,
                            progress=not args.no_progress, state=predictor,
                            threads=in_flight) if images else batch.Summary()
    set_torch_threads(torch_threads)  # videos: one frame after another, all threads on each
    for v in [v for v in videos if v in plan.todo]:
        res = o.write_video(v, out, predictor, vmin=args.vmin, vmax=args.vmax, frames_npy=args.frames,
                            overwrite=plan.todo[v], progress=not args.no_progress,
                            temporal_smooth=args.temporal_smooth,
                            temporal_window=args.temporal_window, gray=args.gray,
                            motion=args.temporal_motion, intrinsics=intr, fps=args.fps)
        if res["ended_early"]:
            print(f"uwdepth predict: warning: {v} ended early after {res['frames']} of "
                  f"{res['expected'] or '?'} frames; the {res['frames']} frames are in {res['video']}",
                  file=sys.stderr)
    n_metric = summary.kinds.get("metric", 0)
    kinds = (f"{n_metric} metric (--sparse), {summary.done - n_metric} relative" if sparse
             else "relative depth")
    n_skipped = summary.skipped + len(plan.skipped)
    skipped = f"; {n_skipped} skipped (outputs exist)" if n_skipped else ""
    print(f"wrote depth for {summary.done} image(s) [{kinds}] and {len(plan.todo)} video(s) "
          f"to {args.out}{skipped}; see <stem>_depth.json"
          + (f"; {batch.describe(summary, len(frames))}" if summary.failed else ""))
    return 2 if summary.failed else 0
