"""Frames, intrinsics and training triplets for self-supervised depth from monocular video.

Sources: a video file, a folder of frames (natural name order, dot-files left out), a dataset
folder (``rgb/`` + ``dataset.json`` with intrinsics), or a folder of such dataset folders (one
sequence each). Frames are subsampled by a stride, resized to the training size as they are read
(memory follows the training size, not the video's), and grouped into triplets (previous,
target, next) that never cross a sequence boundary. Everything the loss needs that does not depend on the networks
is computed once here: the CLAHE-enhanced frames (Yang et al. 2022, Sec. 3.2), the forward and backward
optical flow between target and each source, and the occlusion mask M (Eq. 3).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from uwprior.errors import InputError
from uwprior.io import IMAGE_EXTS, check_min_size, is_hidden, natural_key, pinhole_from_meta, read_rgb

from .flow import flow_pair
from .geometry import scale_intrinsics
from .losses import occlusion_mask

#: CLAHE settings (Zuiderveld 1994) on the L channel of CIE-Lab: OpenCV's usual clip limit 2 and
#: an 8x8 tile grid; Yang et al. 2022 names CLAHE but not its parameters.
CLAHE_CLIP = 2.0
CLAHE_TILES = 8


def parse_intrinsics(text: str | None) -> np.ndarray:
    """``"fx,fy,cx,cy"`` (pixels, at the frames' original resolution) -> 3x3 float64 K."""
    if text is None:
        raise InputError("camera intrinsics are required: pass --intrinsics fx,fy,cx,cy (pixels, "
                         "at the original frame size) or use a dataset folder whose dataset.json has them")
    from uwprior.io import parse_intrinsics as parse_fx_fy_cx_cy

    fx, fy, cx, cy = parse_fx_fy_cx_cy(text)
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], np.float64)


def intrinsics_from_meta(meta: dict, shape: tuple | None = None) -> np.ndarray | None:
    """K from a ``dataset.json`` ``intrinsics`` entry (``{fx, fy, cx, cy}`` or a 3x3 ``K``), else None.

    ``shape``: the (H, W) of the frames as read. When the entry also gives the ``width`` and
    ``height`` it was stated for (``uwdepth simulate`` writes them) and the frames have another
    size (resized after rendering), K is rescaled to them with pixel-centre alignment, as
    ``predict VIDEO`` does (:func:`uwdepth.refine.ssl.geometry.scale_intrinsics`).
    """
    k = meta.get("intrinsics") if meta else None
    if not k:
        return None
    if isinstance(k, dict) and all(n in k for n in ("fx", "fy", "cx", "cy")):
        parse_intrinsics(f"{k['fx']},{k['fy']},{k['cx']},{k['cy']}")  # refuses what is not four numbers, fx, fy > 0
        got = pinhole_from_meta(k, None if shape is None else tuple(shape[:2]))
        if got is None:  # e.g. a width or height that is not a number
            raise InputError(f"dataset.json intrinsics not understood: {k!r}")
        fx, fy, cx, cy = got
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if isinstance(k, dict) and "K" in k:
        k = k["K"]
    arr = np.asarray(k, dtype=np.float64)
    if arr.shape == (3, 3):
        return arr
    raise InputError(f"dataset.json intrinsics not understood: {k!r} (want fx, fy, cx, cy or a 3x3 K)")


def default_intrinsics(height: int, width: int, *, fov_deg: float) -> np.ndarray:
    """Pinhole K (3x3, pixels) with horizontal field of view ``fov_deg``, square pixels and the
    principal point at the image centre (``cx = (W - 1) / 2``): a stand-in when a video comes
    without calibration."""
    f = 0.5 * width / np.tan(np.radians(fov_deg) / 2.0)
    return np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1]], np.float64)


