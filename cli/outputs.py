"""The files ``uwdepth predict`` writes, listed once: this list drives the overwrite check,
``--skip-existing`` and the writer.

Per image ``<stem>`` (written as a set: all files of an image appear together, or none does):

``<stem>_depth.npy``
    float32 HxW at the input's resolution. **Relative depth** (larger = farther, in [1e-4, 1],
    per-image scale) by default; **metric depth in metres** with ``--sparse``.
``<stem>_depth.png``
    Colourised, near = yellow, far = dark blue, with a colour bar. Fixed range, never per image:
    :data:`RELATIVE_RANGE` for relative depth, ``--vmin/--vmax`` metres (default
    :data:`METRIC_RANGE`) for metric depth.
``<stem>_depth_mm.png``
    Metric only: 16-bit PNG, millimetres, 0 = invalid.
``<stem>.ply``
    With ``--intrinsics``: a coloured point cloud, X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z
    (depth along the optical axis; metres when metric, relative units otherwise).
``<stem>_depth.json``
    What the numbers mean: kind, unit, colour range, model, sparse fit.

A video ``<stem>`` gives ``<stem>_depth.mp4`` (colourised frames, the same fixed range in every
frame, so no flicker; padded to even sizes by repeating the last row / column),
``<stem>_depth.json``, ``<stem>_consistency.png`` and, with ``--frames``,
``<stem>_depth/<index>.npy`` (``000000.npy`` on, in input order). Its relative depth is >= 1e-4
in the first frame's scale, so later frames can exceed 1 (the JSON's ``depth_range``). For a
``--sequence`` folder (frames in natural order: ``frame_2`` before ``frame_10``) the JSON's
``frame_names[index]`` is the input file of frame ``index``. An interrupted video is kept as
``<stem>_depth.partial.mp4`` (and ``<stem>_depth.partial/``), never under the final name; a later
complete run removes them.

To add an output format, add one :class:`OutputSpec` to :data:`IMAGE_OUTPUTS`.
"""

from __future__ import annotations

import os
import shutil
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from uwprior.errors import InputError

#: deepest metric depth a ``_depth_mm.png`` holds (uint16 millimetres)
MM_PNG_MAX_M = 65.535
#: colour range of relative-depth PNGs and videos. The shipped model's output spans about this:
#: its 1st-99th percentiles over the 13 images in data_samples/ are 0.06-0.83 (issue 14: the
#: earlier fixed [0, 1] left every frame green/teal); for the fused model of issue 11, 0.04-0.84
#: over data_samples/underwater and flsea_dev; for the one with coordinate inputs shipped since,
#: 0.04-0.91 (medians 0.18-0.73) over the same 19 images. Values outside are clipped to the end colours.
RELATIVE_RANGE = (0.05, 0.9)
#: default colour range of metric-depth PNGs in metres (covers typical robot ranges in water)
METRIC_RANGE = (0.0, 10.0)


@dataclass(frozen=True)
class Wanted:
    """Which optional outputs a run writes for one input."""

    metric: bool = False
    ply: bool = False


@dataclass
class Rendered:
    """Everything the writers need for one image; the depth is used as is (already at the
    input's resolution), never resampled again here."""

    rgb: np.ndarray
    depth: np.ndarray
    kind: str
    info: dict
    vmin: float
    vmax: float
    intrinsics: tuple | None = None
    ply_stride: int = 1


@dataclass(frozen=True)
class OutputSpec:
    """One file per image: ``<stem><suffix>``, written when ``applies(wanted)``."""

    suffix: str
    applies: Callable[[Wanted], bool]
    writer: Callable[[Rendered], Callable[[str], None]]


def _colour_png(r: Rendered):
    from uwprior.io import image_writer
    from uwprior.viz import depth_png

    label = "depth m" if r.kind == "metric" else "relative\ndepth"
    return image_writer(depth_png(r.depth, vmin=r.vmin, vmax=r.vmax, label=label), ".png")


def _ply(r: Rendered):
    from uwdepth.refine.infer import ply_writer, point_cloud

    return ply_writer(*point_cloud(r.depth, r.rgb, r.intrinsics, stride=r.ply_stride), kind=r.kind)


