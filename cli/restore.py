"""``uwdepth restore``: remove the water from photographs with a range map (Sea-thru style).

Depth from any source: ``--depth FILE|DIR`` (what every command reads: float TIFF/NPY metres, or
integer PNG with ``--depth-scale`` / the folder's ``dataset.json``), or the network
(``--model PATH``, default the shipped one), optionally made metric by ``--sparse CSV|DIR``.
Writes per image ``<stem>_restored.png`` (8-bit sRGB; ``--format png16|tiff16`` 16-bit sRGB,
``tiff32`` float32 linear light), ``<stem>_restore.json`` (coefficients, checks, warnings, what
was clipped) and ``<stem>_restore_figure.png`` (input, depth, backscatter, illuminant, output).
A video gives ``<stem>_restored.mp4`` (8-bit sRGB) and ``<stem>_restore.json``; its depth comes
from the network, or from ``--depth DIR`` holding ``<index>.tif/.npy/.png`` per frame (index from 0,
six digits, as ``uwdepth predict --frames`` names them); with ``--per-survey`` (metric depth) one set
of coefficients is fitted over up to :data:`SURVEY_FRAMES` frames spread over the video.
See :mod:`uwprior.seathru` for the method and what scale and offset of the depth do.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HELP = "colour restoration from depth (Sea-thru style): remove backscatter and attenuation"

FORMATS = {"png": ".png", "png16": ".png", "tiff16": ".tif", "tiff32": ".tif"}
DEPTH_EXTS = (".tif", ".tiff", ".npy", ".png")
#: frames of a video that a --per-survey fit uses at most (evenly spread)
SURVEY_FRAMES = 30


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR|VIDEO")
    p.add_argument("--out", required=True, help="output folder")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--depth", metavar="FILE|DIR",
                     help="range map for one image, or a folder of <stem>.tif/.npy/.png "
                          "(or <stem>_depth.npy from uwdepth predict)")
    src.add_argument("--model", metavar="PATH", default=None,
                     help="depth from this network checkpoint (default without --depth: the shipped model)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="integer depth / scale = metres (default: the depth folder's dataset.json)")
    p.add_argument("--depth-kind", choices=("metric", "relative"), default=None,
                   help="metric (metres, used as is) or relative (offset fitted and removed); default: "
                        "metric for --depth unless its <stem>_depth.json says relative, relative for the "
                        "network without --sparse")
    p.add_argument("--sparse", metavar="CSV|DIR", default=None,
                   help="known ranges row,col,depth_m: scale and shift of the depth fitted to them (metric)")
    p.add_argument("--per-survey", action="store_true",
                   help="fit one set of coefficients over all inputs (needs metric depth), no colour seams")
    p.add_argument("--encoding", choices=("auto", "srgb", "linear"), default="auto",
                   help="input encoding (default auto: the dataset.json of the image folder's parent, else sRGB)")
    p.add_argument("--white-balance", choices=("grey-world", "grey-edge", "none"), default="grey-world",
                   help="white balance of the restored image (default grey-world)")
    p.add_argument("--attenuation", choices=("refined", "constant"), default="refined",
                   help="beta_D(z) as Sea-thru (refined, default) or one constant per channel")
    p.add_argument("--offset", choices=("auto", "check", "fit", "none"), default="auto",
                   help="depth offset: check (metric), fit (relative) by default")
    p.add_argument("--gain-cap", type=float, default=None, help="largest gain exp(beta_D z) per pixel (default 30)")
    p.add_argument("--denoise", action="store_true",
                   help="damp the amplified sensor noise (gain-weighted guided filter; for noisy photos)")
    p.add_argument("--format", choices=tuple(FORMATS), default="png",
                   help="png (8-bit sRGB, default), png16 / tiff16 (16-bit sRGB), tiff32 (float32 linear)")
    p.add_argument("--no-figure", action="store_true", help="skip <stem>_restore_figure.png")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


# ------------------------------------------------------------------------------- inputs
def _dataset_json(folder: Path) -> dict:
    meta = folder.resolve().parent / "dataset.json"
    if meta.is_file():
        try:
            return json.loads(meta.read_text())
        except json.JSONDecodeError:
            return {}
    return {}


def _depth_files(spec: str, images: list) -> dict:
    from uwprior.errors import InputError

    p = Path(spec)
    if p.is_file():
        if len(images) != 1:
            raise InputError("--depth FILE applies to one image; pass a folder of <stem> depth maps for several")
        return {images[0]: p}
    if not p.is_dir():
        raise InputError(f"{p}: no such depth file or folder")
    found = {}
    for img in images:
        cands = [p / f"{img.stem}{e}" for e in DEPTH_EXTS] + [p / f"{img.stem}_depth.npy"]
        hit = next((c for c in cands if c.is_file()), None)
        if hit is None:
            raise InputError(f"{p}: no depth map for '{img.stem}' (expected {img.stem}.tif/.npy/.png)")
        found[img] = hit
    return found


def _sparse_files(spec: str | None, images: list) -> dict:
    from uwprior.errors import InputError
    from uwprior.io import read_sparse

    if spec is None:
        return {}
    p = Path(spec)
    if p.is_dir():
        found = {img: read_sparse(p / f"{img.stem}.csv") for img in images if (p / f"{img.stem}.csv").is_file()}
        if len(found) != len(images):
            missing = next(img.stem for img in images if img not in found)
            raise InputError(f"{p}: no sparse ranges for '{missing}' (expected {missing}.csv)")
        return found
    if len(images) != 1:
        raise InputError("--sparse CSV applies to one image; pass a folder of <stem>.csv for several")
    return {images[0]: read_sparse(p)}


def metric_from_sparse(depth, points, *, name: str = "sparse points"):
    """Metric depth (m) from a depth map and sparse ranges: the ONE place sparse depth is made.

    Depth completion (:func:`uwprior.completion.complete`, method ``local``): a robust thin-plate
    spline of the points in log depth, with the given map's detail added in the proportion that
    predicts held-out points (leave-one-out). Returns (depth in metres, float32, > 0; info dict).
    """
    from uwprior.completion import complete

    res = complete(points, depth.shape, relative=depth, method="local", name=name)
    return res.depth, {"method": "uwprior.completion local (spline of the points + the map's detail)",
                       **res.info}


def _depth_kind_of(path: Path):
    meta = path.with_name(path.name.replace("_depth.npy", "_depth.json"))
    if path.name.endswith("_depth.npy") and meta.is_file():
        try:
            return json.loads(meta.read_text()).get("kind")
        except json.JSONDecodeError:
            return None
    return None


# ------------------------------------------------------------------------------- figure
def _figure(rgb_in, depth, res, out_srgb, *, metric: bool):
    import cv2
    import numpy as np

    from uwprior.seathru import encode
    from uwprior.viz import colorize, depth_range

    step = max(1, int(np.ceil(rgb_in.shape[0] / 240)))
    lo, hi = depth_range(depth, valid=depth > 0)
    bs = res.backscatter / max(float(res.backscatter.max()), 1e-6)
    il = res.illuminant / max(float(res.illuminant.max()), 1e-6)
    panels = [("input", rgb_in), (f"depth {lo:.3g}-{hi:.3g}{' m' if metric else ''}", None),
              ("backscatter (scaled)", encode(bs)), ("illuminant (scaled)", encode(il)), ("restored", out_srgb)]
    tiles = []
    for name, img in panels:
        if img is None:
            tile = colorize(depth, lo, hi, valid=depth > 0)
        else:
            tile = np.clip(np.round(np.asarray(img)[..., :3] * 255), 0, 255).astype(np.uint8)
        tile = np.ascontiguousarray(tile[::step, ::step])
        strip = np.full((22, tile.shape[1], 3), 255, np.uint8)
        cv2.putText(strip, name, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([strip, tile], axis=0))
    gap = np.full((tiles[0].shape[0], 4, 3), 255, np.uint8)
    row = [tiles[0]]
    for t in tiles[1:]:
        row += [gap, t]
    return np.concatenate(row, axis=1)


def _outputs(out: Path, stem: str, fmt: str, figure: bool) -> list:
    paths = [out / f"{stem}_restored{FORMATS[fmt]}", out / f"{stem}_restore.json"]
    if figure:
        paths.append(out / f"{stem}_restore_figure.png")
    return paths


def _write(out: Path, stem: str, rgb_in, depth, res, meta: dict, args) -> None:
    import numpy as np

    import tifffile

    from uwprior.io import atomic_write, save_image, save_json
    from uwprior.seathru import encode

    def save_tiff(path, arr, overwrite):
        atomic_write(path, lambda tmp: tifffile.imwrite(tmp, arr, photometric="rgb"), overwrite=overwrite)

    ow = args.overwrite
    srgb = encode(res.output, "srgb")
    target = out / f"{stem}_restored{FORMATS[args.format]}"
    if args.format == "png":
        save_image(target, srgb, overwrite=ow)
    elif args.format == "png16":
        save_image(target, np.round(srgb * 65535).astype(np.uint16), overwrite=ow)
    elif args.format == "tiff16":
        save_tiff(target, np.round(srgb * 65535).astype(np.uint16), overwrite=ow)
    else:
        save_tiff(target, res.output.astype(np.float32), overwrite=ow)
    if not args.no_figure:
        save_image(out / f"{stem}_restore_figure.png",
                   _figure(rgb_in, depth, res, srgb, metric=meta["depth"]["kind"] == "metric"), overwrite=ow)
    save_json(out / f"{stem}_restore.json", meta, overwrite=ow)


# -------------------------------------------------------------------------------- video
def _frame_depth(depth_dir: Path, index: int, scale):
    from uwprior.errors import InputError
    from uwprior.io import read_depth

    for e in DEPTH_EXTS:
        p = depth_dir / f"{index:06d}{e}"
        if p.is_file():
            return read_depth(p, scale=scale)
    raise InputError(f"{depth_dir}: no depth map for frame {index} (expected {index:06d}.tif/.npy/.png)")


def _frames(path: Path):
    import cv2

    from uwprior.errors import InputError
    from uwprior.io import as_float_rgb

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open video (corrupt or unsupported codec)")
    try:
        n = 0
        while True:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            yield n, as_float_rgb(frame[..., ::-1], name=f"{path} frame {n}")
            n += 1
        if n == 0:
            raise InputError(f"{path}: video has no readable frames")
    finally:
        cap.release()


def _run_video(path: Path, out: Path, args, predictor, gain_cap: float, show: bool) -> int:
    """Restore every frame of a video into ``<stem>_restored.mp4`` (written under a temporary name
    and renamed when complete). Returns the number of warnings printed."""
    import os

    import cv2
    import numpy as np
    from tqdm import tqdm

    from uwprior import seathru as st
    from uwprior.errors import InputError
    from uwprior.io import save_json

    depth_dir = Path(args.depth) if args.depth else None
    if depth_dir is not None and not depth_dir.is_dir():
        raise InputError(f"--depth for a video must be a folder of per-frame depth maps, got {depth_dir}")
    scale = args.depth_scale
    if depth_dir is not None and scale is None:
        meta = depth_dir.resolve() / "dataset.json"
        scale = json.loads(meta.read_text()).get("depth_scale") if meta.is_file() else None
    kind = args.depth_kind or ("metric" if depth_dir is not None else "relative")
    enc = "srgb" if args.encoding == "auto" else args.encoding

    def depth_of(i, rgb):
        d = _frame_depth(depth_dir, i, scale) if depth_dir is not None else predictor(rgb).depth
        if d.shape != rgb.shape[:2]:
            raise InputError(f"{path} frame {i}: depth {d.shape} and frame {rgb.shape[:2]} differ in size")
        return d

    probe = cv2.VideoCapture(str(path))
    total = int(probe.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    fps = float(probe.get(cv2.CAP_PROP_FPS) or 0) or 10.0
    probe.release()
    coefficients = None
    if args.per_survey:
        stride = max(1, total // SURVEY_FRAMES) if total > 0 else 1
        picked = [(st.linearize(rgb, enc), depth_of(i, rgb)) for i, rgb in _frames(path) if i % stride == 0]
        coefficients = st.fit([x[0] for x in picked[:SURVEY_FRAMES]], [x[1] for x in picked[:SURVEY_FRAMES]],
                              depth_kind="metric", attenuation=args.attenuation, offset=args.offset)
    out.mkdir(parents=True, exist_ok=True)
    final = out / f"{path.stem}_restored.mp4"
    tmp = out / f".{path.stem}_restored.tmp.mp4"
    writer, n, warned, first = None, 0, 0, None
    try:
        for i, rgb in tqdm(_frames(path), desc=path.name, unit="frame", disable=not show):
            res = st.seathru(st.linearize(rgb, enc), depth_of(i, rgb), encoding="linear", depth_kind=kind,
                             attenuation=args.attenuation, offset=args.offset,
                             white_balance_method=args.white_balance, gain_cap=gain_cap,
                             denoise=args.denoise, coefficients=coefficients)
            frame = np.clip(np.round(st.encode(res.output, "srgb") * 255), 0, 255).astype(np.uint8)
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (frame.shape[1], frame.shape[0]))
                if not writer.isOpened():
                    raise InputError(f"{final}: cannot create the output video (no mp4v encoder)")
                first = res
            writer.write(np.ascontiguousarray(frame[..., ::-1]))
            for w in res.stats["warnings"]:
                print(f"uwdepth restore: warning: {path.name} frame {i}: {w}", file=sys.stderr)
                warned += 1
            n += 1
        writer.release()
        writer = None
        os.replace(tmp, final)
    finally:
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
    meta = {"video": str(path), "frames": n, "depth": {"kind": kind, "source": str(depth_dir) if depth_dir
                                                        else f"network {predictor.path.name}"},
            "per_survey": bool(args.per_survey), "input_encoding": enc, "output": "mp4, 8-bit sRGB",
            "coefficients": (coefficients or first.coefficients).to_dict(),
            "coefficients_note": "one set for every frame" if args.per_survey else "of the first frame; "
                                 "every frame was fitted on its own", "warnings_printed": warned}
    save_json(out / f"{path.stem}_restore.json", meta, overwrite=args.overwrite)
    return warned


# ---------------------------------------------------------------------------------- run
def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from uwprior import seathru as st
    from uwprior.errors import InputError
    from uwprior.io import check_writable, list_images, read_depth, read_rgb

    from uwprior.io import VIDEO_EXTS

    files = list_images(args.inputs, allow_video=True)
    videos = [f for f in files if f.suffix.lower() in VIDEO_EXTS]
    images = [f for f in files if f not in videos]
    if videos and (images or len(videos) > 1):
        raise InputError("give one video on its own (its frames are restored into one video)")
    if videos and args.sparse:
        raise InputError("--sparse is not supported for videos yet")
    stems = [f.stem for f in files]
    if len(set(stems)) != len(stems):
        raise InputError("two inputs share a file stem; their outputs would collide")
    gain_cap = st.DEFAULT_GAIN_CAP if args.gain_cap is None else args.gain_cap
    if not gain_cap >= 1:
        raise InputError(f"--gain-cap must be >= 1, got {gain_cap}")
    if args.depth_scale is not None and not args.depth_scale > 0:
        raise InputError(f"--depth-scale must be > 0, got {args.depth_scale}")
    depth_files = _depth_files(args.depth, images) if args.depth and images else {}
    sparse = _sparse_files(args.sparse, images)
    if args.per_survey:
        kinds = {args.depth_kind} if args.depth_kind else set()
        if not sparse and (not args.depth or "relative" in kinds
                           or any(_depth_kind_of(p) == "relative" for p in depth_files.values())):
            raise InputError("--per-survey needs metric depth (--depth in metres, or --sparse): relative "
                             "maps differ in scale from frame to frame")
    out = Path(args.out)
    if videos:
        check_writable([out / f"{videos[0].stem}_restored.mp4", out / f"{videos[0].stem}_restore.json"],
                       overwrite=args.overwrite)
    else:
        check_writable([p for s in stems for p in _outputs(out, s, args.format, not args.no_figure)],
                       overwrite=args.overwrite)
    predictor = None
    if not args.depth:
        from uwdepth.refine.infer import Predictor

        predictor = Predictor(args.model)

    def load(f):
        enc = args.encoding
        if enc == "auto":
            enc = "linear" if _dataset_json(f.parent).get("rgb_encoding") == "linear" else "srgb"
        rgb = read_rgb(f)
        info = {}
        if predictor is not None:
            depth = predictor(rgb).depth
            kind = "relative"
            info["source"] = f"network {predictor.path.name} ({predictor.variant})"
        else:
            dp = depth_files[f]
            scale = args.depth_scale
            if scale is None:
                scale = _dataset_json(dp.parent).get("depth_scale")
            depth = read_depth(dp, scale=scale)
            kind = args.depth_kind or _depth_kind_of(dp) or "metric"
            info["source"] = str(dp)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"{f}: depth {depth.shape} and image {rgb.shape[:2]} differ in size")
        if f in sparse:
            depth, fit = metric_from_sparse(depth, sparse[f])
            kind = "metric"
            info["sparse_fit"] = fit
        if predictor is not None and args.depth_kind:
            kind = args.depth_kind
        info["kind"] = kind
        return rgb, st.linearize(rgb, enc), depth, kind, enc, info

    if videos:
        warned = _run_video(videos[0], out, args, predictor, gain_cap, not args.no_progress)
        print(f"restored {videos[0]} into {out / (videos[0].stem + '_restored.mp4')}"
              + (f" ({warned} warning(s))" if warned else ""))
        return 0
    show = not args.no_progress and len(images) > 1
    coefficients = None
    if args.per_survey:
        loaded = [load(f) for f in tqdm(images, desc="restore: read", unit="image", disable=not show)]
        coefficients = st.fit([x[1] for x in loaded], [x[2] for x in loaded], depth_kind="metric",
                              attenuation=args.attenuation, offset=args.offset)
    warned = 0
    for k, f in enumerate(tqdm(images, desc="restore", unit="image", disable=not show)):
        rgb, lin, depth, kind, enc, info = loaded[k] if args.per_survey else load(f)
        v = depth > 0
        span = st.depth_span(depth, v) if v.mean() >= 0.05 else 0.0
        if span == 0.0 and v.any() and np.ptp(depth[v]) == 0:
            raise InputError(f"{f}: depth is constant: nothing separates attenuation from scene colour")
        res = st.seathru(lin, depth, encoding="linear", depth_kind=kind, attenuation=args.attenuation,
                         offset=args.offset, white_balance_method=args.white_balance, gain_cap=gain_cap,
                         denoise=args.denoise, coefficients=coefficients)
        res.stats["encoding"] = enc
        med = float(np.median(depth[v]))
        c = res.coefficients
        meta = {"image": str(f), "depth": {**info, "median": round(med, 4), "span_p95_p5_over_median": round(span, 4)},
                "method": "Sea-thru style (Akkaynak & Treibitz 2019) on the revised model; uwprior.seathru",
                "input_encoding": enc, "output": f"{args.format}: " + ("float32 linear light" if args.format == "tiff32"
                                                                       else "sRGB-encoded"),
                "per_survey": bool(args.per_survey),
                "coefficients": c.to_dict((float(np.percentile(depth[v], 5)), med, float(np.percentile(depth[v], 95)))),
                "checks": {"jerlov": res.stats["jerlov"], "warnings": res.stats["warnings"]},
                "clipping": {k2: res.stats[k2] for k2 in ("clipped_low", "gain_capped", "clipped_high",
                                                          "gain_cap", "filled_fraction", "exposure_scale")},
                "denoise": bool(args.denoise),
                "white_balance": args.white_balance}
        for w in res.stats["warnings"]:
            print(f"uwdepth restore: warning: {f.name}: {w}", file=sys.stderr)
            warned += 1
        _write(out, f.stem, rgb, depth, res, meta, args)
    print(f"restored {len(images)} image(s) into {out}" + (f" ({warned} warning(s))" if warned else ""))
    return 0
