"""``uwdepth restore``: remove the water from photographs with a range map (Sea-thru style).

Depth from any source: ``--depth FILE|DIR`` (what every command reads: float TIFF/NPY metres, or
integer PNG with ``--depth-scale`` / the folder's ``dataset.json``), or the network
(``--model PATH``, default the shipped one), optionally made metric by ``--sparse CSV|DIR``.
Writes per image ``<stem>_restored.png`` (8-bit sRGB; ``--format png16|tiff16`` 16-bit sRGB,
``tiff32`` float32 linear light), ``<stem>_restore.json`` (coefficients, checks, warnings, what
was clipped) and ``<stem>_restore_figure.png`` (input, depth, backscatter, illuminant, output).
A video gives ``<stem>_restored.mp4`` (8-bit sRGB) and ``<stem>_restore.json``; its depth comes
from the network, or from ``--depth DIR`` holding ``<index>.tif/.npy/.png`` per frame (index from 0,
six digits, as ``uwdepth predict --frames`` names them; metres unless the ``DIR.json`` beside the
folder, which predict writes, says relative; a map for every frame, and none past the last (the
folder of another, longer video), is checked before any work; only a truncated copy of the video
the maps were made for leaves some unused, named in its ended-early warning and the JSON);
with ``--per-survey`` (metric depth) one set of coefficients is fitted over up to
:data:`SURVEY_FRAMES` frames spread over the video (a streamed file that does not record its
length is counted first). A constant frame (all black or saturated) is written as read, named in
one warning and listed in the JSON; an fps the output cannot carry is replaced and noted.
See :mod:`uwprior.seathru` for the method and what scale and offset of the depth do.

Images go through the archive layer (:mod:`uwdepth.cli.batch`, :class:`RestoreJob`): ``--workers
N`` / ``--scheduler``, ``<out>/manifest.jsonl``, ``--skip-existing``, ``--fail-fast``,
``--recursive`` (outputs, and the ``--depth`` / ``--sparse`` folders, mirror the tree: ``d3/0001``
is restored with ``DEPTH/d3/0001.tif``, else ``DEPTH/0001.tif``) and list files. A ``--depth``
folder of ``uwdepth predict --sequence DIR --frames`` (numbered maps, ``frame_names`` in the
``DIR.json`` beside it) gives each image the map its frame name is listed with. ``--per-survey``
fits its coefficients here, once, over every input (also those ``--skip-existing`` will skip, so a
resumed survey keeps the coefficients of its first run), and gives them to every worker; a depth
that fit had to compute (network, ``--sparse``) is kept on disk in a temporary folder under
``--out`` (removed at the end) and read back by the job instead of being computed twice. A video
is restored in this process (the <= :data:`SURVEY_FRAMES` frames of its fit keep their depth).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from . import batch
from .outputs import CONSTANT_CODES

HELP = "colour restoration from depth (Sea-thru style): remove backscatter and attenuation"

FORMATS = {"png": ".png", "png16": ".png", "tiff16": ".tif", "tiff32": ".tif"}
DEPTH_EXTS = (".tif", ".tiff", ".npy", ".png")
#: frames of a video that a --per-survey fit uses at most (evenly spread)
SURVEY_FRAMES = 30


def add_arguments(p) -> None:
    p.add_argument("inputs", nargs="+", metavar="IMAGE|DIR|LIST.txt|VIDEO")
    p.add_argument("--out", required=True, help="output folder")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--depth", metavar="FILE|DIR",
                     help="depth map (z-depth, or range along the rays; see --intrinsics) for one image, or a "
                          "folder of <stem>.tif/.npy/.png (or <stem>_depth.npy from uwdepth predict)")
    src.add_argument("--model", metavar="PATH", default=None,
                     help="depth from this network checkpoint (default without --depth: the shipped model)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="integer depth / scale = metres (default: the depth folder's dataset.json)")
    p.add_argument("--depth-kind", choices=("metric", "relative"), default=None,
                   help="metric (metres, used as is) or relative (offset fitted and removed); default: "
                        "metric for --depth unless its <stem>_depth.json says relative, relative for the "
                        "network without --sparse")
    p.add_argument("--sparse", metavar="CSV|DIR", default=None,
                   help="known depths row,col,depth_m (z-depth, metres): the depth completed from them (uwprior.completion "
                        "'local': the points, with the detail of the --depth map or the network's depth between them) is metric")
    p.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY",
                   help="pinhole intrinsics in pixels of the inputs: metric z-depth (distance along the "
                        "optical axis, what predict, simulate and FLSea write) becomes the range along each "
                        "pixel's ray that the model needs (default: a dataset folder's intrinsics, "
                        "dataset.json or meta/<stem>.json; else the z-depth is used as range, as the JSON says)")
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
    batch.add_arguments(p, threads=" for the network's depth")


# ------------------------------------------------------------------------------- inputs
def _dataset_json(folder: Path) -> dict:
    """The ``dataset.json`` beside a depth folder, or {}; a corrupt one is one clear error (as
    ``evaluate`` says), not silently ignored."""
    from uwprior.io import read_dataset_json

    meta = folder.resolve().parent / "dataset.json"
    return read_dataset_json(meta) if meta.is_file() else {}


#: what the ``clipping`` numbers of ``<stem>_restore.json`` are (:func:`uwprior.seathru.restore`)
CLIPPING_NOTE = ("fractions of pixels, per channel (R, G, B): clipped_low, direct signal below 0 (I below the "
                 "backscatter); gain_capped, gain exp(beta_D z) capped at gain_cap; clipped_high, above 1 after "
                 "white balance; filled_fraction: pixels without valid depth (<= 0), given the nearest valid "
                 "pixel's; exposure_scale: the factor (<= 1) that keeps the 99th percentile at most 1")


def _depth_unit(kind: str) -> str:
    return "m" if kind == "metric" else "relative (no unit; larger = farther)"


def _pinhole(image: Path, shape: tuple, intrinsics) -> tuple | None:
    """``((fx, fy, cx, cy), source)`` in pixels of ``image`` (shape (H, W)), or None: ``intrinsics``
    (``--intrinsics``), else those of the dataset folder the image is in (``<root>/rgb/<image>``;
    ``dataset.json``'s ``intrinsics``, else ``meta/<stem>.json``'s, as ``uwdepth simulate`` writes
    them), scaled to the image's size when their ``width`` / ``height`` differ."""
    from uwprior.io import pinhole_from_meta, read_dataset_json

    if intrinsics is not None:
        return tuple(float(v) for v in intrinsics), "--intrinsics"
    image = Path(image)
    if image.parent.name != "rgb":
        return None
    root = image.parent.parent  # as the user named it (it goes into the JSON)
    for meta in (root / "dataset.json", root / "meta" / f"{image.stem}.json"):
        k = pinhole_from_meta(read_dataset_json(meta).get("intrinsics"), shape) if meta.is_file() else None
        if k is not None:
            return k, str(meta)
    return None


