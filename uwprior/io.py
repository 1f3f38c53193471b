"""Image, depth and dataset-folder I/O, and atomic writes: the one place files are touched.

Conventions
-----------
* Images are returned as float32 HxWx3 **RGB** in [0, 1] (never BGR). 8-bit is divided by 255,
  16-bit by 65535; float images must already lie in [0, 1]. RGBA drops alpha. Gray images are
  refused with :class:`~uwprior.errors.InputError` unless ``gray="replicate"`` is passed, which
  copies the gray level into R, G and B (that image then carries no colour, so no attenuation cue).
* Depth maps are returned as float32 HxW **metric depth in metres** along the optical axis (not
  disparity). Invalid pixels (0, NaN, inf, negative in the file) are returned as 0; use
  :func:`valid_mask`.
* Dataset folders: ``rgb/<stem>.<ext>``, ``depth/<stem>.<ext>`` with the same stem, optional
  ``sparse/<stem>.csv`` (``row,col,depth_m`` at full-resolution pixel coordinates) and
  ``dataset.json`` whose ``depth_scale`` divides integer depth into metres (1000 for mm).
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import cv2
import numpy as np

from .errors import InputError

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".webp")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm")
#: smallest image side the command line accepts (the priors' default 15x15 patch must fit)
MIN_SIDE = 16


# ----------------------------------------------------------------------------------- images
def as_float_rgb(image: np.ndarray, *, gray: str = "error", name: str = "image") -> np.ndarray:
    """Convert an RGB(A) array to float32 HxWx3 in [0, 1].

    Parameters
    ----------
    image : ndarray
        HxWx3 or HxWx4 (alpha dropped), uint8, uint16 or float in [0, 1]. HxW or HxWx1 gray only
        with ``gray="replicate"``.
    gray : {"error", "replicate"}
        What to do with a single-channel image.
    name : str
        Used in error messages.

    Returns
    -------
    ndarray
        float32 HxWx3, RGB, [0, 1]. A float32 input that is already valid is returned without a copy.
    """
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim == 2:
        if gray != "replicate":
            raise InputError(
                f"{name}: gray image (shape {image.shape}); colour is needed to read attenuation "
                "(uwdepth predict, prior and inspect take --gray replicate, the Python functions "
                "gray='replicate', to copy it into R, G, B)"
            )
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InputError(f"{name}: expected an HxWx3 RGB image, got shape {image.shape}")
    if image.shape[2] == 4:
        image = image[..., :3]
    if image.shape[0] < 1 or image.shape[1] < 1:
        raise InputError(f"{name}: empty image, shape {image.shape}")
    if not image.dtype.isnative:  # e.g. big-endian uint16 from a FITS or raw reader: the same values
        image = image.astype(image.dtype.newbyteorder("="))
    if image.dtype == np.uint8:
        out = image.astype(np.float32) / np.float32(255.0)
    elif image.dtype == np.uint16:
        out = image.astype(np.float32) / np.float32(65535.0)
    elif np.issubdtype(image.dtype, np.floating):
        out = image.astype(np.float32, copy=False)
        if not np.all(np.isfinite(out)):
            raise InputError(f"{name}: image contains NaN or inf")
        lo, hi = float(out.min()), float(out.max())
        if lo < -1e-3 or hi > 1.0 + 1e-3:
            raise InputError(f"{name}: float image must lie in [0, 1], got [{lo:.3g}, {hi:.3g}]")
        if lo < 0.0 or hi > 1.0:
            out = np.clip(out, 0.0, 1.0)
    else:
        raise InputError(f"{name}: unsupported image dtype {image.dtype}")
    return np.ascontiguousarray(out)


def check_contrast(image: np.ndarray, *, name: str = "image") -> np.ndarray:
    """Refuse an RGB image (float32 HxWx3 in [0, 1]) with no contrast; returns it unchanged.

    The one check for images no depth method can read: all black, saturated (all white), or one
    colour everywhere (every pixel equal to the first within 1e-6). Used by every prior, the
    beta-ratio check, ``uwdepth inspect`` and ``uwdepth predict``.
    """
    first = image[0, 0]
    # the first row decides almost every real image, so the full scan runs only for suspects
    if float(np.abs(image[:1] - first).max()) >= 1e-6 or float(np.abs(image - first).max()) >= 1e-6:
        return image
    if float(first.max()) <= 1e-6:
        raise InputError(f"{name} is all black: no light reaches the camera, no depth cue")
    if float(first.min()) >= 1.0 - 1e-6:
        raise InputError(f"{name} is saturated (all white): no depth cue")
    raise InputError(f"{name} is one colour everywhere: no contrast, no depth cue")


#: an image whose values span less than this (on [0, 1]) is constant: all black, saturated, one grey
CONSTANT_SPREAD = 1e-6


def is_constant(image: np.ndarray, *, spread: float = CONSTANT_SPREAD) -> bool:
    """Whether an image's values (all channels together) span less than ``spread``, in the
    image's own units: by default nothing at all on [0, 1] (all black, saturated, one grey; what
    :func:`uwprior.seathru.seathru` refuses, and ``predict`` / ``prior`` refuse for an image);
    a decoded 8-bit video frame is judged in codes (``predict`` takes one of at most 2 codes).
    Unlike :func:`check_contrast`, one colour that is not grey (R != G) is not constant."""
    return float(image.max() - image.min()) < spread


def _decode(data: np.ndarray, flags: int, *, quiet: bool) -> np.ndarray | None:
    """``cv2.imdecode``, None when it fails; ``quiet`` silences OpenCV's own error log meanwhile."""
    if not data.size:
        return None
    level = cv2.utils.logging.getLogLevel()
    if quiet:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return cv2.imdecode(data, flags)
    except cv2.error:  # some corrupt headers raise instead of returning None
        return None
    finally:
        cv2.utils.logging.setLogLevel(level)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_problem(data: bytes) -> str | None:
    """What is wrong with the chunk structure of PNG file bytes ``data`` (a chunk running past the
    end, a CRC mismatch in a critical chunk, no IEND), or None. Checked before decoding because libpng prints its own
    "libpng error: ..." line straight to stderr on such a file (OpenCV's log level does not reach
    it); the one error line says it instead. ~1 ms per MB (zlib's CRC-32)."""
    import zlib

    pos, n = len(PNG_SIGNATURE), len(data)
    while pos + 12 <= n:
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = data[pos + 4:pos + 8]
        end = pos + 12 + length
        if end > n:
            return f"truncated in its {kind.decode('latin-1')!r} chunk"
        critical = kind[:1].isupper()  # IHDR, PLTE, IDAT, IEND: libpng refuses these (ancillary: warns)
        if critical and zlib.crc32(data[pos + 4:pos + 8 + length]) != int.from_bytes(data[pos + 8 + length:end], "big"):
            return f"damaged: CRC error in its {kind.decode('latin-1')!r} chunk"
        if kind == b"IEND":
            return None
        pos = end
    return "truncated (no IEND chunk)"