def depth_meta(kind: str, vmin: float, vmax: float, info: dict, *, video: bool = False,
               frames_npy: bool = False) -> dict:
    """The ``_depth.json`` record: what the numbers in the other files mean (``video``: of a
    depth video, one relative scale for all its frames; ``frames_npy``: with a frame folder)."""
    metric = kind == "metric"
    rel = ("relative (larger = farther, >= 1e-4, one scale for the whole video, the first frame's: "
           "later frames can exceed 1, see depth_range)" if video else
           "relative (larger = farther, [1e-4, 1], per-image scale)")
    meta = {"kind": kind, "unit": "m" if metric else rel}
    # dense by construction: the network's bins lie in [1e-4, 1] (the video chain floors at 1e-4)
    # and every --sparse completion is > 0 and finite (uwprior.completion.complete refuses otherwise)
    values = ("metres, > 0" if metric else ">= 1e-4, relative" if video else "in [1e-4, 1], relative")
    dense = f"; dense: every pixel finite and > 0 ({values}), no invalid marker"
    if not video:
        meta["npy"] = "float32 HxW depth along the optical axis (not disparity)" + dense
    elif frames_npy:
        meta["npy"] = ("<stem>_depth/<frame>.npy: float32 HxW depth along the optical axis (not disparity)"
                       + dense)
    if video:
        meta["mp4"] = ("<stem>_depth.mp4: colour-mapped 8-bit RGB frames (mp4v, lossy) with a colour bar, "
                       "for viewing only: near = yellow, far = dark blue over the fixed png_range (relative "
                       "depth, the same in every frame), padded to even sizes; the depth values are only in "
                       + ("the .npy frames (see npy)" if frames_npy else "the .npy frames that --frames writes "
                          "(<stem>_depth/<frame>.npy; not written by this run)"))
    return {**meta, "png_range": [vmin, vmax], **info}


def _json(r: Rendered):
    from uwprior.io import json_writer

    meta = depth_meta(r.kind, r.vmin, r.vmax, r.info)
    if r.kind == "metric":
        over = int(np.count_nonzero(np.asarray(r.depth) > MM_PNG_MAX_M))
        meta["mm_png"] = (f"uint16 depth in millimetres, 0 = invalid, saturates at {MM_PNG_MAX_M:g} m"
                          + (f" ({over} pixels beyond it hold 65535)" if over else ""))
    if r.intrinsics is not None:
        fx, fy, cx, cy = r.intrinsics
        unit = "metres" if r.kind == "metric" else "relative depth units (those of the npy; not metres)"
        meta["ply"] = {"points": f"{unit} in the camera frame: x right, y down, z forward (the depth)",
                       "intrinsics_px": {"fx": fx, "fy": fy, "cx": cx, "cy": cy},
                       "stride_px": int(r.ply_stride)}
    return json_writer(meta)


def _npy(r: Rendered):
    from uwprior.io import npy_writer

    return npy_writer(r.depth.astype(np.float32))


def _mm_png(r: Rendered):
    from uwprior.io import depth_png16_writer

    return depth_png16_writer(r.depth)


IMAGE_OUTPUTS: tuple[OutputSpec, ...] = (
    OutputSpec("_depth.npy", lambda w: True, _npy),
    OutputSpec("_depth.png", lambda w: True, _colour_png),
    OutputSpec("_depth_mm.png", lambda w: w.metric, _mm_png),
    OutputSpec(".ply", lambda w: w.ply, _ply),
    OutputSpec("_depth.json", lambda w: True, _json),
)


def colour_range(kind: str, vmin: float | None, vmax: float | None) -> tuple[float, float]:
    """The fixed colour range of a run: ``--vmin/--vmax`` where given, else the kind's default."""
    lo, hi = METRIC_RANGE if kind == "metric" else RELATIVE_RANGE
    return (lo if vmin is None else float(vmin)), (hi if vmax is None else float(vmax))