def as_range(depth, kind: str, camera: tuple | None) -> tuple:
    """``(depth for the model, note, warning or None)``: metric z-depth made the range along each
    pixel's ray (:func:`uwprior.seathru.range_from_z`) when ``camera`` (from :func:`_pinhole`) is
    known, with a warning when it does not fit the map (:func:`uwprior.io.intrinsics_problem`);
    otherwise, and for relative depth (whose zero is unknown, so no ray factor applies to it), the
    depth as given, and the note says so."""
    from uwprior.io import intrinsics_problem
    from uwprior.seathru import range_from_z

    if kind == "metric" and camera is not None:
        (fx, fy, cx, cy), source = camera
        problem = intrinsics_problem(fx, fy, cx, cy, depth.shape)
        return (range_from_z(depth, fx, fy, cx, cy),
                f"metric z-depth made range along each pixel's ray with the intrinsics of {source} (fx, fy, "
                f"cx, cy = {fx:.6g}, {fy:.6g}, {cx:.6g}, {cy:.6g} px)",
                None if problem is None else f"{source} {problem[1]}: the ranges are skewed")
    if kind == "metric":
        return depth, ("used as the range along each ray as given (no intrinsics: if it is z-depth, pass "
                       "--intrinsics; corners at a 60 degree field of view are 1.2x farther along their ray)"), None
    return depth, ("relative: used as range with its offset fitted (its zero is unknown, so the ray lengths "
                   "of --intrinsics are not applied)"), None


def _candidates(folder: Path, name: str, stem: str, patterns, *, shared: bool = False) -> list:
    """Files in ``folder`` for an input named ``name`` (``dive3/0001`` with ``--recursive``, the
    folder tree mirrored) or, failing that, its ``stem``, unless several inputs share that stem
    (``shared``: one file would serve all of them)."""
    keys = [name] + ([stem] if stem != name and not shared else [])
    return [folder / pat.format(k) for k in keys for pat in patterns]


def _shared_stems(images: list) -> set:
    from collections import Counter

    n = Counter(img.stem for img, _ in images)
    return {s for s, k in n.items() if k > 1}


def _depth_files(spec: str, images: list) -> dict:
    """``{image: depth path}`` for ``(path, name)`` pairs, from ``--depth FILE|DIR``."""
    from uwprior.errors import InputError

    p = Path(spec)
    if p.is_file():
        if len(images) != 1:
            raise InputError("--depth FILE applies to one image; pass a folder of <stem> depth maps for several")
        return {images[0][0]: p}
    if not p.is_dir():
        raise InputError(f"{p}: no such depth file or folder")
    names = _folder_frame_names(p)
    if names is not None:  # predict --sequence DIR --frames: maps numbered by frame, named in the JSON
        return _sequence_depth_files(p, names, images)
    found = {}
    patterns = [f"{{}}{e}" for e in DEPTH_EXTS] + ["{}_depth.npy"]
    shared = _shared_stems(images)
    for img, name in images:
        hit = next((c for c in _candidates(p, name, img.stem, patterns, shared=img.stem in shared)
                    if c.is_file()), None)
        if hit is None:
            raise InputError(f"{p}: no depth map for '{name}' (expected {name}.tif/.npy/.png"
                             + (f"; several inputs are named {img.stem}, so {img.stem}.* is not used)"
                                if img.stem in shared else ")"))
        found[img] = hit
    return found


def _sequence_depth_files(folder: Path, names: list, images: list) -> dict:
    """``{image: depth path}`` for ``(path, name)`` pairs from the folder ``uwdepth predict
    --sequence DIR --frames`` writes: its maps are numbered by frame (``000000.npy`` on) and
    ``frame_names[i]`` in the JSON beside it is the image of map ``i``, so frames named
    ``000001.png`` on (as ffmpeg numbers them) are given maps 0, 1, ..., not their namesakes."""
    from collections import Counter

    from uwprior.errors import InputError

    meta = f"{folder.resolve().name}.json"
    index = {}
    for i, n in enumerate(names):
        index.setdefault(n, i)
    twice = {n for n, k in Counter(img.name for img, _ in images).items() if k > 1}
    found = {}
    for img, name in images:
        i = index.get(img.name)
        hit = _frame_depth_path(folder, i) if i is not None and img.name not in twice else None
        if hit is None:
            why = (f"several inputs are named {img.name}; {meta} names frames by file name only"
                   if img.name in twice else f"{meta} lists no frame {img.name}" if i is None else
                   f"{meta} names it frame {i}: expected {i:06d}.tif/.npy/.png")
            raise InputError(f"{folder}: no depth map for '{name}' ({why})")
        found[img] = hit
    return found