def _read_tiff(path: Path) -> np.ndarray:
    """First page of a TIFF with tifffile (RGB order); planar (3|4, H, W) becomes (H, W, 3|4)."""
    import tifffile

    try:
        with _tifffile_quiet():  # its own log lines on a corrupt file: the one error line says it
            arr = tifffile.imread(str(path), key=0)
    except Exception as exc:  # tifffile raises many types for corrupt files
        raise InputError(f"{path}: cannot read TIFF ({type(exc).__name__}: {exc})") from None
    if arr.size == 0:  # a header with no readable page (tifffile logs and returns nothing)
        raise InputError(f"{path}: cannot read TIFF (corrupt: no readable page)")
    if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[2] not in (3, 4):
        arr = arr.transpose(1, 2, 0)
    return np.ascontiguousarray(arr)


class _tifffile_quiet:
    """Silence tifffile's logger meanwhile (it logs warnings such as "invalid offset to first page"
    for corrupt files before returning or raising)."""

    def __enter__(self):
        import logging

        self._log = logging.getLogger("tifffile")
        self._was = self._log.disabled
        self._log.disabled = True

    def __exit__(self, *exc):
        self._log.disabled = self._was
        return False


def _tiff_layout(path: Path) -> tuple[int, bool]:
    """Samples per pixel of a TIFF's first page and whether they are stored as separate planes
    (PlanarConfiguration 2); ``(1, False)`` when tifffile cannot tell."""
    import tifffile

    try:
        with _tifffile_quiet(), tifffile.TiffFile(str(path)) as tif:
            page = tif.pages[0]
            return int(page.samplesperpixel), int(page.planarconfig) == 2
    except Exception:
        return 1, False


def _imread_unchanged(path: Path) -> np.ndarray:
    """Decode an image file as stored (RGB(A) order, bit depth kept).

    JPEG is decoded with its EXIF orientation applied; other formats keep alpha and 16 bits.
    OpenCV reads TIFFs first (quietly); tifffile reads planar ones (OpenCV decodes 16-bit and
    float planar TIFFs wrongly, without an error), those OpenCV cannot, and those with more than
    one sample that OpenCV would read as gray.
    """
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    data = np.fromfile(str(path), dtype=np.uint8)
    is_tiff = path.suffix.lower() in (".tif", ".tiff")
    if data[:3].tobytes() == b"\xff\xd8\xff":  # JPEG: IMREAD_UNCHANGED would ignore EXIF orientation
        flags = cv2.IMREAD_ANYCOLOR | cv2.IMREAD_ANYDEPTH  # keeps gray as one channel
    else:
        flags = cv2.IMREAD_UNCHANGED
    if is_tiff:
        samples, planar = _tiff_layout(path)
        if planar and samples > 1:
            return _read_tiff(path)
    if data[:8].tobytes() == PNG_SIGNATURE:
        problem = _png_problem(data.tobytes())
        if problem:
            raise InputError(f"{path}: not a readable image (PNG {problem})")
    arr = _decode(data, flags, quiet=is_tiff)
    if is_tiff and (arr is None or (arr.ndim == 2 and samples > 1)):
        # OpenCV's libtiff reads LZW/Deflate and float TIFFs; tifffile covers the rest, and gives
        # the real shape of a 2-channel TIFF (OpenCV would keep only the first channel).
        return _read_tiff(path)
    if arr is None:
        raise InputError(f"{path}: not a readable image (corrupt or unsupported format)")
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype in (np.uint8, np.uint16, np.float32):
        arr = cv2.cvtColor(arr, cv2.COLOR_BGR2RGB)  # OpenCV decodes to BGR; = arr[..., ::-1], faster
    elif arr.ndim == 3 and arr.shape[2] == 3:
        arr = arr[..., ::-1]
    elif arr.ndim == 3 and arr.shape[2] == 4:
        arr = arr[..., [2, 1, 0, 3]]
    return np.ascontiguousarray(arr)