def written_kind(out: Path, stem: str) -> str | None:
    """The ``kind`` (metric / relative) the image's ``_depth.json`` records, or None."""
    import json

    try:
        return json.loads((out / f"{stem}_depth.json").read_text()).get("kind")
    except (OSError, ValueError, AttributeError):
        return None


def image_paths(out: Path, stem: str, wanted: Wanted) -> list[Path]:
    """The files written for one image (for the overwrite check before any work)."""
    return [out / f"{stem}{s.suffix}" for s in IMAGE_OUTPUTS if s.applies(wanted)]


def write_image(out: Path, stem: str, rendered: Rendered, *, overwrite: bool = False) -> list[Path]:
    """Write every output of one image as a set (see the module docstring); returns the paths.
    With ``overwrite`` the image's whole set is replaced: outputs this run does not write that an
    earlier run with other options left (a metric ``_depth_mm.png`` beside new relative depth, a
    ``.ply``) are removed, so no file contradicts the new ``_depth.json``."""
    from uwprior.io import atomic_write_set

    wanted = Wanted(metric=rendered.kind == "metric", ply=rendered.intrinsics is not None)
    items = [(out / f"{stem}{s.suffix}", s.writer(rendered)) for s in IMAGE_OUTPUTS if s.applies(wanted)]
    written = atomic_write_set(items, overwrite=overwrite)
    if overwrite:
        for s in IMAGE_OUTPUTS:
            stale = out / f"{stem}{s.suffix}"
            if not s.applies(wanted) and stale.is_file():
                stale.unlink()
    return written


