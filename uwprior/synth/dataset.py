"""Write synthetic renderings as dataset folders, atomically.

Layout (read by :func:`uwprior.io.open_dataset` like any real dataset)::

    OUT/
      dataset.json             what everything means (units, encodings, intrinsics, water)
      rgb/<stem>.png           8-bit RGB, linear light (default) or sRGB-encoded, as stated
      depth/<stem>.tif         float32 z-depth in metres along the optical axis, 0 = no surface
      transmission/<stem>.png  16-bit RGB, value / 65535 = t_c = exp(-beta_c * range), range =
                               distance along the pixel's ray (m); 0 = no surface, or a far
                               pixel whose t_c < 0.5 / 65535 (beta_c * range > ln 131070 ~ 11.8)
                               rounds to 0: the mask of surface pixels is depth > 0, not t > 0
      meta/<stem>.json         per-frame ground truth: water (beta, beta_b, B_inf, type),
                               B_image (= B_inf x exposure gain: the B of this image),
                               effects, intrinsics, pose, seed
      moving/<stem>.png        sequences with a fish: 255 = moving-object pixel
      poses.txt                sequences: one line per frame in stem order,
                               ``tx ty tz qx qy qz qw`` camera-to-world

The folder is built under a temporary name next to ``OUT`` and renamed into place at the end,
so an interrupted run leaves no half-written dataset; an existing ``OUT`` is replaced only with
``overwrite=True``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ..colour import linear_to_srgb
from ..errors import InputError
from ..io import read_rgb, save_image, save_json, save_text, save_tiff
from .camera import pose_line

KINDS = ("procedural", "rgbd", "sequence")
ENCODINGS = ("linear", "srgb")


def sample_seed(seed: int, index: int) -> int:
    """Seed of sample ``index`` of a run seeded ``seed`` (independent of how many are drawn)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def _encode(frame: dict, encoding: str) -> np.ndarray:
    """The frame's image as written: linear ``rgb``, or the sRGB encoding of the image before its
    8-bit rounding (``rgb_unrounded`` when the renderer gives it), so the file is rounded once."""
    if encoding != "srgb":
        return frame["rgb"]
    return linear_to_srgb(frame.get("rgb_unrounded", frame["rgb"]))


def write_frame(root: Path, stem: str, frame: dict, *, encoding: str = "linear",
                transmission: bool = True, moving: bool = False) -> None:
    """Write one rendered frame (a dict from the render functions) under ``root``."""
    save_image(root / "rgb" / f"{stem}.png", _encode(frame, encoding))
    save_tiff(root / "depth" / f"{stem}.tif", np.asarray(frame["depth"], np.float32))
    if transmission:
        t16 = np.round(np.clip(frame["transmission"], 0, 1) * 65535).astype(np.uint16)
        save_image(root / "transmission" / f"{stem}.png", t16)
    if moving:
        save_image(root / "moving" / f"{stem}.png", frame["moving"].astype(np.uint8) * 255)
    save_json(root / "meta" / f"{stem}.json", frame["meta"])


def _describe(kind: str, *, n: int, seed: int, size, encoding: str, water, effects, frames_meta: list,
              transmission: bool, extra: dict) -> dict:
    intr = [m["intrinsics"] for m in frames_meta]
    shared_intr = intr[0] if intr and all(i == intr[0] for i in intr) else None
    waters = [m["water"] for m in frames_meta]
    shared_water = waters[0] if waters and all(w == waters[0] for w in waters) else None
    from .. import __version__

    desc = {
        "name": f"synthetic_{kind}",
        "medium": "synthetic water",
        "kind": kind,
        "generator": f"uwprior.synth (uwdepth {__version__})",
        "seed": int(seed),
        "n_frames": int(n),
        "size_hw": list(size) if size is not None else None,
        "depth_units": "m",
        "depth_kind": "z",
        "depth_format": ("float32 TIFF, metres, z-depth along the optical axis (not range), "
                         "0 = no surface (open water) or unknown"),
        "rgb_encoding": encoding,
        "rgb_format": ("8-bit RGB PNG, linear light (no gamma): value/255 = I of the image formation model"
                       if encoding == "linear" else "8-bit RGB PNG, sRGB-encoded (IEC 61966-2-1) from linear I"),
        "transmission_distance": "range along the pixel's ray (m) = z-depth * |(x, y, 1)|",
        "transmission_format": ("transmission/<stem>.png: 16-bit RGB, value/65535 = t_c = exp(-beta_c * range); "
                                "0 = no surface, and also a valid far pixel whose t_c underflows the 16-bit code "
                                "(t_c < 0.5/65535, i.e. beta_c * range > ln(131070) ~ 11.8): use depth == 0 "
                                "(depth/<stem>.tif) as the no-surface mask, not transmission == 0"
                                if transmission else None),
        "image_formation": "I = J t + B_inf (1 - t) (simplified, ULAD-Depth Eq. 1-2) or I = J exp(-beta_D r) + "
                           "B_inf (1 - exp(-beta_B r)) (revised, Akkaynak & Treibitz 2018); per frame in meta/",
        "intrinsics": shared_intr,
        "intrinsics_note": "pinhole fx, fy, cx, cy in pixels; pixel (row i, col j) centre at (u, v) = (j, i); "
                           "per frame in meta/<stem>.json" + ("" if shared_intr else " (they differ between frames)"),
        "water": shared_water if shared_water else "per frame, meta/<stem>.json",
        "water_request": water if isinstance(water, str) else "custom",
        "effects_request": effects if isinstance(effects, str) else "custom",
        "per_frame": "meta/<stem>.json: water (beta_per_m, beta_b_per_m, B_inf, name), B_image (B of this "
                     "image = B_inf x exposure_gain; I = J t + B_image (1 - t) before vignetting, noise and "
                     "rounding; the revised model's backscatter uses exp(-beta_b r)), effects, intrinsics, "
                     "pose_cam_to_world (4x4, world z up, camera x right y down z forward), seed",
        "licence": "generated by uwdepth (MIT); textures procedural unless a crop source is named",
    }
    desc.update(extra)
    return desc