def enhance(rgb: np.ndarray) -> np.ndarray:
    """CLAHE on the L channel of Lab: float32 HxWx3 RGB [0, 1] -> same (Yang et al. 2022, Sec. 3.2, ref. [59])."""
    u8 = np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    lab = cv2.cvtColor(u8, cv2.COLOR_RGB2LAB)
    clahe = cv2.createCLAHE(clipLimit=CLAHE_CLIP, tileGridSize=(CLAHE_TILES, CLAHE_TILES))
    lab[..., 0] = clahe.apply(lab[..., 0])
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB).astype(np.float32) / np.float32(255.0)


def check_intrinsics(K: np.ndarray, shape: tuple[int, int], *, name: str) -> None:
    """Refuse a principal point outside the frame; warn about an implausible field of view
    (:func:`uwprior.io.intrinsics_problem`).

    Parameters
    ----------
    K : ndarray
        3x3 pinhole intrinsics in pixels, for frames of ``shape``.
    shape : (H, W)
        Frame size K is stated for.
    name : str
        Where K came from (``--intrinsics``, a ``dataset.json``), for the messages.

    Raises
    ------
    InputError
        When (cx, cy) lies outside the frame, [0, W] x [0, H].
    """
    from uwprior.io import intrinsics_problem

    problem = intrinsics_problem(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), shape)
    if problem is None:
        return
    kind, text = problem
    if kind == "outside":
        raise InputError(f"{name}: {text}; give fx,fy,cx,cy in pixels at the original frame size")
    warnings.warn(f"{name}: {text}: the view-synthesis loss may mean nothing", stacklevel=2)


def _resize(rgb: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """``rgb`` resized to ``size`` (H, W) by area averaging; unchanged when already that size or None."""
    if size is None or rgb.shape[:2] == tuple(size):
        return rgb
    h, w = size
    return cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)