def _png_gray_alpha(path: Path) -> bool:
    """True for a PNG whose header (IHDR colour type 4) says gray + alpha."""
    with open(path, "rb") as f:
        head = f.read(26)
    return head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR" and head[25] == 4


def read_rgb(path: str | os.PathLike, *, gray: str = "error") -> np.ndarray:
    """Read an image file as float32 HxWx3 RGB in [0, 1].

    Parameters
    ----------
    path : path
        PNG, JPEG, TIFF (8/16-bit and float; planar TIFFs too), BMP, WebP.
    gray : {"error", "replicate"}
        What to do with a gray image (gray + alpha PNGs included): refuse it, or copy it into
        R, G and B.

    Returns
    -------
    ndarray
        float32 HxWx3, RGB, [0, 1]. RGBA drops alpha. A JPEG's EXIF orientation is applied, so
        the image is returned upright (as viewers show it), not in the sensor's raw orientation.

    Raises
    ------
    InputError
        For missing, corrupt or unsupported files, and gray images unless ``gray="replicate"``.
    """
    path = Path(path)
    arr = _imread_unchanged(path)
    if arr.ndim == 3 and arr.shape[2] == 4 and _png_gray_alpha(path):
        arr = arr[..., 0]  # OpenCV expands gray + alpha to RGBA with R = G = B = gray
    return as_float_rgb(arr, gray=gray, name=str(path))


#: an image whose R, G, B differ by less than this (in [0, 1]) at 99 % of its pixels has no colour
COLOURLESS_SPREAD = 2.0 / 255.0


def colourless(rgb: np.ndarray, *, spread: float = COLOURLESS_SPREAD) -> bool:
    """Whether an RGB image is gray stored as colour (R, G, B within ``spread``, in the image's
    own units, at 99 % of pixels: by default 2 codes of 8 bits on [0, 1], so that JPEG chroma
    noise does not count as colour). The physics priors read depth from how water attenuates
    the channels apart: such an image carries no such cue."""
    d = rgb.max(axis=2) - rgb.min(axis=2)
    return float(np.percentile(d, 99)) < spread


def colourless_note(name: str, *, network: bool = False) -> str:
    """The one-line warning for a :func:`colourless` image (``network``: said of the network's depth)."""
    return (f"{name}: R, G and B are equal (a gray image stored as colour): the physics priors read depth from "
            "colour and have no cue here" + ("; the network has only the image's appearance" if network else ""))


def check_min_size(image: np.ndarray, *, name: str = "image") -> None:
    """Refuse images with a side below :data:`MIN_SIDE` (the same bound for every command)."""
    h, w = np.shape(image)[:2]
    if h < MIN_SIDE or w < MIN_SIDE:
        raise InputError(f"{name}: image {w}x{h} (width x height) is smaller than the minimum {MIN_SIDE}x{MIN_SIDE} pixels")


def _check_scale(scale, name: str) -> float:
    try:
        value = float(scale)
    except (TypeError, ValueError):
        raise InputError(f"{name}: depth_scale must be a number, got {scale!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name}: depth_scale must be a finite number > 0, got {scale!r}")
    return value


def read_depth(path: str | os.PathLike, *, scale: float | None = None) -> np.ndarray:
    """Read a depth map as float32 HxW metres, invalid = 0.

    Parameters
    ----------
    path : path
        PNG/TIFF (integer or float) or ``.npy``.
    scale : float, optional
        Integer depth is divided by ``scale`` (1000 for millimetres, 5000 for TUM). Float files
        are taken to be metres already unless ``scale`` is given.
    """
    path = Path(path)
    if scale is not None:
        scale = _check_scale(scale, str(path))
    if path.suffix.lower() == ".npy":
        if not path.is_file():
            raise InputError(f"{path}: no such file")
        try:
            arr = np.load(str(path), allow_pickle=False)
        except Exception as exc:
            raise InputError(f"{path}: cannot read .npy ({exc})") from None
    else:
        arr = _imread_unchanged(path)
    arr = np.asarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if arr.ndim != 2:
        raise InputError(f"{path}: depth must be a single-channel HxW map, got shape {arr.shape}")
    if arr.size == 0:
        raise InputError(f"{path}: empty depth map, shape {arr.shape}")
    if np.issubdtype(arr.dtype, np.integer):
        if scale is None:
            raise InputError(f"{path}: integer depth needs a depth_scale (e.g. 1000 for mm)")
        depth = arr.astype(np.float32) / np.float32(scale)
    elif np.issubdtype(arr.dtype, np.floating):
        depth = arr.astype(np.float32)
        if scale is not None:
            depth = depth / np.float32(scale)
    else:
        raise InputError(f"{path}: unsupported depth dtype {arr.dtype}")
    depth[~np.isfinite(depth) | (depth < 0)] = 0.0
    return depth