def _sparse_files(spec: str | None, images: list) -> dict:
    """``{image: (sparse points, their CSV)}`` for ``(path, name)`` pairs, from ``--sparse CSV|DIR``
    (read here, so that a bad CSV is refused before any work)."""
    from uwprior.errors import InputError
    from uwprior.io import read_sparse

    if spec is None:
        return {}
    p = Path(spec)
    if p.is_dir():
        found = {}
        shared = _shared_stems(images)
        for img, name in images:
            hit = next((c for c in _candidates(p, name, img.stem, ["{}.csv"], shared=img.stem in shared)
                        if c.is_file()), None)
            if hit is None:
                raise InputError(f"{p}: no sparse ranges for '{name}' (expected {name}.csv"
                                 + (f"; several inputs are named {img.stem}, so {img.stem}.csv is not used)"
                                    if img.stem in shared else ")"))
            found[img] = (read_sparse(hit), str(hit))
        return found
    if len(images) != 1:
        raise InputError("--sparse CSV applies to one image; pass a folder of <stem>.csv for several")
    return {images[0][0]: (read_sparse(p), str(p))}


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


def _read_json(meta: Path) -> dict:
    """The JSON object in ``meta`` (a ``_depth.json`` predict writes), or {} (no such file, not
    the JSON predict writes)."""
    if not meta.is_file():
        return {}
    try:
        doc = json.loads(meta.read_bytes())
    except ValueError:  # JSONDecodeError and UnicodeDecodeError: not the JSON predict writes
        return {}
    return doc if isinstance(doc, dict) else {}


def _json_kind(meta: Path) -> str | None:
    """The ``kind`` (``metric`` / ``relative``) a ``_depth.json`` records, or None (no such file,
    not the JSON predict writes, no kind)."""
    kind = _read_json(meta).get("kind")
    return kind if kind in ("metric", "relative") else None


def _folder_json(folder: Path) -> Path | None:
    """The ``<folder>.json`` beside a depth folder (None for a root)."""
    folder = Path(folder).resolve()
    return folder.with_name(folder.name + ".json") if folder.name else None


def _folder_frame_names(folder: Path) -> list | None:
    """The ``frame_names`` (the image of each numbered map) that the ``<folder>.json`` beside a
    depth folder records, as ``uwdepth predict --sequence DIR --frames`` writes it, or None."""
    meta = _folder_json(folder)
    names = _read_json(meta).get("frame_names") if meta is not None else None
    return names if isinstance(names, list) and all(isinstance(n, str) for n in names) else None


def _folder_depth_kind(folder: Path) -> str | None:
    """The depth kind that the ``<folder>.json`` beside a depth folder records, or None.

    ``uwdepth predict VIDEO --frames`` writes its per-frame maps into ``<stem>_depth/`` and says
    what they are (relative, for the network alone) in ``<stem>_depth.json`` beside that folder.
    """
    meta = _folder_json(folder)
    return _json_kind(meta) if meta is not None else None


def _depth_kind_of(path: Path):
    """The depth kind recorded for one depth map: the ``<stem>_depth.json`` of a
    ``<stem>_depth.npy``, else the JSON beside its folder (:func:`_folder_depth_kind`), or None."""
    kind = _json_kind(path.with_name(path.name.replace("_depth.npy", "_depth.json"))) \
        if path.name.endswith("_depth.npy") else None
    return kind or _folder_depth_kind(path.parent)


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


# -------------------------------------------------------------------------------- video
def _frame_depth_path(depth_dir: Path, index: int) -> Path | None:
    """The depth map of frame ``index`` (from 0) in ``depth_dir`` (``<index:06d>.tif/.tiff/.npy/.png``,
    as ``uwdepth predict --frames`` names them), or None."""
    return next((p for p in (depth_dir / f"{index:06d}{e}" for e in DEPTH_EXTS) if p.is_file()), None)


def _frame_depth_indices(depth_dir: Path) -> set:
    """The frame indices that have a depth map in ``depth_dir`` (the names
    :func:`_frame_depth_path` reads: ``000012.tif`` is frame 12); other files are not counted."""
    found = set()
    for p in depth_dir.iterdir():
        s = p.stem
        if p.suffix in DEPTH_EXTS and s.isascii() and s.isdigit() and f"{int(s):06d}" == s and p.is_file():
            found.add(int(s))
    return found


def _frame_depth(depth_dir: Path, index: int, scale):
    from uwprior.errors import InputError
    from uwprior.io import read_depth

    p = _frame_depth_path(depth_dir, index)
    if p is None:
        raise InputError(f"{depth_dir}: no depth map for frame {index} (expected {index:06d}.tif/.npy/.png)")
    return read_depth(p, scale=scale)