def read_video(path: str | Path, *, stride: int = 1, max_frames: int | None = None,
               size: tuple[int, int] | None = None) -> tuple[list[np.ndarray], tuple[int, int]]:
    """Every ``stride``-th frame of a video, resized as it is read.

    Parameters
    ----------
    path : path
        The video file.
    stride : int
        Keep every ``stride``-th decoded frame.
    max_frames : int, optional
        Stop after this many kept frames.
    size : (H, W), optional
        Resize each kept frame to this size as it is read (None: keep the video's size), so only
        one frame at the video's own size is ever held.

    Returns
    -------
    frames : list of ndarray
        float32 HxWx3 RGB [0, 1], at ``size`` when given.
    shape : (H, W)
        The video's own frame size (what intrinsics are stated for).

    Raises
    ------
    InputError
        For a missing or undecodable file and frames below the minimum size.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open video (unsupported codec or not a video)")
    frames, shape, i = [], None, 0
    try:
        while max_frames is None or len(frames) < max_frames:
            ok, bgr = cap.read()
            if not ok:
                break
            if i % stride == 0:
                if shape is None:
                    check_min_size(bgr, name=str(path))
                    shape = bgr.shape[:2]
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(np.float32) / np.float32(255.0)
                frames.append(_resize(rgb, size))
            i += 1
    finally:
        cap.release()
    if not frames:
        raise InputError(f"{path}: no frames could be decoded")
    return frames, shape


@dataclass
class Sequence:
    """One monocular sequence: frames (float32 HxWx3 RGB [0, 1]) and K (3x3, pixels).

    ``orig_size``: the (H, W) the frames had in the files, which K is stated for, when they were
    resized as read (``load_sequences(size=...)``); None: K is for the frames' own size.
    ``default_K``: K is :func:`default_intrinsics` (no calibration was given)."""

    name: str
    frames: list
    K: np.ndarray
    stems: list | None = None
    root: Path | None = None
    default_K: bool = False
    orig_size: tuple | None = None


def _image_files(folder: Path) -> list[Path]:
    """A folder's image files in natural name order (``frame_2`` before ``frame_10``), dot-files
    (macOS ``._0001.png``) left out."""
    found = (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS and not is_hidden(p))
    return sorted(found, key=lambda p: natural_key(p.name))


def _read_frames(files: list[Path], size: tuple[int, int] | None) -> tuple[list[np.ndarray], tuple[int, int]]:
    """Image files as float32 HxWx3 RGB, each resized to ``size`` as read; also their own (H, W)."""
    frames, shape = [], None
    for p in files:
        rgb = read_rgb(p)
        if shape is None:
            check_min_size(rgb, name=str(p))
            shape = rgb.shape[:2]
        elif rgb.shape[:2] != shape:
            raise InputError(f"{p}: frame size {rgb.shape[1]}x{rgb.shape[0]} differs from the first frame's "
                             f"{shape[1]}x{shape[0]} (width x height)")
        frames.append(_resize(rgb, size))
    return frames, shape


def _folder_sequence(folder: Path, K: np.ndarray | None, stride: int, max_frames: int | None,
                     name: str, fallback_fov: float | None = None,
                     size: tuple[int, int] | None = None) -> Sequence:
    meta = {}
    img_dir = folder
    if (folder / "rgb").is_dir():
        img_dir = folder / "rgb"
        if (folder / "dataset.json").is_file():
            try:
                meta = json.loads((folder / "dataset.json").read_text())
            except json.JSONDecodeError as exc:
                raise InputError(f"{folder / 'dataset.json'}: invalid JSON ({exc})") from None
    files = _image_files(img_dir)[::stride]
    if max_frames is not None:
        files = files[:max_frames]
    if not files:
        raise InputError(f"{img_dir}: folder holds no images ({', '.join(IMAGE_EXTS)})")
    if K is None and intrinsics_from_meta(meta) is None and fallback_fov is None:
        parse_intrinsics(None)
    frames, shape = _read_frames(files, size)
    if K is None:
        K = intrinsics_from_meta(meta, shape)
        if K is not None:
            check_intrinsics(K, shape, name=str(folder / "dataset.json"))
    default = K is None
    if default:
        K = default_intrinsics(*shape, fov_deg=fallback_fov)
    return Sequence(name=name, frames=frames, K=K, stems=[p.stem for p in files], root=folder, default_K=default,
                    orig_size=shape if size is not None else None)


def load_sequences(*, video: str | Path | None = None, frames: str | Path | None = None,
                   intrinsics: str | None = None, stride: int = 1,
                   max_frames: int | None = None, fallback_fov: float | None = None,
                   size: tuple[int, int] | None = None) -> list[Sequence]:
    """Read the training input given on the command line.

    Parameters
    ----------
    video : path, optional
        A video file.
    frames : path, optional
        A folder of frames, a dataset folder (``rgb/`` + ``dataset.json``), or a folder whose
        subfolders are dataset folders (one sequence each).
    intrinsics : str, optional
        ``"fx,fy,cx,cy"`` at the original frame size; required unless every dataset folder's
        ``dataset.json`` provides them (the command line wins).
    stride : int
        Keep every ``stride``-th frame (frames are consecutive after subsampling).
    max_frames : int, optional
        Per sequence, after subsampling.
    fallback_fov : float, optional
        Horizontal field of view (degrees) of :func:`default_intrinsics`, used where neither
        ``intrinsics`` nor a ``dataset.json`` gives K (None: such input is refused).
    size : (H, W), optional
        The training size: each frame is resized to it as it is read, so memory is bounded by it
        and not by the frames' own size (None: keep that size). K stays at the frames' own size,
        which ``Sequence.orig_size`` records; :class:`TripletSet` scales it.

    Raises
    ------
    InputError
        For missing or unreadable input, frames below 16x16 or of mixed sizes, fewer than 3 frames,
        missing intrinsics, or a principal point outside the frame (an implausible field of view
        is only warned about).
    """
    if (video is None) == (frames is None):
        raise InputError("give exactly one of --video FILE or --frames DIR")
    if stride < 1:
        raise InputError(f"--stride must be >= 1, got {stride}")
    K = parse_intrinsics(intrinsics) if intrinsics is not None else None
    if video is not None:
        if K is None and fallback_fov is None:
            parse_intrinsics(None)
        video_frames, shape = read_video(video, stride=stride, max_frames=max_frames, size=size)
        default = K is None
        if default:
            K = default_intrinsics(*shape, fov_deg=fallback_fov)
        seqs = [Sequence(name=Path(video).stem, frames=video_frames, K=K, default_K=default,
                         orig_size=shape if size is not None else None)]
    else:
        root = Path(frames)
        if not root.is_dir():
            raise InputError(f"{root}: no such folder")
        subs = sorted((p for p in root.iterdir() if p.is_dir() and not is_hidden(p) and (p / "rgb").is_dir()),
                      key=lambda p: natural_key(p.name))
        if (root / "rgb").is_dir() or not subs:
            seqs = [_folder_sequence(root, K, stride, max_frames, root.name, fallback_fov, size)]
        else:
            seqs = [_folder_sequence(p, K, stride, max_frames, p.name, fallback_fov, size) for p in subs]
    for s in seqs:
        if len(s.frames) < 3:
            raise InputError(f"{s.name}: {len(s.frames)} frame(s) after --stride {stride}; need at least 3")
        if intrinsics is not None:
            check_intrinsics(s.K, s.orig_size or s.frames[0].shape[:2], name=f"--intrinsics {intrinsics}")
    return seqs


def _to_tensor(img: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(img.transpose(2, 0, 1)))


#: bytes per pixel of one frame that the loaded frames (float32 RGB at the training size) hold
FRAME_BYTES_PER_PIXEL = 12
#: bytes per pixel of one frame that building a :class:`TripletSet` holds at its peak, with some
#: margin: the loaded frames and the raw copy (2 x 12), the CLAHE frames as 8-bit codes (3), two
#: flows (16), two masks (2); ``/usr/bin/time -f %M uwdepth adapt --frames DIR --steps 1
#: --max-frames N`` on 240x320 frames grew 4.4 MB a frame from N = 10 to 38 (57 B/px, of which
#: the adaptation's own priors and reference depth are 16) and 4.6 MB with ``--geometry 10``
#: (5.9 and 6.3 MB with float32 CLAHE frames and the loaded frames kept after the build)
TRIPLET_BYTES_PER_PIXEL = 48


def available_memory() -> int | None:
    """Bytes of memory the system can give without swapping (``MemAvailable`` of
    ``/proc/meminfo``), or None where that is not known (not Linux)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _size_text(n: float) -> str:
    return f"{n / 2**30:.1f} GB" if n >= 2**30 else f"{n / 2**20:.0f} MB"