def valid_mask(depth: np.ndarray, *, max_depth: float | None = None) -> np.ndarray:
    """Boolean HxW: finite, > 0 and (optionally) <= ``max_depth`` metres."""
    depth = np.asarray(depth)
    m = np.isfinite(depth) & (depth > 0)
    if max_depth is not None:
        m &= depth <= max_depth
    return m


def check_depth(depth: np.ndarray, *, name: str = "depth") -> np.ndarray:
    """Validate a depth map given to an estimator: float32 HxW, finite everywhere.

    NaN or inf is refused with :class:`InputError` (mask them to 0 first if they mean "invalid").
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise InputError(f"{name}: expected an HxW depth map, got shape {depth.shape}")
    if not np.all(np.isfinite(depth)):
        raise InputError(f"{name}: depth contains NaN or inf")
    return depth.astype(np.float32, copy=False)


#: the columns of a sparse-range CSV, in the order :func:`read_sparse` returns them
SPARSE_COLUMNS = ("row", "col", "depth_m")
#: the plausible range of a sparse ``depth_m`` (metres): a micrometre to 100 km (deeper than any
#: ocean, farther than any underwater range sensor sees). Beyond it a value is a unit or export
#: error (e.g. 1e-300 or 1e300), refused by name instead of failing later as "degenerate points".
SPARSE_DEPTH_MIN_M = 1e-6
SPARSE_DEPTH_MAX_M = 1e5


def read_sparse(path: str | os.PathLike) -> np.ndarray:
    """Read sparse ranges: CSV with header ``row,col,depth_m`` -> float64 (N, 3) array.

    ``row, col`` are full-resolution pixel coordinates of the image the CSV belongs to (pixel
    centres at integers, row down, col right); ``depth_m`` is metric depth along the optical axis,
    metres > 0. The header names the columns (any order; returned as row, col, depth_m); a
    missing header, other names (``x,y,z`` would be read transposed), another number of
    columns, or any row with NaN, inf or
    depth <= 0 (or beyond [:data:`SPARSE_DEPTH_MIN_M`, :data:`SPARSE_DEPTH_MAX_M`]) is refused
    (:class:`InputError` naming the first bad row): a range that cannot be read is an error, not
    something to drop silently. Exact duplicates are merged later, by
    :func:`uwprior.completion.prepare_points`.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        with open(path, encoding="utf-8-sig") as f:  # -sig: Excel's "CSV UTF-8" starts with a BOM
            head = f.readline().strip()
        cols = [c.strip().lower() for c in head.split(",")]
        if len(cols) != 3 or any(_is_number(c) for c in cols):
            raise InputError(f"{path}: the first line must be the header row,col,depth_m, got {head[:60]!r}")
        if sorted(cols) != sorted(SPARSE_COLUMNS):  # by name: x,y or u,v files would be read transposed
            raise InputError(f"{path}: the header must name the columns row,col,depth_m (in any order; row = "
                             f"y, down; col = x, right), got {head[:60]!r}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": handled below
            arr = np.loadtxt(str(path), delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: not a row,col,depth_m CSV ({str(exc).splitlines()[0][:120]})") from None
    if arr.size == 0:
        raise InputError(f"{path}: no sparse depth samples")
    if arr.shape[1] != 3:
        raise InputError(f"{path}: expected 3 columns row,col,depth_m, got {arr.shape[1]}")
    arr = arr[:, [cols.index(c) for c in SPARSE_COLUMNS]]
    return check_sparse_values(arr, name=str(path), first_line=2)


def check_sparse_values(points: np.ndarray, *, name: str, first_line: int = 1) -> np.ndarray:
    """Refuse sparse ``row, col, depth_m`` rows with a NaN or inf coordinate, NaN, inf or
    depth <= 0, or a depth outside [:data:`SPARSE_DEPTH_MIN_M`, :data:`SPARSE_DEPTH_MAX_M`]
    (one :class:`InputError` naming the first bad row, numbered from ``first_line``)."""
    def rows(bad):  # ("2 of 5 rows", index of the first, "first: line 7: 20, nan, 2")
        i = int(np.flatnonzero(bad)[0])
        return (f"{int(bad.sum())} of {len(points)} rows", i,
                f"first: line {i + first_line}: {', '.join(f'{v:g}' for v in points[i])}")

    bad_rc = ~np.isfinite(points[:, :2])
    if bad_rc.any():
        n, i, first = rows(bad_rc.any(axis=1))
        cols = " and ".join(c for c, b in zip(SPARSE_COLUMNS[:2], bad_rc[i]) if b)
        raise InputError(f"{name}: {n} have a NaN or inf coordinate ({first}: {cols} not finite); "
                         "row and col must be finite pixel coordinates")
    bad = ~(np.isfinite(points[:, 2]) & (points[:, 2] > 0))
    if bad.any():
        n, _, first = rows(bad)
        raise InputError(f"{name}: {n} have NaN, inf or depth <= 0 ({first}); depth_m must be metres > 0")
    bad = (points[:, 2] < SPARSE_DEPTH_MIN_M) | (points[:, 2] > SPARSE_DEPTH_MAX_M)
    if bad.any():
        n, i, first = rows(bad)
        raise InputError(f"{name}: {n} have an implausible depth ({first}: depth_m {points[i, 2]:g} m); "
                         f"depth_m must be metres in [{SPARSE_DEPTH_MIN_M:g}, {SPARSE_DEPTH_MAX_M:g}]")
    return points


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------- dataset folders
@dataclass
class Sample:
    """One dataset item: RGB float32 HxWx3, depth float32 HxW metres (0 = invalid) or None."""

    stem: str
    rgb: np.ndarray
    depth: np.ndarray | None
    sparse: np.ndarray | None = None


@dataclass
class Dataset:
    """A dataset folder (``rgb/``, ``depth/``, optional ``sparse/``, ``dataset.json``).

    Items are sorted by stem. Only stems present in ``rgb/`` count; a missing depth for a stem is
    an error when ``require_depth`` is set.
    """

    root: Path
    meta: dict = field(default_factory=dict)
    stems: list = field(default_factory=list)
    rgb_paths: dict = field(default_factory=dict)
    depth_paths: dict = field(default_factory=dict)
    sparse_paths: dict = field(default_factory=dict)

    @property
    def depth_scale(self) -> float | None:
        s = self.meta.get("depth_scale")
        return float(s) if s is not None else None

    @property
    def intrinsics(self) -> dict | None:
        return self.meta.get("intrinsics")

    def __len__(self) -> int:
        return len(self.stems)

    def load(self, index: int | str) -> Sample:
        stem = self.stems[index] if isinstance(index, int) else index
        rgb = read_rgb(self.rgb_paths[stem])
        depth = None
        if stem in self.depth_paths:
            depth = read_depth(self.depth_paths[stem], scale=self.depth_scale)
            if depth.shape != rgb.shape[:2]:
                turned = (depth.shape == rgb.shape[1::-1]
                          and self.rgb_paths[stem].suffix.lower() in (".jpg", ".jpeg"))
                raise InputError(
                    f"{self.depth_paths[stem]}: depth shape {depth.shape} != image shape {rgb.shape[:2]}"
                    + (" (the JPEG is read upright by its EXIF orientation; this depth map seems to be "
                       "in the sensor's orientation)" if turned else "")
                )
        sparse = read_sparse(self.sparse_paths[stem]) if stem in self.sparse_paths else None
        return Sample(stem=stem, rgb=rgb, depth=depth, sparse=sparse)

    def __iter__(self):
        for i in range(len(self)):
            yield self.load(i)


def _by_stem(folder: Path, exts: Iterable[str]) -> dict:
    """``{stem: path}`` of the files in ``folder`` with one of ``exts``; two files of one stem
    (``a.png`` and ``a.jpg``) are an :class:`InputError` naming both."""
    out = {}
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            if p.is_file() and p.suffix.lower() in exts:
                if p.stem in out:
                    raise InputError(f"{out[p.stem]} and {p}: two files for stem '{p.stem}' (keep one)")
                out[p.stem] = p
    return out


def _read_meta(meta_path: Path) -> dict:
    try:
        meta = json.loads(meta_path.read_bytes())
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError
        raise InputError(f"{meta_path}: invalid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{meta_path}: expected a JSON object, got {type(meta).__name__}")
    if meta.get("depth_scale") is not None:
        meta["depth_scale"] = _check_scale(meta["depth_scale"], str(meta_path))
    return meta


def read_dataset_json(meta_path: str | os.PathLike) -> dict:
    """A ``dataset.json`` as a dict, its ``depth_scale`` checked; :class:`InputError` (one line) for
    a file that is not a JSON object or holds a bad scale."""
    return _read_meta(Path(meta_path))


def dataset_depth_scale(depth_path: str | os.PathLike) -> float | None:
    """``depth_scale`` of the dataset folder a depth file lies in (``ROOT/depth/<stem>``), if any."""
    meta_path = Path(depth_path).resolve().parent.parent / "dataset.json"
    if not meta_path.is_file():
        return None
    return _read_meta(meta_path).get("depth_scale")


def open_dataset(root: str | os.PathLike, *, require_depth: bool = True) -> Dataset:
    """Open a dataset folder; raises :class:`InputError` if it is missing or empty."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: no such dataset folder")
    meta = {}
    meta_path = root / "dataset.json"
    if meta_path.is_file():
        meta = _read_meta(meta_path)
    rgb = _by_stem(root / "rgb", IMAGE_EXTS)
    if not rgb:
        raise InputError(f"{root}: no images in {root / 'rgb'} (expected rgb/<stem>.png etc.)")
    depth = _by_stem(root / "depth", IMAGE_EXTS + (".npy",))
    sparse = _by_stem(root / "sparse", (".csv",))
    stems = sorted(rgb)
    if require_depth:
        missing = [s for s in stems if s not in depth]
        if missing:
            raise InputError(f"{root}: no depth for {len(missing)} image(s), e.g. '{missing[0]}'")
    return Dataset(root=root, meta=meta, stems=stems, rgb_paths=rgb, depth_paths=depth,
                   sparse_paths=sparse)


#: frame rates written to an output video: a rate the container reports outside this range (0,
#: NaN, a 90 kHz clock rate) is replaced by :data:`DEFAULT_FPS` (OpenCV's writers refuse >= 65536)
FPS_RANGE = (0.1, 1000.0)
DEFAULT_FPS = 10.0
#: a frame count above this is not a count (a streamed file reports -9.2e16 or garbage)
MAX_FRAME_COUNT = 10_000_000


def video_timing(cap) -> tuple[float, int | None, str | None]:
    """``(fps, frames, note)`` of an opened ``cv2.VideoCapture``-like reader: its frame rate, or
    :data:`DEFAULT_FPS` when it reports none or an implausible one (``note`` then says so), and
    its frame count, or ``None`` when unknown (streamed files report <= 0 or garbage)."""
    import math

    raw = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    fps, note = raw, None
    if not (math.isfinite(raw) and FPS_RANGE[0] <= raw <= FPS_RANGE[1]):
        fps = DEFAULT_FPS
        note = (f"the video reports {raw:g} frames per second (none, or not a frame rate): the output "
                f"is written at {DEFAULT_FPS:g}")
    n = cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0
    n = int(n) if math.isfinite(n) else 0
    return fps, (n if 0 < n <= MAX_FRAME_COUNT else None), note


#: a pinhole field of view (degrees, horizontal and vertical) outside this is not a camera's:
#: underwater lenses span roughly 30-150 degrees; beyond this the intrinsics are most likely not in
#: pixels at the frames' size
FOV_RANGE_DEG = (5.0, 170.0)


def intrinsics_problem(fx: float, fy: float, cx: float, cy: float, shape: tuple) -> tuple[str, str] | None:
    """What is wrong with pinhole intrinsics (pixels) for frames of ``shape`` (H, W), or None.

    ``("outside", text)``: the principal point lies outside [0, W] x [0, H] (cx and cy swapped,
    the easy mistake with a portrait image, or intrinsics of another resolution); ``("fov",
    text)``: a horizontal or vertical field of view outside :data:`FOV_RANGE_DEG`. ``text`` is
    the part of a one-line message after the caller's name for the intrinsics."""
    import math

    h, w = shape
    if not (0 <= cx <= w and 0 <= cy <= h):
        swapped = " (cx and cy swapped?)" if 0 <= cy <= w and 0 <= cx <= h else ""
        return "outside", (f"principal point cx, cy = {cx:g}, {cy:g} lies outside the {w}x{h} (width x height) "
                           f"frame{swapped}")
    fov = [math.degrees(2.0 * math.atan(n / (2.0 * abs(f)))) if f else 180.0 for n, f in ((w, fx), (h, fy))]
    if not all(FOV_RANGE_DEG[0] <= v <= FOV_RANGE_DEG[1] for v in fov):
        return "fov", (f"fx, fy = {fx:g}, {fy:g} px give a {fov[0]:.3g} x {fov[1]:.3g} degree field of view at "
                       f"{w}x{h}, outside {FOV_RANGE_DEG[0]:g}-{FOV_RANGE_DEG[1]:g} (intrinsics of another "
                       "resolution?)")
    return None


def natural_key(name: str) -> tuple:
    """Sort key of a file name in natural order: runs of digits compare as numbers, so
    ``frame_2`` comes before ``frame_10`` (a plain sort puts it after); ties by the name itself."""
    import re

    parts = re.split(r"(\d+)", name)
    return tuple((0, int(t)) if k % 2 else (1, t.lower()) for k, t in enumerate(parts)), name


def is_hidden(path: str | os.PathLike) -> bool:
    """A dot-file (``.DS_Store``, macOS ``._0001.png`` resource forks): never an input frame."""
    return Path(path).name.startswith(".")


def list_images(inputs: Iterable[str | os.PathLike], *, allow_video: bool = False) -> list[Path]:
    """Expand files and folders into a list of image (and optionally video) files, each folder's
    in natural name order (:func:`natural_key`), dot-files left out.

    Raises :class:`InputError` for a missing path, an unsupported file or an empty result.
    """
    exts = IMAGE_EXTS + (VIDEO_EXTS if allow_video else ())
    out: list[Path] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted((q for q in p.iterdir() if q.is_file() and q.suffix.lower() in exts and not is_hidden(q)),
                           key=lambda q: natural_key(q.name))
            if not found:
                raise InputError(f"{p}: folder holds no images ({', '.join(exts)})")
            out.extend(found)
        elif p.is_file():
            if p.suffix.lower() not in exts:
                raise InputError(f"{p}: not an image file (expected one of {', '.join(exts)})")
            out.append(p)
        else:
            raise InputError(f"{p}: no such file or folder")
    if not out:
        raise InputError("no input images given")
    return out


# ---------------------------------------------------------------------------- atomic writes
def check_writable(paths: Iterable[str | os.PathLike], *, overwrite: bool) -> None:
    """Refuse, before any work starts, to overwrite existing outputs without ``overwrite``."""
    if overwrite:
        return
    for p in paths:
        if Path(p).exists():
            raise InputError(f"{p}: exists (pass --overwrite to replace it)")


def _cannot_write(path: Path, exc: OSError) -> InputError:
    # name the user's path, never the temporary file the OS error carries
    return InputError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})")