# ------------------------------------------------------------------ overwrite / skip planning
def check_out_folder(out: Path) -> None:
    """``--out`` must be a folder (or not exist yet) that this user can write into (or create),
    checked before any work, not at the first write."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder (--out names the output folder)")
    base = out
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise InputError(f"{out}: cannot be created, {base} is a file (--out names the output folder)")
    if not os.access(base, os.W_OK | os.X_OK):
        where = "" if base == out else f" (cannot create it in {base})"
        raise InputError(f"{out}: not writable{where}")


@dataclass
class Plan:
    """Which inputs to process: ``todo`` maps each input to the overwrite flag its set is written
    with; ``skipped`` have every output already; ``redone`` had only part of their outputs (an
    interrupted run) and are written again."""

    todo: dict
    skipped: list
    redone: list


def plan_outputs(outputs: dict, *, overwrite: bool, skip_existing: bool) -> Plan:
    """Decide, before any work, what to do with outputs that exist already.

    ``outputs`` maps an input to the list of paths it writes. Without ``overwrite`` or
    ``skip_existing`` any existing output is refused. With ``skip_existing`` an input whose
    outputs all exist is skipped, and one with only some of them (left by a run interrupted
    before this set writer existed, or by a crash) is redone, replacing those files.
    """
    if overwrite and skip_existing:
        raise InputError("--overwrite and --skip-existing exclude each other")
    todo, skipped, redone = {}, [], []
    for key, paths in outputs.items():
        exist = [p for p in paths if Path(p).exists()]
        if not exist or overwrite:
            todo[key] = overwrite
        elif skip_existing and len(exist) == len(paths):
            skipped.append(key)
        elif skip_existing:
            todo[key] = True
            redone.append(key)
        else:
            raise InputError(f"{exist[0]}: exists (pass --overwrite to replace it, or --skip-existing "
                             "to keep finished outputs and do the rest)")
    return Plan(todo, skipped, redone)


class FolderProgress:
    """A progress bar over a folder's images that is closed before an error is reported (so the
    error starts its own line) and that, on Ctrl-C, says how far the run got and how to finish it.

    Use as ``with FolderProgress("predict", n, disable=...) as progress: ... progress.update()``.
    """

    def __init__(self, command: str, total: int, *, disable: bool = False):
        from tqdm import tqdm

        self.command, self.total, self.done = command, total, 0
        self.bar = tqdm(total=total, desc=command, unit="image", disable=disable)

    def __enter__(self):
        return self

    def update(self) -> None:
        self.done += 1
        self.bar.update()

    def warn(self, message: str) -> None:
        """A warning line that does not break the bar."""
        self.bar.write(f"uwdepth {self.command}: warning: {message}", file=sys.stderr)

    def __exit__(self, kind, exc, tb) -> bool:
        self.bar.close()
        if kind is not None and issubclass(kind, KeyboardInterrupt):
            print(f"uwdepth {self.command}: interrupted after {self.done} of {self.total} image(s); "
                  "every image is written completely or not at all; rerun with --skip-existing to "
                  "finish", file=sys.stderr)
        return False


def _remove_if_empty(folders: list[Path]) -> None:
    for d in folders:
        try:
            d.rmdir()  # only succeeds when empty
        except OSError:
            break


def make_folder(out: Path) -> list[Path]:
    """Create ``out`` (and parents); returns the folders created, innermost first, so that a
    failed run can remove them again (:func:`_remove_if_empty`)."""
    made = []
    p = out
    while not p.exists():
        made.append(p)
        p = p.parent
    out.mkdir(parents=True, exist_ok=True)
    return made


# ------------------------------------------------------------------------------------ video
#: a decoded video frame whose R, G, B differ by less than this many codes at 99 % of its pixels
#: is gray (decoders' YUV -> BGR rounding leaves a gray mp4v clip 3 codes apart everywhere, where
#: :data:`uwprior.io.COLOURLESS_SPREAD`, for images, allows 2); colour footage is ~90 apart
VIDEO_COLOURLESS_CODES = 6


def video_paths(out: Path, stem: str, *, frames_npy: bool) -> list[Path]:
    """The outputs of one video (the frame folder only with ``--frames``)."""
    return ([out / f"{stem}_depth.mp4", out / f"{stem}_depth.json", out / f"{stem}_consistency.png"]
            + ([out / f"{stem}_depth"] if frames_npy else []))


def video_stem(path: Path) -> str:
    """Output name of a video file (its stem) or of a ``--sequence`` folder (its name)."""
    return path.name if path.is_dir() else path.stem


#: names of ``predict``'s own image outputs, left out of a ``--sequence`` folder that is also ``--out``
_OWN_OUTPUTS = ("_depth.png", "_depth_mm.png", "_consistency.png")


class FolderFrames:
    """A folder of frames read like ``cv2.VideoCapture`` (``predict --sequence DIR``): the images of
    ``DIR/rgb/`` if there is one (a dataset folder), else of ``DIR``, in natural name order
    (``frame_2`` before ``frame_10``; dot-files left out: :func:`uwprior.io.list_images`);
    ``read()`` gives (ok, BGR uint8 frame) as OpenCV does. Frames of another size than the first
    are refused, gray frames unless ``gray="replicate"`` (``--gray``, as for single images). When
    the folder is ``exclude`` (the ``--out`` folder), ``predict``'s own outputs in it
    (``*_depth.png``, ``*_depth_mm.png``, ``*_consistency.png``) are not frames."""

    def __init__(self, folder: Path, *, gray: str = "error", exclude: Path | None = None):
        from uwprior.io import list_images

        folder = Path(folder)
        src = folder / "rgb" if (folder / "rgb").is_dir() else folder
        paths = list_images([src])
        if exclude is not None and src.resolve() == Path(exclude).resolve():
            paths = [p for p in paths if not p.name.endswith(_OWN_OUTPUTS)]
        self.paths = paths
        self._i, self._shape, self._gray = 0, None, gray

    def isOpened(self) -> bool:  # noqa: N802 (the cv2.VideoCapture name)
        return bool(self.paths)

    def get(self, prop) -> float:
        import cv2

        from uwprior.io import DEFAULT_FPS

        if prop == cv2.CAP_PROP_FRAME_COUNT:
            return float(len(self.paths))
        return DEFAULT_FPS if prop == cv2.CAP_PROP_FPS else 0.0

    def read(self):
        from uwprior.io import read_rgb

        if self._i >= len(self.paths):
            return False, None
        p = self.paths[self._i]
        rgb = read_rgb(p, gray=self._gray)
        if self._shape is None:
            self._shape = rgb.shape
        elif rgb.shape != self._shape:
            raise InputError(f"{p}: frame size {rgb.shape[1]}x{rgb.shape[0]} differs from the first frame's "
                             f"{self._shape[1]}x{self._shape[0]} (a sequence is one video)")
        self._i += 1
        return True, np.ascontiguousarray((np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1])

    def release(self) -> None:
        self._i = len(self.paths)


#: ``predict`` for videos: ``camera`` moves flow-warped depth by the camera motion found from
#: the flow (:func:`uwprior.temporal.warp_depth`), ``flow`` warps it by the flow alone
TEMPORAL_MOTIONS = ("camera", "flow")
#: horizontal field of view assumed for a video's camera when neither ``--intrinsics`` nor the
#: sequence's ``dataset.json`` gives one (the same default as ``uwdepth adapt``)
DEFAULT_VIDEO_FOV_DEG = 60.0


def video_camera(path: Path, height: int, width: int, intrinsics=None) -> tuple:
    """The camera K (3x3, pixels of the frames) for a video's motion, and where it came from:
    ``intrinsics`` (fx, fy, cx, cy: ``--intrinsics``), else ``dataset.json``'s ``intrinsics`` of a
    ``--sequence`` dataset folder (scaled to the frame size when its width/height differ), else a
    :data:`DEFAULT_VIDEO_FOV_DEG` horizontal field of view centred on the frame."""
    import json

    from uwprior.io import pinhole_from_meta
    from uwprior.temporal import default_camera

    if intrinsics is not None:
        fx, fy, cx, cy = intrinsics
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), "--intrinsics"
    path = Path(path)
    metas = ([] if not path.is_dir() else [path / "dataset.json"] if (path / "rgb").is_dir()
             else [path.parent / "dataset.json"] if path.name == "rgb" else [])
    for meta in metas:
        if meta.is_file():
            try:
                doc = json.loads(meta.read_text())  # a broken file: the default
            except (OSError, ValueError):
                continue
            k = pinhole_from_meta(doc.get("intrinsics") if isinstance(doc, dict) else None, (height, width))
            if k is not None:
                fx, fy, cx, cy = k
                return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), str(meta.name)
    return default_camera(height, width, DEFAULT_VIDEO_FOV_DEG), f"default ({DEFAULT_VIDEO_FOV_DEG:g} deg horizontal)"


#: a video frame whose values span at most this many codes is constant (black, white, a lens cap)
CONSTANT_CODES = 2


def _leftovers(out: Path, stem: str) -> list[Path]:
    """The hidden temporaries of video ``stem`` that a killed run (SIGKILL, the OOM killer, a
    power loss) left in ``out``: the frames so far, the figure, the set writer's temporaries."""
    import glob

    s, rnd = glob.escape(stem), "?" * 8  # tempfile.mkstemp's random part
    pats = (f".{s}_depth.tmp.mp4", f".{s}_depth.tmp", f".{s}_consistency.tmp.png",
            f"..{s}_consistency.tmp.{rnd}.tmp.png", f".{s}_depth.{rnd}.tmp.mp4",
            f".{s}_depth.{rnd}.tmp.json", f".{s}_consistency.{rnd}.tmp.png")
    return [Path(q) for pat in pats for q in glob.glob(os.path.join(glob.escape(str(out)), pat))]