def _is_sequences_folder(out: Path) -> bool:
    """Whether ``out`` is a multi-sequence output of :func:`write_dataset` (``sequences.json``)."""
    import json

    try:
        return json.loads((out / "sequences.json").read_text()).get("kind") == "sequences"
    except (OSError, ValueError, AttributeError):
        return False


def _written_by_simulate(meta: Path) -> bool:
    """Whether the ``dataset.json`` at ``meta`` is one :func:`write_dataset` wrote (its
    ``generator`` names ``uwprior.synth``)."""
    import json

    try:
        return str(json.loads(meta.read_text()).get("generator", "")).startswith("uwprior.synth")
    except (OSError, ValueError, AttributeError):
        return False


def check_replaceable(out: Path, sources=()) -> None:
    """Raise :class:`InputError` unless ``--overwrite`` may replace the existing ``out``: a dataset
    folder this module wrote (its ``dataset.json`` names the ``uwprior.synth`` generator; a real
    dataset's never is), a multi-sequence output (``sequences.json``) or an empty
    folder, and neither the working directory, nor one of ``sources`` (the folders the run reads:
    ``rgbd_dir``, ``crops_dir``), nor a folder holding one of them. Replacing removes the old
    folder whole, so any other folder (a user's own files, the in-air source) is refused rather
    than deleted."""
    if not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    here = Path.cwd().resolve()
    if out.resolve() == here or out.resolve() in here.parents:
        raise InputError(f"{out}: is the working folder or holds it; write the dataset to a new folder")
    for src in (Path(p) for p in sources if p is not None):
        if out.resolve() == src.resolve() or out.resolve() in src.resolve().parents:
            raise InputError(f"{out}: is the source folder {src} or holds it; --overwrite would delete the "
                             "input: write the dataset to a new folder")
    if (out / "dataset.json").is_file():
        if not _written_by_simulate(out / "dataset.json"):
            raise InputError(f"{out}: a dataset folder that uwdepth simulate did not write (its dataset.json names "
                             "no uwprior.synth generator: real data?); --overwrite only replaces a rendering "
                             "written before: choose another --out")
    elif not _is_sequences_folder(out) and any(out.iterdir()):
        raise InputError(f"{out}: exists and is not a dataset folder (no dataset.json); --overwrite only "
                         "replaces a dataset written before, never other files: choose another --out")