def atomic_write_set(items: Sequence[tuple[str | os.PathLike, Callable[[str], None]]], *,
                     overwrite: bool = False) -> list[Path]:
    """Write several files as one set: all appear, or none of the new ones does.

    Each ``writer(tmp_path)`` creates its file at a temporary name in the target folder; only
    when every writer has finished are the files renamed into place.

    Parameters
    ----------
    items : sequence of (path, writer)
        Target paths and the functions that write them.
    overwrite : bool
        Replace existing files; without it an existing target is refused before any work.

    Returns
    -------
    list of Path
        The target paths.

    Raises
    ------
    InputError
        One line naming the target path: a target that is a folder (checked before any work), an
        existing target without ``overwrite``, or a folder or file that cannot be written.

    Notes
    -----
    A failure or Ctrl-C while writing removes the temporary files and leaves existing files as
    they were. One during the (fast) renames, once some files of the set are in place, removes
    those and, with ``overwrite=True`` (the user asked to replace them), the old files still at
    the set's other paths, so no mix of old and new outputs stays.
    """
    paths = [Path(p) for p, _ in items]
    for path in paths:
        if path.is_dir():
            raise InputError(f"{path} is a folder")
    if not overwrite:
        check_writable(paths, overwrite=False)
    tmps: list[str] = []
    placed: list[Path] = []
    try:
        for path, (_, writer) in zip(paths, items):
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}",
                                           dir=path.parent)
            except OSError as exc:
                raise _cannot_write(path, exc) from None
            os.close(fd)
            tmps.append(tmp)
            try:
                writer(tmp)
            except OSError as exc:
                raise _cannot_write(path, exc) from None
        umask = os.umask(0)
        os.umask(umask)
        for path, tmp in zip(paths, tmps):
            try:
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
                os.replace(tmp, path)
            except OSError as exc:
                raise _cannot_write(path, exc) from None
            placed.append(path)
    except BaseException:
        for tmp in tmps:
            if os.path.exists(tmp):
                os.unlink(tmp)
        if placed and len(placed) < len(paths):
            stale = paths[len(placed):] if overwrite else []
            for path in placed + stale:
                if path.is_file() or path.is_symlink():
                    path.unlink(missing_ok=True)
        raise
    return paths