def _even(vis: np.ndarray) -> np.ndarray:
    """``vis`` padded to an even height and width by repeating its last row / column: mp4v (4:2:0
    chroma) takes even sizes only, and OpenCV's writer would drop the odd row or column."""
    import cv2

    h, w = vis.shape[:2]
    return cv2.copyMakeBorder(vis, 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE) if h % 2 or w % 2 else vis


def _gray_frame(frame: np.ndarray) -> bool:
    """Whether a decoded BGR uint8 frame is gray (:data:`VIDEO_COLOURLESS_CODES`; every 4th pixel)."""
    from uwprior.io import colourless

    return colourless(frame[::4, ::4], spread=VIDEO_COLOURLESS_CODES)


def _frame_list(idx: list) -> str:
    return ", ".join(map(str, idx[:10])) + (f", ... ({len(idx)} in all)" if len(idx) > 10 else "")


@contextmanager
def _sigint_deferred():
    """A Ctrl-C meanwhile is held back and raised (KeyboardInterrupt) on leaving, for short steps
    that must not be cut in two. Python's handler is swapped (it always runs in the main thread):
    blocking SIGINT in this thread, as :func:`uwdepth.cli.batch._sigint_held` does for worker
    processes, does not hold it here, as the kernel then hands it to another thread (torch's,
    tqdm's) and Python raises it in the main thread all the same."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    old = signal.signal(signal.SIGINT, lambda *_: got.append(True))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got and old is not signal.SIG_IGN:
        raise KeyboardInterrupt


def write_video(path: Path, out: Path, predictor, *, vmin: float | None = None,
                vmax: float | None = None, frames_npy: bool = False, overwrite: bool = False,
                progress: bool = True, temporal_smooth: float = 0.0, temporal_window: int = 2,
                gray: str = "error", motion: str = "camera", intrinsics=None, fps: float | None = None) -> dict:
    """Depth video of a video file (or of a folder of frames, :class:`FolderFrames`, whose gray
    frames follow ``gray``).

    The depth is temporally consistent (:class:`uwprior.temporal.VideoDepth`): every frame in the
    first frame's relative scale, chained through optical flow, with ``temporal_smooth`` > 0
    an EMA of the flow-warped previous depth, and with ``temporal_window`` = R > 0 the
    flow-guided mean over frames k-R..k+R (:class:`uwprior.temporal.TemporalWindow`; each frame is
    written R frames late); ``<stem>_consistency.png`` shows the per-frame median depth and the
    flicker of the network's per-frame depth and of the written depth. With ``motion="camera"``
    every flow-warped depth is also moved by the camera's motion between the two frames (PnP on
    the flow and the depth, :func:`uwprior.temporal.warp_depth`; camera from :func:`video_camera`).

    ``<stem>_depth.json`` also records the range the written depth spans (``depth_range``: the
    chain floors at 1e-4 but later frames may exceed 1), the fps (an implausible one replaced,
    :func:`uwprior.io.video_timing`, with ``fps_note``), ``constant_frames`` (black or saturated
    frames, whose depth says nothing of the scene; warned about once), a gray video (R = G = B,
    ``input``; warned about once) and, for a folder, ``frame_names``: the input file of each frame
    (``<stem>_depth/<index>.npy`` is ``frame_names[index]``).

    ``fps`` (``--fps``) is the written video's frame rate; without it a video's own (an implausible one
    replaced by :data:`uwprior.io.DEFAULT_FPS`), and for a folder of frames, which has none,
    :data:`uwprior.io.DEFAULT_FPS`; both with ``fps_note`` in the JSON and a warning on stderr.

    Frames go to temporary files (a killed run's leftovers of this stem are removed first). At
    the end of the input (also an early end: a truncated or partly undecodable file) they are renamed
    to ``<stem>_depth.mp4`` together with ``<stem>_depth.json`` and the figure (rendered before,
    the renames with Ctrl-C held). On Ctrl-C (a second one included) or an error the frames
    written so far are kept as ``<stem>_depth.partial.mp4`` (a line on stderr says so), never under
    the final name, so a rerun is not blocked by a truncated file. With ``overwrite`` an earlier
    ``<stem>_depth/`` that this run does not write (no ``frames_npy``) is removed.
    """
    import cv2
    from tqdm import tqdm

    from uwprior.io import (as_float_rgb, atomic_write_set, check_min_size, colourless_note, is_constant,
                            json_writer, npy_writer, video_timing)
    from uwprior.temporal import TemporalWindow, VideoDepth, consistency_figure
    from uwprior.viz import depth_png

    cap = FolderFrames(path, gray=gray, exclude=out) if path.is_dir() else cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: no frames in the folder" if path.is_dir() else
                         f"{path}: cannot open video (corrupt, not a video, or unsupported codec)")
    ok, frame = cap.read()
    if not ok or frame is None:
        cap.release()
        raise InputError(f"{path}: video has no readable frames")
    try:  # every frame of a video or sequence has the first one's size
        check_min_size(frame, name=str(path))
    except InputError:
        cap.release()
        raise
    chosen_fps = fps
    fps, expected, fps_note = video_timing(cap)
    if chosen_fps is not None:  # --fps: the user's rate, whatever the input reports
        fps, fps_note = float(chosen_fps), None
    elif path.is_dir():
        fps_note = (f"a folder of frames has no frame rate: the output is written at {fps:g} frames per "
                    "second (--fps F to choose)")
    stem = video_stem(path)
    if motion not in TEMPORAL_MOTIONS:
        raise InputError(f"--temporal-motion {motion!r}: choose from {', '.join(TEMPORAL_MOTIONS)}")
    K, k_source = video_camera(path, frame.shape[0], frame.shape[1], intrinsics)
    cam = K if motion == "camera" else None
    temporal = VideoDepth(smooth=temporal_smooth, K=cam)
    window = TemporalWindow(temporal_window, K=cam) if temporal_window > 0 else None
    final, meta_path = out / f"{stem}_depth.mp4", out / f"{stem}_depth.json"
    figure, frame_dir = out / f"{stem}_consistency.png", out / f"{stem}_depth"
    made = make_folder(out)
    for old in _leftovers(out, stem):  # start fresh: a killed run's frames must not leak into this one
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    tmp = out / f".{stem}_depth.tmp.mp4"
    tmp_frames = out / f".{stem}_depth.tmp"
    fig_tmp = out / f".{stem}_consistency.tmp.png"
    lo, hi = colour_range("relative", vmin, vmax)
    writer = None
    n = written = 0  # frames read, frames written
    error = None
    finished = False  # the set is in place
    constant, gray_frames = [], 0
    span = [np.inf, -np.inf]  # of the written depth
    bar = tqdm(total=expected, desc=path.name, unit="frame", disable=not progress)

    def emit(depth):
        nonlocal writer, written
        vis = _even(depth_png(depth, vmin=lo, vmax=hi))
        if writer is None:
            w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (vis.shape[1], vis.shape[0]))
            if not w.isOpened():
                raise InputError(f"{final}: cannot create the output video (mp4v, "
                                 f"{vis.shape[1]}x{vis.shape[0]} at {fps:g} fps)")
            writer = w
        with _sigint_deferred():  # the video and the frame folder keep the same frames on Ctrl-C
            writer.write(np.ascontiguousarray(vis[..., ::-1]))
            if frames_npy:
                tmp_frames.mkdir(exist_ok=True)
                npy_writer(depth)(str(tmp_frames / f"{written:06d}.npy"))
            written += 1
        span[:] = min(span[0], float(depth.min())), max(span[1], float(depth.max()))

    try:
        while ok:
            rgb = as_float_rgb(frame[..., ::-1], name=f"{path} frame {n}")
            if is_constant(frame, spread=CONSTANT_CODES + 1):  # at most CONSTANT_CODES codes apart
                constant.append(n)
            elif _gray_frame(frame):
                gray_frames += 1
            pred = predictor(rgb)
            depth = temporal(rgb, pred.depth)
            if window is None:
                emit(depth)
            else:
                for _, d in window.push(temporal.last_gray, depth, temporal.last_flows):
                    emit(d)
            n += 1
            bar.update(1)
            try:
                ok, frame = cap.read()
            except cv2.error as exc:  # a decode failure mid-stream ends the video here
                ok, error = False, str(exc)
        if window is not None:
            for _, d in window.flush():
                emit(d)
            for rec, wrec in zip(temporal.records, window.records):  # the written frames' numbers
                rec.update(wrec)
        bar.close()
        writer.release()
        early = (expected is not None and n < expected) or error is not None
        replicated = path.is_dir() and gray == "replicate"
        is_gray = 0 < gray_frames == n - len(constant)
        notes = {**({"fps_note": fps_note} if fps_note else {}),
                 **({"constant_frames": constant,
                     "constant_note": "these frames are constant (all black or saturated): their depth "
                                      "says nothing of the scene"} if constant else {}),
                 **({"input": "gray, copied into R, G, B (--gray replicate): no colour, so no attenuation cue"
                     if replicated else "R = G = B in every frame (gray footage stored as colour): no "
                     "colour, so no attenuation cue"} if is_gray else {}),
                 **({"frame_names": [p.name for p in cap.paths[:n]]} if path.is_dir() else {})}
        meta = depth_meta("relative", lo, hi, video=True, frames_npy=frames_npy, info={**pred.info, "frames": n,
                                               "expected_frames": expected, "fps": fps,
                                               "ended_early": early, **temporal.summary(),
                                               "temporal_window": temporal_window,
                                               "temporal_motion": motion,
                                               **({"camera": {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2],
                                                              "cy": K[1, 2], "from": k_source}}
                                                  if cam is not None else {}),
                                               "depth_range": [span[0], span[1]],
                                               "temporal_note": "one scale and offset for the video: "
                                               "every frame in the first frame's relative scale", **notes})
        consistency_figure(temporal.records, fig_tmp, title=path.name, overwrite=True)
        with _sigint_deferred():  # renames and removals only (fast): a Ctrl-C meanwhile waits for them
            atomic_write_set([(meta_path, json_writer(meta)), (figure, lambda t: os.replace(fig_tmp, t)),
                              (final, lambda t: os.replace(tmp, t))], overwrite=overwrite)
            finished = True
            if frames_npy:
                _replace_dir(tmp_frames, frame_dir)
            elif overwrite and frame_dir.is_dir():  # an earlier --frames run's: not this depth
                shutil.rmtree(frame_dir)
            for stale in (out / f"{stem}_depth.partial.mp4", out / f"{stem}_depth.partial"):
                if stale.is_dir():  # an earlier interrupted run's frames, now superseded
                    shutil.rmtree(stale)
                elif stale.exists():
                    stale.unlink()
    except BaseException as exc:
        bar.close()
        cap.release()
        if finished:  # every output is in place; a Ctrl-C held during the renames goes on
            raise
        if window is not None and writer is not None:
            try:  # the frames the window still holds back: finish them with the neighbours read so far
                for _, d in window.flush():
                    emit(d)
            except BaseException:  # noqa: BLE001 (also a second Ctrl-C: keep what is written)
                pass
        with _sigint_deferred():  # a further Ctrl-C cannot cut keeping the frames short
            if writer is not None:
                writer.release()
            (tmp_frames / f"{written:06d}.npy").unlink(missing_ok=True)  # one cut short by an error
            fig_tmp.unlink(missing_ok=True)
            _keep_partial(tmp, tmp_frames, out / f"{stem}_depth.partial", written, expected, final, exc)
            _remove_if_empty(made)
        raise
    cap.release()
    if fps_note:
        print(f"uwdepth predict: note: {path}: {fps_note}", file=sys.stderr)
    if constant:
        which = f"frame {constant[0]} is" if len(constant) == 1 else f"frames {_frame_list(constant)} are"
        print(f"uwdepth predict: warning: {path}: {which} constant (all black or saturated): their depth "
              f"says nothing of the scene (listed in {meta_path.name})", file=sys.stderr)
    if is_gray and not replicated:
        print(f"uwdepth predict: warning: {colourless_note(f'{path} (every frame)', network=True)}", file=sys.stderr)
    return {"frames": n, "expected": expected, "ended_early": early, "video": str(final),
            "error": error}


def _replace_dir(src: Path, dst: Path) -> None:
    if dst.exists():
        shutil.rmtree(dst)
    os.replace(src, dst)


def _keep_partial(tmp: Path, tmp_frames: Path, partial: Path, n: int, expected: int | None, final: Path,
                  exc: BaseException) -> None:
    why = "interrupted" if isinstance(exc, KeyboardInterrupt) else "stopped by an error"
    video = partial.with_name(partial.name + ".mp4")
    if tmp.exists() and n > 0:
        os.replace(tmp, video)
        if tmp_frames.exists():
            _replace_dir(tmp_frames, partial)
        print(f"uwdepth predict: {why} after {n} of {expected or '?'} frames; they are kept as "
              f"{video} (partial); {final.name} was not written", file=sys.stderr)
    else:
        tmp.unlink(missing_ok=True)
        if tmp_frames.exists():
            shutil.rmtree(tmp_frames)