def check_memory(n_frames: int, size: tuple[int, int], *, extra_bytes_per_pixel: int = 0,
                 reserve: int = 1 << 30) -> int:
    """Refuse, before the flow is computed, frames whose precomputed triplets would not fit.

    Parameters
    ----------
    n_frames : int
        Frames loaded (:func:`load_sequences`; they are in memory already).
    size : (H, W)
        Training size.
    extra_bytes_per_pixel : int
        What the caller stores per frame besides :class:`TripletSet` (``uwdepth adapt``: priors,
        reference depth, triangulated targets).
    reserve : int
        Bytes left for the networks, optimiser and activations (about 1.1 GB measured for
        ``uwdepth adapt`` at batch 4, 240x320).

    Returns
    -------
    int
        The estimate, bytes (the frames' data only).

    Raises
    ------
    InputError
        With the estimate, what is available and what to do, when the estimate exceeds the
        available memory (:func:`available_memory`) plus the frames already loaded, less ``reserve``.
    """
    px = int(size[0]) * int(size[1])
    need = n_frames * px * (TRIPLET_BYTES_PER_PIXEL + extra_bytes_per_pixel)
    avail = available_memory()
    if avail is not None and need > avail + n_frames * px * FRAME_BYTES_PER_PIXEL - reserve:
        per = need / max(n_frames, 1) / 2**20
        raise InputError(f"{n_frames} frames at {size[0]}x{size[1]} need about {_size_text(need)} of memory "
                         f"({per:.1f} MB a frame) and the networks about {_size_text(reserve)}: more than the "
                         f"{_size_text(avail)} available: keep fewer "
                         "frames with --stride N or --max-frames N, or a smaller --size")
    return need