def _count_frames(path: Path) -> int:
    """The number of frames of a video, by reading it once (a streamed file does not record it, a
    truncated one records more); a decode failure mid-stream ends it there, as in :func:`_frames`."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    try:
        while cap.isOpened() and cap.grab():
            n += 1
    except cv2.error:
        pass
    finally:
        cap.release()
    return n


def _ranges(indices: list) -> str:
    """Sorted frame indices as short text: ``[0, 1, 2, 5]`` -> ``"0-2, 5"``."""
    runs = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


#: a decoded video frame whose values span at most ``CONSTANT_CODES`` 8-bit codes is constant (as
#: ``predict VIDEO`` judges frames, :data:`uwdepth.cli.outputs.CONSTANT_CODES`): nothing to restore
FRAME_SPREAD = (CONSTANT_CODES + 0.5) / 255.0


def _frames(path: Path):
    import cv2

    from uwprior.errors import InputError
    from uwprior.io import as_float_rgb, check_min_size

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open video (corrupt or unsupported codec)")
    try:
        n = 0
        while True:
            try:
                ok, frame = cap.read()
            except cv2.error:  # a decode failure mid-stream ends the video here, as for predict
                break
            if not ok or frame is None:
                break
            if n == 0:
                check_min_size(frame, name=str(path))
            yield n, as_float_rgb(frame[..., ::-1], name=f"{path} frame {n}")
            n += 1
        if n == 0:
            raise InputError(f"{path}: video has no readable frames")
    finally:
        cap.release()


def _run_video(path: Path, out: Path, args, predictor, gain_cap: float, show: bool, intrinsics=None) -> int:
    """Restore every frame of a video into ``<stem>_restored.mp4`` and ``<stem>_restore.json``.

    The video is written under a temporary name; both files are renamed into place as one set
    when complete. What can be checked before any work is: a ``--depth DIR`` must hold a map for
    every frame and none past the last (when the frame count is known, or counted for a streamed
    file; counted too when the maps disagree with a header's count), except that the maps of a
    truncated file's lost frames (below the count its header records) are left unused, named in
    the ended-early warning and listed in the JSON (``depth.unused_maps``). A constant frame
    (all black or saturated: nothing to restore) is written as read, listed in the JSON and named
    in one warning. A frame rate the output cannot carry (none, NaN, a 90 kHz clock) is replaced
    (:func:`uwprior.io.video_timing`) and noted.

    Parameters
    ----------
    path, out : Path
        The video; the output folder.
    args : argparse.Namespace
        The ``restore`` options.
    predictor : uwdepth.refine.infer.Predictor or None
        The network, when the depth does not come from ``--depth``.
    gain_cap : float
        Largest gain per pixel.
    show : bool
        Whether to show a progress bar.

    Returns
    -------
    int
        The number of warnings printed.
    """
    import os

    import cv2
    import numpy as np
    from tqdm import tqdm

    from uwprior import seathru as st
    from uwprior.errors import InputError
    from uwprior.io import atomic_write_set, is_constant, json_writer, read_dataset_json, video_timing

    depth_dir = Path(args.depth) if args.depth else None
    if depth_dir is not None and not depth_dir.is_dir():
        raise InputError(f"--depth for a video must be a folder of per-frame depth maps, got {depth_dir}")
    scale = args.depth_scale
    if depth_dir is not None and scale is None:
        meta = depth_dir.resolve() / "dataset.json"
        scale = read_dataset_json(meta).get("depth_scale") if meta.is_file() else None
    depth_info = {"source": str(depth_dir) if depth_dir else f"network {predictor.path.name}"}
    if args.depth_kind:
        kind = args.depth_kind
    elif depth_dir is not None:
        kind = _folder_depth_kind(depth_dir)
        if kind:  # e.g. the relative depth of uwdepth predict VIDEO --frames
            depth_info["kind_from"] = str(depth_dir.resolve().with_name(depth_dir.resolve().name + ".json"))
        kind = kind or "metric"
    else:
        kind = "relative"
    enc = "srgb" if args.encoding == "auto" else args.encoding

    def depth_of(i, rgb):
        d = _frame_depth(depth_dir, i, scale) if depth_dir is not None else predictor(rgb).depth
        if d.shape != rgb.shape[:2]:
            raise InputError(f"{path} frame {i}: depth {d.shape} and frame {rgb.shape[:2]} differ in size")
        d, depth_info["as_range"], skewed = as_range(d, kind, None if intrinsics is None else (intrinsics, "--intrinsics"))
        if skewed and "intrinsics_warning" not in depth_info:  # the same for every frame: once
            depth_info["intrinsics_warning"] = skewed
            print(f"uwdepth restore: warning: {path.name}: {skewed}", file=sys.stderr)
        return d

    probe = cv2.VideoCapture(str(path))
    fps, expected, fps_note = video_timing(probe)  # expected: None when the file does not say
    probe.release()
    total, count_note = expected, None
    if expected is None:
        count_note = "the video does not record its frame count (a streamed file)"
        uses = [u for u, on in (("the --per-survey spread", args.per_survey),
                                ("the --depth check", depth_dir is not None)) if on]
        if uses:
            total = _count_frames(path)
            count_note += f"; counted by reading it once ({total} frames) for " + " and ".join(uses)
    have = set()  # the frames with a depth map in depth_dir
    if depth_dir is not None and total:  # before any work: a map for every frame, none past the last
        have = _frame_depth_indices(depth_dir)
        missing = [i for i in range(total) if i not in have]
        extra = sorted(i for i in have if i >= total)
        if (missing or extra) and expected is not None:
            # the count a header records can be off: a truncated file says more frames than it has
            # (predict wrote maps for those it read), an estimate can say fewer; count them
            total = _count_frames(path)
            missing = [i for i in range(total) if i not in have]
            extra = sorted(i for i in have if i >= total)
        if missing:
            raise InputError(f"{depth_dir}: {total - len(missing)} depth maps for the {total} frames of "
                             f"{path.name}: none for frame(s) {_ranges(missing)} (expected "
                             f"{missing[0]:06d}.tif/.npy/.png, frames numbered from 0)")
        # maps past the last frame: a truncated copy of the video they were made for keeps its
        # header's count (they are its lost frames, warned about at the end); else another video's
        if extra and not (expected is not None and total < expected and extra[-1] < expected):
            frames = f"the {total} frames" if expected is None or total >= expected else \
                f"the {total} readable frames (of {expected} it records)"
            raise InputError(f"{depth_dir}: {len(have)} depth maps for {frames} of {path.name}: maps for "
                             f"frame(s) {_ranges(extra)} have no frame in it (the depth folder of another, "
                             "longer video? give the folder made for this one)")
    coefficients = None
    known = {}  # depth of the frames the survey fit used (at most SURVEY_FRAMES), not read again
    if args.per_survey:
        picks = set(np.linspace(0, total - 1, min(total, SURVEY_FRAMES)).round().astype(int).tolist()) \
            if total else set(range(SURVEY_FRAMES))  # evenly spread (total 0: unreadable, refused below)
        lins = []
        for i, rgb in _frames(path):
            if i in picks and not is_constant(rgb, spread=FRAME_SPREAD):
                known[i] = depth_of(i, rgb)
                lins.append(st.linearize(rgb, enc))
            if i >= max(picks):
                break
        if not lins:
            raise InputError(f"{path}: every frame the --per-survey fit would use is constant "
                             "(all black or saturated): nothing to fit")
        coefficients = st.fit(lins, list(known.values()), depth_kind="metric", attenuation=args.attenuation,
                              offset=args.offset)
        del lins
    from .outputs import _remove_if_empty, make_folder

    made = make_folder(out)  # removed again (when still empty) if the video fails
    final = out / f"{path.stem}_restored.mp4"
    tmp = out / f".{path.stem}_restored.tmp.mp4"
    writer, n, warned, first, done = None, 0, 0, None, False
    passed = []  # constant frames, written as read
    try:
        for i, rgb in tqdm(_frames(path), desc=path.name, unit="frame", disable=not show):
            if is_constant(rgb, spread=FRAME_SPREAD):
                passed.append(i)
                frame = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)
                res = None
            else:
                d = known.pop(i) if i in known else depth_of(i, rgb)
                try:
                    res = st.seathru(st.linearize(rgb, enc), d, encoding="linear", depth_kind=kind,
                                     attenuation=args.attenuation, offset=args.offset,
                                     white_balance_method=args.white_balance, gain_cap=gain_cap,
                                     denoise=args.denoise, coefficients=coefficients)
                except InputError as exc:
                    raise InputError(f"{path} frame {i}: {exc}") from None
                frame = np.clip(np.round(st.encode(res.output, "srgb") * 255), 0, 255).astype(np.uint8)
                if first is None:
                    first = res
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (frame.shape[1], frame.shape[0]))
                if not writer.isOpened():
                    raise InputError(f"{final}: cannot create the output video (mp4v at {fps:g} fps, "
                                     f"{frame.shape[1]}x{frame.shape[0]})")
            writer.write(np.ascontiguousarray(frame[..., ::-1]))
            for w in res.stats["warnings"] if res is not None else ():
                print(f"uwdepth restore: warning: {path.name} frame {i}: {w}", file=sys.stderr)
                warned += 1
            n += 1
        writer.release()
        writer = None
        if first is None:
            raise InputError(f"{path}: every frame is constant (all black or saturated): nothing to restore")
        notes = [fps_note] if fps_note else []
        if passed:
            notes.append(f"{len(passed)} constant frame(s) (all black or saturated) written as read, "
                         f"not restored: frame(s) {_ranges(passed)}")
        for note in notes:
            print(f"uwdepth restore: warning: {path.name}: {note}", file=sys.stderr)
            warned += 1
        warned += "intrinsics_warning" in depth_info  # printed once, at the first frame's depth
        early = expected is not None and n < expected
        unused = sorted(i for i in have if i >= n)  # depth maps of frames the file lost
        if unused:
            depth_info["unused_maps"] = unused
        if early:  # as predict does: the frames that could be read are written, and the user is told
            print(f"uwdepth restore: warning: {path.name}: the video ended early ({n} of {expected} frames "
                  "readable; the file may be truncated)"
                  + (f"; the depth maps of frame(s) {_ranges(unused)} in {depth_dir} were not used (taken "
                     "to be of the frames it lost: frame i was given map i)" if unused else ""),
                  file=sys.stderr)
            warned += 1
        meta = {"video": str(path), "frames": n, "expected_frames": expected, "ended_early": early,
                **({"frame_count_note": count_note} if count_note else {}),
                "fps": fps, **({"fps_note": fps_note} if fps_note else {}),
                "depth": {"kind": kind, "unit": _depth_unit(kind), **depth_info},
                "per_survey": bool(args.per_survey), "input_encoding": enc, "output": "mp4, 8-bit sRGB",
                "unrestored_frames": passed,
                "unrestored_note": "constant frames (all black or saturated): nothing to restore, written as read",
                "coefficients": (coefficients or first.coefficients).to_dict(),
                "coefficients_note": "one set for every frame" if args.per_survey else "of the first restored "
                                     "frame; every frame was fitted on its own", "warnings_printed": warned}
        # the video and its JSON as one set: both appear, or neither (--skip-existing reaches here
        # only when not every output exists: the set is written anew)
        atomic_write_set([(final, lambda t: os.replace(tmp, t)),
                          (out / f"{path.stem}_restore.json", json_writer(meta))],
                         overwrite=args.overwrite or args.skip_existing)
        done = True
    finally:
        if writer is not None:
            writer.release()
        if tmp.exists():
            tmp.unlink()
        if not done:
            _remove_if_empty(made)
    return warned


# -------------------------------------------------------------------- survey coefficients
def pack_coefficients(c) -> str:
    """:class:`uwprior.seathru.Coefficients` as a JSON string that :func:`unpack_coefficients`
    turns back into the same values bit for bit (arrays and NumPy scalars keep their dtype;
    floats are written with ``repr``, which round-trips exactly). A string is hashable, so the
    ``--per-survey`` coefficients can be a field of the frozen :class:`RestoreJob`."""
    import dataclasses

    import numpy as np

    def enc(v):
        if dataclasses.is_dataclass(v):
            return {f.name: enc(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, np.ndarray):
            return {"__array__": v.dtype.str, "shape": list(v.shape), "values": v.ravel().tolist()}
        if isinstance(v, np.generic):
            return {"__scalar__": v.dtype.str, "value": v.item()}
        if isinstance(v, (list, tuple)):
            return [enc(x) for x in v]
        return v

    return json.dumps(enc(c), sort_keys=True)


def unpack_coefficients(text: str):
    """The :class:`uwprior.seathru.Coefficients` that :func:`pack_coefficients` wrote."""
    import numpy as np

    from uwprior import seathru as st

    def dec(v):
        if isinstance(v, dict) and "__array__" in v:
            return np.array(v["values"], dtype=np.dtype(v["__array__"])).reshape(v["shape"])
        if isinstance(v, dict) and "__scalar__" in v:
            return np.dtype(v["__scalar__"]).type(v["value"])
        if isinstance(v, list):
            return [dec(x) for x in v]
        return v

    d = json.loads(text)
    return st.Coefficients(backscatter=st.Backscatter(**{k: dec(x) for k, x in d.pop("backscatter").items()}),
                           attenuation=st.Attenuation(**{k: dec(x) for k, x in d.pop("attenuation").items()}),
                           **{k: dec(x) for k, x in d.items()})


# ------------------------------------------------------------------------------- the job
@dataclass(frozen=True)
class RestoreJob(batch.FrameJob):
    """``restore`` for one image (the per-frame job of :mod:`uwdepth.cli.batch`).

    A frame's ``data`` is ``(image as given, depth file or None, sparse points or None, their
    CSV or None)``: the image's path as the user named it (it goes into the JSON, as before the
    batch layer), its ``--depth`` map (``None``: depth from the network, loaded once per worker by
    :meth:`load`) and its ``--sparse`` ranges (named by their CSV in messages). ``coefficients``:
    the ``--per-survey`` fit (:func:`pack_coefficients`), the same for every frame, or ``None``
    (each frame fitted alone).
    ``depth_cache``: a folder where the ``--per-survey`` fit left the depth it computed per frame
    (network and/or ``--sparse``; :meth:`cache_depth`), read instead of computing it again.
    """

    out: str
    network: bool
    model: str | None = None
    threads: int = 0
    fmt: str = "png"
    figure: bool = True
    encoding: str = "auto"
    white_balance: str = "grey-world"
    attenuation: str = "refined"
    offset: str = "auto"
    gain_cap: float = 30.0
    denoise: bool = False
    depth_kind: str | None = None
    depth_scale: float | None = None
    intrinsics: tuple | None = None
    coefficients: str | None = None
    depth_cache: str | None = None
    command = "restore"

    def outputs(self, frame) -> list[Path]:
        return _outputs(Path(self.out), frame.name, self.fmt, self.figure)

    def load(self):
        if not self.network:
            return None
        from ._runtime import set_torch_threads
        from uwdepth.refine.infer import Predictor

        set_torch_threads(self.threads)
        return Predictor(self.model)

    def _cached(self, frame) -> Path | None:
        if self.depth_cache is None:
            return None
        import hashlib

        return Path(self.depth_cache) / hashlib.sha1(frame.path.encode()).hexdigest()[:20]

    def computed_depth(self, frame) -> bool:
        """Whether this frame's depth is computed (network or ``--sparse``), not just read."""
        return frame.data[1] is None or frame.data[2] is not None

    def cache_depth(self, frame, depth, kind: str, info: dict) -> None:
        """Keep a computed depth (.npy as it is, + its kind and info) for the job's pass."""
        import os

        import numpy as np

        key = self._cached(frame)
        if key is None or not self.computed_depth(frame):
            return
        for suffix, write in ((".npy", lambda f: np.save(f, np.asarray(depth))),
                              (".json", lambda f: f.write(json.dumps({"kind": kind, "info": info}).encode()))):
            tmp = key.with_name(key.name + ".tmp" + suffix)
            with open(tmp, "wb") as fh:
                write(fh)
            os.replace(tmp, key.with_suffix(suffix))

    def read(self, predictor, frame):
        """``(rgb, linear rgb, depth, depth kind, encoding, depth info)`` of one frame."""
        import numpy as np

        from uwprior import seathru as st
        from uwprior.errors import InputError
        from uwprior.io import check_min_size, read_depth, read_rgb

        shown, dp, points, csv = frame.data
        f = Path(frame.path)
        enc = self.encoding
        if enc == "auto":
            enc = "linear" if _dataset_json(f.parent).get("rgb_encoding") == "linear" else "srgb"
        rgb = read_rgb(f)
        check_min_size(rgb, name=shown)
        key = self._cached(frame)
        if key is not None and key.with_suffix(".json").is_file():
            meta = json.loads(key.with_suffix(".json").read_text())
            depth = np.load(key.with_suffix(".npy"))
            if depth.shape != rgb.shape[:2]:
                raise InputError(f"{shown}: depth {depth.shape} and image {rgb.shape[:2]} differ in size")
            return rgb, st.linearize(rgb, enc), depth, meta["kind"], enc, meta["info"]
        info = {}
        if dp is None:
            depth = predictor(rgb).depth
            kind = "relative"
            info["source"] = f"network {predictor.path.name} ({predictor.variant})"
        else:
            scale = self.depth_scale
            if scale is None:
                scale = _dataset_json(Path(dp).parent).get("depth_scale")
            depth = read_depth(dp, scale=scale)
            kind = self.depth_kind or _depth_kind_of(Path(dp)) or "metric"
            info["source"] = str(dp)
        if depth.shape != rgb.shape[:2]:
            raise InputError(f"{shown}: depth {depth.shape} and image {rgb.shape[:2]} differ in size")
        if points is not None:
            depth, fit = metric_from_sparse(depth, points, name=csv)
            kind = "metric"
            info["sparse_fit"] = fit
        if dp is None and self.depth_kind:
            kind = self.depth_kind
        info["kind"] = kind
        depth, info["as_range"], skewed = as_range(depth, kind, _pinhole(f, rgb.shape[:2], self.intrinsics))
        if skewed:
            info["intrinsics_warning"] = skewed
        return rgb, st.linearize(rgb, enc), depth, kind, enc, info

    def write(self, predictor, frame, *, overwrite: bool) -> list:
        """Restore one frame and write its outputs as one set; returns its warnings."""
        import numpy as np

        from uwprior import seathru as st
        from uwprior.errors import InputError

        shown = frame.data[0]
        rgb, lin, depth, kind, enc, info = self.read(predictor, frame)
        v = depth > 0
        span = st.depth_span(depth, v) if v.mean() >= 0.05 else 0.0
        if span == 0.0 and v.any() and np.ptp(depth[v]) == 0:
            raise InputError(f"{shown}: depth is constant: nothing separates attenuation from scene colour")
        coefficients = unpack_coefficients(self.coefficients) if self.coefficients else None
        res = st.seathru(lin, depth, encoding="linear", depth_kind=kind, attenuation=self.attenuation,
                         offset=self.offset, white_balance_method=self.white_balance, gain_cap=self.gain_cap,
                         denoise=self.denoise, coefficients=coefficients)
        res.stats["encoding"] = enc
        med = float(np.median(depth[v]))
        c = res.coefficients
        meta = {"image": shown, "depth": {**info, "unit": _depth_unit(kind), "median": round(med, 4),
                                          "span_p95_p5_over_median": round(span, 4)},
                "method": "Sea-thru style (Akkaynak & Treibitz 2019) on the revised model; uwprior.seathru",
                "input_encoding": enc, "output": f"{self.fmt}: " + ("float32 linear light" if self.fmt == "tiff32"
                                                                    else "sRGB-encoded"),
                "per_survey": self.coefficients is not None,
                "coefficients": c.to_dict((float(np.percentile(depth[v], 5)), med, float(np.percentile(depth[v], 95)))),
                "checks": {"jerlov": res.stats["jerlov"], "warnings": res.stats["warnings"]},
                "clipping": {**{k2: res.stats[k2] for k2 in ("clipped_low", "gain_capped", "clipped_high",
                                                             "gain_cap", "filled_fraction", "exposure_scale")},
                             "note": CLIPPING_NOTE},
                "denoise": bool(self.denoise),
                "white_balance": self.white_balance}
        self._save(frame, rgb, depth, res, meta, overwrite)
        skewed = [info["intrinsics_warning"]] if "intrinsics_warning" in info else []
        return [f"{Path(shown).name}: {w}" for w in [*skewed, *res.stats["warnings"]]]

    def _save(self, frame, rgb_in, depth, res, meta: dict, overwrite: bool) -> None:
        import numpy as np

        import tifffile

        from uwprior.io import atomic_write_set, image_writer, json_writer
        from uwprior.seathru import encode

        def tiff_writer(arr):
            return lambda tmp: tifffile.imwrite(tmp, arr, photometric="rgb")

        srgb = encode(res.output, "srgb")
        paths = self.outputs(frame)
        if self.fmt == "png":
            img = image_writer(srgb, ".png")
        elif self.fmt == "png16":
            img = image_writer(np.round(srgb * 65535).astype(np.uint16), ".png")
        elif self.fmt == "tiff16":
            img = tiff_writer(np.round(srgb * 65535).astype(np.uint16))
        else:
            img = tiff_writer(res.output.astype(np.float32))
        items = [(paths[0], img), (paths[1], json_writer(meta))]
        if self.figure:
            fig = _figure(rgb_in, depth, res, srgb, metric=meta["depth"]["kind"] == "metric")
            items.append((paths[2], image_writer(fig, ".png")))
        atomic_write_set(items, overwrite=overwrite)  # all of this image's files, or none