def atomic_write(path: str | os.PathLike, writer: Callable[[str], None], *,
                 overwrite: bool = False) -> Path:
    """Write a file through a temporary name in the same folder, then rename it into place.

    ``writer(tmp_path)`` must create the file at ``tmp_path``. A failure leaves no partial output;
    an unwritable folder is an :class:`InputError` naming ``path``.
    """
    return atomic_write_set([(path, writer)], overwrite=overwrite)[0]


def npy_writer(array: np.ndarray) -> Callable[[str], None]:
    """Writer (for :func:`atomic_write_set`) of an array as ``.npy``."""
    def w(tmp):
        with open(tmp, "wb") as f:
            np.save(f, array, allow_pickle=False)
    return w


def image_writer(image: np.ndarray, ext: str) -> Callable[[str], None]:
    """Writer of an RGB image (uint8/uint16 HxWx3, or float in [0, 1] -> uint8) or a 2-D map."""
    image = np.asarray(image)
    if np.issubdtype(image.dtype, np.floating):
        image = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype in (np.uint8, np.uint16):
        image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR)  # = [..., ::-1], faster
    elif image.ndim == 3:
        image = np.ascontiguousarray(image[..., ::-1])

    def w(tmp):
        ok, buf = cv2.imencode(ext, image)
        if not ok:
            raise InputError(f"cannot encode a {image.dtype} {image.shape} image as {ext}")
        buf.tofile(tmp)
    return w