class TripletSet:
    """Training triplets (previous, target, next) with precomputed enhancement, flow and masks.

    Parameters
    ----------
    sequences : list of Sequence
        Frames of any size (``load_sequences(size=size)`` has them at ``size`` already); K is
        scaled from ``orig_size`` (else the frames' size) to ``size``.
    size : (H, W)
        Training size, multiples of ``multiple`` (32 for :class:`uwdepth.refine.ssl.nets.DepthNet`;
        ``uwdepth adapt`` passes 8, what the supervised network needs), each >= 32.
    flow_method : {"dis", "farneback"}
    flow_th, photo_th : float
        Thresholds of the occlusion mask M, see :func:`uwdepth.refine.ssl.losses.occlusion_mask`.
    progress : callable, optional
        Wraps the iteration over sequences (e.g. ``tqdm``).

    Notes
    -----
    Item ``i`` is a dict of tensors: ``raw`` and ``enh`` (3, 3, H, W) = frames (prev, target,
    next), raw and CLAHE-enhanced; ``flow`` (2, 2, H, W) = flow target -> prev and target -> next
    in pixels; ``mask`` (2, 1, H, W) bool = M for those pairs; ``K`` (3, 3) at the training size.
    Flow is computed on the enhanced frames (DIS needs the contrast).
    """

    def __init__(self, sequences: list[Sequence], size: tuple[int, int], *, flow_method: str = "dis",
                 flow_th: float = 1.0, photo_th: float = 0.1, progress=None, multiple: int = 32):
        h, w = size
        if h % multiple or w % multiple or h < 32 or w < 32:
            raise InputError(f"training size must be multiples of {multiple} and >= 32, got {h}x{w}")
        self.size = (h, w)
        self.raw, self.enh, self.K, self.index = [], [], [], []
        self.flow, self.mask = [], []
        it = progress(sequences) if progress is not None else sequences
        for si, seq in enumerate(it):
            h0, w0 = seq.orig_size or seq.frames[0].shape[:2]
            K = scale_intrinsics(np.asarray(seq.K, np.float64), from_size=(h0, w0), to_size=(h, w))
            raw = [_resize(f, (h, w)) for f in seq.frames]
            enh = [enhance(f) for f in raw]
            self.raw.append(torch.stack([_to_tensor(f) for f in raw]))
            # held as the 8-bit codes CLAHE gives (exact: enhance is u8 / 255), a quarter of float32
            self.enh.append(torch.stack([_to_tensor(np.round(f * 255.0).astype(np.uint8)) for f in enh]))
            self.K.append(torch.from_numpy(K.astype(np.float32)))
            n = len(raw)
            for t in range(1, n - 1):
                flows, masks = [], []
                for s in (t - 1, t + 1):
                    fw, bw = flow_pair(enh[t], enh[s], method=flow_method)
                    fw_t = torch.from_numpy(fw.transpose(2, 0, 1))[None]
                    bw_t = torch.from_numpy(bw.transpose(2, 0, 1))[None]
                    m = occlusion_mask(self._enh(si, t, t + 1), self._enh(si, s, s + 1), fw_t, bw_t,
                                       flow_th=flow_th, photo_th=photo_th)
                    flows.append(fw_t[0])
                    masks.append(m[0])
                self.index.append((si, t))
                self.flow.append(torch.stack(flows))
                self.mask.append(torch.stack(masks))

    def _enh(self, si: int, start: int, stop: int) -> torch.Tensor:
        """Enhanced frames ``start:stop`` of sequence ``si``, float32 [0, 1] (:func:`enhance`'s values)."""
        return self.enh[si][start:stop].to(torch.float32) / 255.0

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict:
        si, t = self.index[i]
        return {"raw": self.raw[si][t - 1:t + 2], "enh": self._enh(si, t - 1, t + 2),
                "flow": self.flow[i], "mask": self.mask[i], "K": self.K[si]}

    def batch(self, indices) -> dict:
        """Stack items into a batch: each tensor gains a leading batch axis."""
        items = [self[int(i)] for i in indices]
        return {k: torch.stack([it[k] for it in items]) for k in items[0]}