# ---------------------------------------------------------------------------------- run
def _survey_fit(job: RestoreJob, predictor, frames: list, show: bool) -> str:
    """The ``--per-survey`` coefficients over every frame (packed), fitted here once. A frame
    that cannot be read is left out with a warning; it fails again (and is listed) in the job.
    A depth that had to be computed (network, ``--sparse``) is kept in ``job.depth_cache`` (on
    disk, not in memory) so that the job does not compute it a second time."""
    from tqdm import tqdm

    from uwprior import seathru as st
    from uwprior.errors import InputError

    lins, depths = [], []
    for frame in tqdm(frames, desc="restore: read", unit="image", disable=not show):
        try:
            _, lin, depth, kind, _, info = job.read(predictor, frame)
        except InputError as exc:
            print(f"uwdepth restore: warning: {batch.one_line(exc, frame.data[0])}; left out of the "
                  "--per-survey fit", file=sys.stderr)
            continue
        job.cache_depth(frame, depth, kind, info)  # computed once: the job reads it back
        lins.append(lin)
        depths.append(depth)
    if not lins:
        raise InputError("--per-survey: no input could be read to fit the coefficients")
    c = st.fit(lins, depths, depth_kind="metric", attenuation=job.attenuation, offset=job.offset)
    return pack_coefficients(c)