def depth_png16_writer(depth_m: np.ndarray) -> Callable[[str], None]:
    """Writer of metric depth as a 16-bit PNG in **millimetres** (0 = invalid, saturates at 65.535 m)."""
    d = np.asarray(depth_m, dtype=np.float64)
    mm = np.where(np.isfinite(d) & (d > 0), np.round(d * 1000.0), 0)
    return image_writer(np.clip(mm, 0, 65535).astype(np.uint16), ".png")


def _finite_or_null(v):
    """``v`` with every NaN or infinite float (also NumPy scalars) replaced by None, recursively."""
    if isinstance(v, dict):
        return {k: _finite_or_null(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite_or_null(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


def json_text(obj) -> str:
    """``obj`` as standard JSON text (indent 1, keys in insertion order, a trailing newline): a NaN
    or infinite number is written as null, never as the ``NaN`` / ``Infinity`` tokens strict JSON
    readers refuse."""
    return json.dumps(_finite_or_null(obj), indent=1, allow_nan=False) + "\n"


def json_writer(obj) -> Callable[[str], None]:
    """Writer of :func:`json_text` (every JSON file the commands write)."""
    def w(tmp):
        Path(tmp).write_text(json_text(obj))
    return w


def save_npy(path, array: np.ndarray, *, overwrite: bool = False) -> Path:
    """Save an array as ``.npy`` atomically."""
    return atomic_write(path, npy_writer(array), overwrite=overwrite)


def save_image(path, image: np.ndarray, *, overwrite: bool = False) -> Path:
    """Save an RGB image (uint8/uint16 HxWx3, or float in [0, 1] -> uint8) or a 2-D map atomically."""
    return atomic_write(path, image_writer(image, Path(path).suffix), overwrite=overwrite)


def save_depth_png16(path, depth_m: np.ndarray, *, overwrite: bool = False) -> Path:
    """Save metric depth as a 16-bit PNG in **millimetres** (0 = invalid, saturates at 65.535 m)."""
    return atomic_write(path, depth_png16_writer(depth_m), overwrite=overwrite)


def save_tiff(path, array: np.ndarray, *, overwrite: bool = False) -> Path:
    """Save a float array as a TIFF (e.g. float32 metric depth) atomically."""
    import tifffile

    return atomic_write(path, lambda tmp: tifffile.imwrite(tmp, np.asarray(array)), overwrite=overwrite)


def save_json(path, obj, *, overwrite: bool = False) -> Path:
    """Save JSON atomically (indented, keys in insertion order)."""
    return atomic_write(path, json_writer(obj), overwrite=overwrite)


def save_text(path, text: str, *, overwrite: bool = False) -> Path:
    """Save a text file atomically."""
    def w(tmp):
        with open(tmp, "w") as f:
            f.write(text)
    return atomic_write(path, w, overwrite=overwrite)


# ------------------------------------------------------------------------ option parsing
def parse_size(text: str, *, name: str = "--size", min_side: int = 1,
               max_side: int | None = None) -> tuple[int, int]:
    """``"HxW"`` (e.g. ``"480x640"``, rows x columns in pixels) -> ``(H, W)`` ints.

    One parser for every size option; a malformed or out-of-range value is one
    :class:`InputError` naming the option.
    """
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise InputError(f"{name} {text!r}: expected HxW in pixels, e.g. 480x640") from None
    if min(h, w) < min_side or (max_side is not None and max(h, w) > max_side):
        rng = f"between {min_side} and {max_side}" if max_side is not None else f"at least {min_side}"
        raise InputError(f"{name} {text!r}: each side must be {rng} pixels")
    return h, w


def pinhole_from_meta(entry, shape: tuple | None = None) -> tuple[float, float, float, float] | None:
    """``(fx, fy, cx, cy)`` in pixels from a ``dataset.json`` / ``meta/<stem>.json`` ``intrinsics``
    entry ``{fx, fy, cx, cy[, width, height]}`` (as ``uwdepth simulate`` writes it), or None when
    ``entry`` is not of that form or not finite with fx, fy > 0.

    ``shape``: the (H, W) of the images as read; when the entry gives the ``width`` and ``height``
    it was stated for and they differ, the intrinsics are rescaled with pixel centres kept
    (``u' = (u + 0.5) * W / W0 - 0.5``)."""
    import math

    if not isinstance(entry, dict):
        return None
    try:
        fx, fy, cx, cy = (float(entry[n]) for n in ("fx", "fy", "cx", "cy"))
        if shape is not None and entry.get("width") and entry.get("height"):
            sx, sy = shape[1] / float(entry["width"]), shape[0] / float(entry["height"])
            fx, fy, cx, cy = fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or not (fx > 0 and fy > 0):
        return None
    return fx, fy, cx, cy


def pinhole_or_error(entry, shape: tuple | None = None, *, where: str) -> tuple[float, float, float, float]:
    """:func:`pinhole_from_meta`, or :class:`InputError` (one line naming ``where``, e.g. the
    ``dataset.json``) for an entry that is not of that form."""
    pin = pinhole_from_meta(entry, shape)
    if pin is None:
        raise InputError(f"{where}: intrinsics must hold fx, fy, cx, cy in pixels, finite, fx and fy > 0; "
                         f"got {json.dumps(entry, default=str)}")
    return pin


def parse_intrinsics(text: str, *, name: str = "--intrinsics") -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` (pinhole intrinsics in pixels) -> four floats, fx and fy > 0, all finite."""
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise InputError(f"{name} {text!r}: expected four numbers fx,fy,cx,cy in pixels") from None
    if len(vals) != 4 or not all(np.isfinite(vals)):
        raise InputError(f"{name} {text!r}: expected four finite numbers fx,fy,cx,cy in pixels")
    fx, fy, cx, cy = vals
    if not (fx > 0 and fy > 0):
        raise InputError(f"{name} {text!r}: fx and fy must be > 0")
    return fx, fy, cx, cy