def _commit(tmp: Path, out: Path, overwrite: bool) -> None:
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; a dataset folder is not
    if out.exists():
        if not overwrite:
            raise InputError(f"{out}: exists (pass --overwrite to replace it)")
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.replace(out, old / out.name)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def write_dataset(out_dir, kind: str = "procedural", n: int = 10, seed: int = 0,
                  size: tuple[int, int] | None = (240, 320), water="random", *, effects="random",
                  rgbd_dir=None, crops_dir=None, scene_kind: str | None = None, mode: str | None = None,
                  encoding: str = "linear", transmission: bool = True, fish: bool = False,
                  speed_m: float = 0.15, views_per_scene: int = 1, sequences: int = 1,
                  overwrite: bool = False, progress: bool = False) -> Path:
    """Render ``n`` frames and write them as a dataset folder.

    Parameters
    ----------
    out_dir : path
        The dataset folder to create (refused if it exists, unless ``overwrite``).
    kind : {"procedural", "rgbd", "sequence"}
        Independent procedural seabed views; in-air RGB-D frames from ``rgbd_dir`` rendered in
        water (centre crop on the first pass; if ``n`` exceeds the folder, further passes take
        random, mirrored crops; ``size=None`` keeps their size); or camera
        sequences of ``n`` frames with ``poses.txt``.
    seed : int
        Everything is reproducible from it (>= 0); sample i of a run has seed
        ``sample_seed(seed, i)``.
    size : (H, W)
    water : "random", a Jerlov type name, or dict(beta=..., B_inf=...)
    effects : "random", "none", "default", dict or Effects
    rgbd_dir : path
        In-air dataset folder for ``kind="rgbd"``.
    crops_dir : path, optional
        Dataset folder (or any folder with an ``rgb/`` subfolder or images) whose frames texture
        procedural scenes (the "crop" material).
    scene_kind, mode : procedural scene kind and view mode (None = random)
    encoding : {"linear", "srgb"}
        How the 8-bit RGB is encoded (stated in dataset.json).
    transmission : bool
        Also write ``transmission/``.
    fish : bool
        Sequences: add a moving fish and write ``moving/`` masks.
    speed_m : float
        Sequences: metres between frames.
    views_per_scene : int
        Procedural: render this many views of each scene (faster, less varied; 1 = a new scene
        per frame). Frames ``k * views_per_scene + j`` share scene ``k`` (seeded
        ``sample_seed(seed, k)``).
    sequences : int
        Sequences: with more than 1, ``out_dir`` holds ``seq_0000/``, ``seq_0001/``, ... each a
        dataset folder of ``n`` frames (sequence k seeded ``sample_seed(seed, k)``), plus
        ``sequences.json``; the self-supervised trainer reads such a folder as one sequence per
        subfolder.
    progress : bool
        Show a tqdm progress bar.

    Returns
    -------
    Path of the written folder.
    """
    from ..water import sample_water
    from .render import get_effects
    from .rgbd import RGBDSource

    if kind not in KINDS:
        raise InputError(f"kind must be one of {KINDS}, got {kind!r}")
    if encoding not in ENCODINGS:
        raise InputError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")
    if int(n) < 1:
        raise InputError(f"need at least 1 frame, got n={n}")
    if int(seed) < 0:  # numpy's SeedSequence takes non-negative integers only
        raise InputError(f"seed must be >= 0, got {seed}")
    if int(views_per_scene) < 1 or int(sequences) < 1:
        raise InputError(f"views_per_scene and sequences must be >= 1, got {views_per_scene}, {sequences}")
    if sequences > 1 and kind != "sequence":
        raise InputError("sequences > 1 is only for kind='sequence'")
    if size is not None and (len(size) != 2 or min(size) < 8):
        raise InputError(f"size must be (H, W) with both >= 8, got {size}")
    if size is None and kind != "rgbd":
        raise InputError("size=None (keep the frame size) is only for kind='rgbd'")
    sample_water(np.random.default_rng(0), water)  # refuse a bad water or effects before any work
    get_effects(effects, np.random.default_rng(0))
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise InputError(f"{out}: exists (pass --overwrite to replace it)")
    if out.exists():
        check_replaceable(out, sources=(rgbd_dir, crops_dir))
    if kind == "rgbd" and rgbd_dir is None:
        raise InputError("kind='rgbd' needs rgbd_dir (an in-air dataset folder)")
    src = RGBDSource(rgbd_dir) if kind == "rgbd" else None
    crops = load_crops(crops_dir) if crops_dir is not None else None
    opts = dict(size=size, water=water, effects=effects, scene_kind=scene_kind, mode=mode, encoding=encoding,
                transmission=transmission, fish=fish, speed_m=speed_m, views_per_scene=int(views_per_scene),
                crops=crops, src=src)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as exc:  # name the user's folder, not the temporary one
        raise InputError(f"{out}: cannot write ({exc.strerror or type(exc).__name__})") from None
    try:
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=int(n) * int(sequences), desc=f"simulate {kind}", unit="frame")
        if int(sequences) == 1:
            _write_folder(tmp, kind, int(n), seed, bar=bar, **opts)
        else:
            names = []
            for k in range(int(sequences)):
                names.append(f"seq_{k:04d}")
                _write_folder(tmp / names[-1], kind, int(n), sample_seed(seed, k), bar=bar, **opts)
            save_json(tmp / "sequences.json", {"kind": "sequences", "seed": int(seed), "sequences": names,
                                               "frames_per_sequence": int(n),
                                               "note": "each subfolder is a dataset folder with poses.txt"})
        if bar is not None:
            bar.close()
        _commit(tmp, out, overwrite)
    except BaseException:
        if bar is not None:  # ends its line first: the error is then a line of its own
            bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_folder(root: Path, kind: str, n: int, seed: int, *, size, water, effects, scene_kind, mode,
                  encoding, transmission, fish, speed_m, views_per_scene, crops, src, bar) -> None:
    """Render and write one dataset folder's content into ``root`` (created)."""
    from .procedural import frame_meta, render_procedural, render_procedural_views
    from .rgbd import render_rgbd
    from .sequence import render_sequence

    root.mkdir(parents=True, exist_ok=True)
    metas, poses, extra = [], [], {}
    if kind == "sequence":
        frames = render_sequence(seed, n, size, water=water, effects=effects, kind=scene_kind,
                                 mode=mode or "forward", speed_m=speed_m, fish=fish, crops=crops)
    for i in range(n):
        stem = f"{i:06d}"
        if kind == "procedural" and views_per_scene == 1:
            fr = render_procedural(sample_seed(seed, i), size, water=water, effects=effects,
                                   kind=scene_kind, mode=mode, crops=crops)
        elif kind == "procedural":
            if i % views_per_scene == 0:
                group = render_procedural_views(sample_seed(seed, i // views_per_scene), views_per_scene,
                                                size, water=water, effects=effects, kind=scene_kind,
                                                mode=mode, crops=crops)
            fr = next(group)
        elif kind == "sequence":
            fr = next(frames)
        else:
            rng = np.random.default_rng(sample_seed(seed, i))
            s, cam, assumed = src.load(i)
            crop = "centre" if i < len(src) else "random"  # later passes over the folder: new crops
            fr = render_rgbd(s.rgb, s.depth, rng, camera=cam, size=size, water=water, effects=effects, crop=crop)
            fr["meta"] = frame_meta(seed=sample_seed(seed, i), kind="rgbd", camera=fr["camera"], pose=None,
                                    water=fr["water"], effects=fr["effects"],
                                    source=str(src.dataset.rgb_paths[s.stem]), source_stem=s.stem,
                                    intrinsics_assumed=assumed, depth_scale_a=fr["depth_scale_a"],
                                    depth_offset_b_m=fr["depth_offset_b_m"],
                                    depth_mapping="depth = a * in-air depth + b", crop=crop,
                                    B_image=fr["B"], exposure_gain=fr["exposure_gain"])
        write_frame(root, stem, fr, encoding=encoding, transmission=transmission,
                    moving=kind == "sequence" and fish)
        metas.append(fr["meta"])
        if kind == "sequence":
            poses.append(pose_line(fr["pose"]))
        if bar is not None:
            bar.update()
    if kind == "sequence":
        save_text(root / "poses.txt", "\n".join(poses) + "\n")
        extra["poses"] = ("poses.txt: one line per frame in stem order: tx ty tz qx qy qz qw, camera-to-world "
                          "(world z up; camera x right, y down, z forward)")
        extra["moving"] = "moving/<stem>.png: 255 = pixel of a moving object (fish)" if fish else None
        extra["scene_kind"] = metas[0].get("scene_kind")
    if kind == "procedural":
        extra["views_per_scene"] = int(views_per_scene)
    if kind == "rgbd":
        extra["source"] = str(src.root)
        extra["source_licence"] = src.dataset.meta.get("licence")
    save_json(root / "dataset.json", _describe(kind, n=n, seed=seed, size=size, encoding=encoding,
                                              water=water, effects=effects, frames_meta=metas,
                                              transmission=transmission, extra=extra))


def load_crops(folder, *, limit: int = 64) -> list:
    """In-air sRGB images (float32 HxWx3) for texture crops: ``folder/rgb/*`` or ``folder/*``."""
    from ..io import list_images

    folder = Path(folder)
    sub = folder / "rgb"
    paths = list_images([sub if sub.is_dir() else folder])[:limit]
    return [read_rgb(p, gray="replicate") for p in paths]


def read_frame_meta(root, stem: str) -> dict:
    """The per-frame ground truth ``meta/<stem>.json`` of a synthetic dataset folder."""
    import json

    p = Path(root) / "meta" / f"{stem}.json"
    if not p.is_file():
        raise InputError(f"{p}: no per-frame metadata (not a synthetic dataset folder?)")
    return json.loads(p.read_text())