def run(args) -> int:
    import dataclasses
    import os
    import shutil
    import tempfile

    from uwprior import seathru as st
    from uwprior.errors import InputError
    from uwprior.io import VIDEO_EXTS, check_writable, parse_intrinsics

    from .outputs import check_out_folder

    found = batch.collect_inputs(args.inputs, recursive=args.recursive, allow_video=True,
                                 exclude=Path(args.out).absolute())
    names = dict(found)
    files = list(names)
    videos = [f for f in files if f.suffix.lower() in VIDEO_EXTS]
    images = [f for f in files if f not in videos]
    if videos and (images or len(videos) > 1):
        raise InputError("give one video on its own (its frames are restored into one video)")
    if videos and args.sparse:
        raise InputError("--sparse is not supported for videos yet")
    gain_cap = st.DEFAULT_GAIN_CAP if args.gain_cap is None else args.gain_cap
    if not gain_cap >= 1:
        raise InputError(f"--gain-cap must be >= 1, got {gain_cap}")
    if args.depth_scale is not None and not args.depth_scale > 0:
        raise InputError(f"--depth-scale must be > 0, got {args.depth_scale}")
    intrinsics = parse_intrinsics(args.intrinsics) if args.intrinsics else None
    pairs = [(f, names[f]) for f in images]
    depth_files = _depth_files(args.depth, pairs) if args.depth and images else {}
    sparse = _sparse_files(args.sparse, pairs)
    if args.per_survey:
        kinds = {args.depth_kind} if args.depth_kind else set()
        kinds |= {_depth_kind_of(p) for p in depth_files.values()}
        if videos and args.depth:  # a folder of per-frame maps: its kind is in the JSON beside it
            kinds.add(_folder_depth_kind(Path(args.depth)))
        if not sparse and (not args.depth or "relative" in kinds):
            raise InputError("--per-survey needs metric depth (--depth in metres, or --sparse): relative "
                             "maps differ in scale from frame to frame"
                             + (f" ({Path(args.depth)}.json says the depth is relative)"
                                if videos and args.depth and not args.depth_kind else ""))
    out = Path(args.out).absolute()
    check_out_folder(out)
    show = not args.no_progress
    if videos:
        video_outputs = [out / f"{videos[0].stem}_restored.mp4", out / f"{videos[0].stem}_restore.json"]
        if args.skip_existing and all(p.exists() for p in video_outputs):
            print(f"uwdepth restore: {videos[0]}: outputs exist, skipped (--skip-existing)", file=sys.stderr)
            return 0
        check_writable(video_outputs, overwrite=args.overwrite or args.skip_existing)
    job = RestoreJob(str(out), network=not args.depth,
                     model=str(Path(args.model).absolute()) if args.model else None,  # the same file on every worker
                     threads=args.threads or (max(1, (os.cpu_count() or 1) // args.workers)
                                              if args.workers > 1 else 0),
                     fmt=args.format, figure=not args.no_figure, encoding=args.encoding,
                     white_balance=args.white_balance, attenuation=args.attenuation, offset=args.offset,
                     gain_cap=gain_cap, denoise=args.denoise, depth_kind=args.depth_kind,
                     depth_scale=args.depth_scale, intrinsics=intrinsics)
    frames = [batch.Frame(str(f.absolute()), names[f],
                          (str(f), str(depth_files[f]) if f in depth_files else None,
                           *sparse.get(f, (None, None))))
              for f in images]
    if args.per_survey and not (args.overwrite or args.skip_existing):
        # refuse existing outputs before the (long) fit, as the job would after it
        check_writable([p for fr in frames for p in job.outputs(fr)], overwrite=False)
    predictor = None
    if job.network:
        from ._runtime import set_torch_threads
        from uwdepth.refine.infer import Predictor

        set_torch_threads(args.threads)
        predictor = Predictor(args.model)
    if videos:
        warned = _run_video(videos[0], out, args, predictor, gain_cap, show, intrinsics)
        print(f"restored {videos[0]} into {Path(args.out) / (videos[0].stem + '_restored.mp4')}"
              + (f" ({warned} warning(s))" if warned else ""))
        return 0
    cache = None
    try:
        if args.per_survey:
            # over every input, the frames already done included: a resumed survey gets the
            # coefficients of the first run
            if any(job.computed_depth(fr) for fr in frames):
                out.mkdir(parents=True, exist_ok=True)
                cache = tempfile.mkdtemp(prefix=".restore_depth_cache_", dir=out)
                job = dataclasses.replace(job, depth_cache=cache)
            job = dataclasses.replace(job, coefficients=_survey_fit(job, predictor, frames, show and len(frames) > 1))
        summary = batch.run_job(job, frames, overwrite=args.overwrite, skip_existing=args.skip_existing,
                                workers=args.workers, scheduler=args.scheduler, fail_fast=args.fail_fast,
                                progress=show, state=predictor)
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
    warned = summary.warnings
    skipped = f"; {summary.skipped} image(s) skipped (outputs exist)" if summary.skipped else ""
    print(f"restored {summary.done} image(s) into {Path(args.out)}" + (f" ({warned} warning(s))" if warned else "")
          + skipped + (f"; {batch.describe(summary, len(frames))}" if summary.failed else ""))
    return 2 if summary.failed else 0
