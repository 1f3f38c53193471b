"""Prediction for images, folders and videos, with the files ``uwdepth predict`` writes.

Outputs per image ``<stem>`` (all written atomically; nothing is overwritten without
``overwrite``):

``<stem>_depth.npy``
    float32 HxW at the input's resolution. **Relative depth** (larger = farther, in [1e-4, 1],
    per-image scale) by default; **metric depth in metres** when sparse ranges are given
    (least-squares scale and shift fitted to them, :func:`uwprior.metrics.align_sparse`).
``<stem>_depth.png``
    Colourised, near = yellow, far = dark blue, with a colour bar. Fixed range: [0, 1] for
    relative depth, [vmin, vmax] metres (default 0-10 m) for metric depth, never per image.
``<stem>_depth_mm.png``
    Metric only: 16-bit PNG, millimetres, 0 = invalid.
``<stem>_depth.json``
    What the numbers mean: kind, unit, model, sparse fit.
``<stem>.ply``
    With ``intrinsics``: a coloured point cloud, X = (u - cx) z / fx, Y = (v - cy) z / fy, Z = z
    (depth along the optical axis; metres when metric, relative units otherwise).

A video gives ``<stem>_depth.mp4`` (colourised frames, the same fixed range in every frame, so
no flicker from per-frame colour ranges) and optionally ``<stem>_depth/<frame>.npy``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from uwprior.errors import InputError
from uwprior.result import DepthResult
from uwprior.io import parse_intrinsics  # noqa: F401  (one parser; re-exported for callers here)

#: colour range of relative depth PNGs: the network's whole output range
RELATIVE_RANGE = (0.0, 1.0)
#: default colour range of metric depth PNGs in metres (covers typical robot ranges in water)
METRIC_RANGE = (0.0, 10.0)


#: the prediction type of this module is the project's one depth result (depth, kind, info)
Prediction = DepthResult


def to_metric(depth: np.ndarray, sparse: np.ndarray, *, shape: tuple | None = None) -> tuple[np.ndarray, dict]:
    """Fix the metric scale of relative depth from sparse ranges.

    ``sparse``: (N, 3) ``row, col, depth_m`` in the pixel frame of ``shape`` (default: the depth's).
    Least-squares scale and shift, trimmed for outliers (:func:`uwprior.metrics.align_sparse`).
    A fit with scale <= 0 (the ranges contradict the predicted order) is refused.
    """
    from uwprior.metrics import align_sparse

    s, t, info = align_sparse(depth, sparse, shape=shape or depth.shape, shift=True)
    if not s > 0:
        raise InputError(f"sparse ranges give a non-positive scale ({s:.3g}): they contradict the "
                         "predicted depth order; check the CSV's row/col order")
    metric = np.clip(s * depth + t, 1e-3, None).astype(np.float32)
    return metric, {"scale": float(s), "shift": float(t), **info}


def point_cloud(depth: np.ndarray, rgb: np.ndarray, intrinsics, *, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Back-project depth (along the optical axis) with pinhole intrinsics -> (N, 3) xyz, (N, 3) uint8."""
    fx, fy, cx, cy = intrinsics
    h, w = depth.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride].astype(np.float32)
    z = depth[::stride, ::stride]
    ok = np.isfinite(z) & (z > 0)
    xyz = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=-1)[ok]
    col = np.clip(np.round(rgb[::stride, ::stride][ok] * 255), 0, 255).astype(np.uint8)
    return xyz.astype(np.float32), col


def save_ply(path, xyz: np.ndarray, colors: np.ndarray, *, overwrite: bool = False) -> Path:
    """Binary little-endian PLY with float xyz and uchar rgb, atomically."""
    from uwprior.io import atomic_write

    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {len(xyz)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    rec = np.empty(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                    ("r", "u1"), ("g", "u1"), ("b", "u1")])
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["r"], rec["g"], rec["b"] = colors[:, 0], colors[:, 1], colors[:, 2]

    def w(tmp):
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(rec.tobytes())
    return atomic_write(path, w, overwrite=overwrite)


def image_outputs(out: Path, stem: str, *, metric: bool, ply: bool) -> list[Path]:
    """The files written for one image (for the overwrite check before any work)."""
    names = [f"{stem}_depth.npy", f"{stem}_depth.png", f"{stem}_depth.json"]
    if metric:
        names.append(f"{stem}_depth_mm.png")
    if ply:
        names.append(f"{stem}.ply")
    return [out / n for n in names]


def write_image_outputs(out: Path, stem: str, rgb: np.ndarray, pred: Prediction, *,
                        vmin: float | None = None, vmax: float | None = None,
                        intrinsics=None, ply_stride: int = 1, overwrite: bool = False) -> list[Path]:
    """Write the files of one image (see module docstring); returns their paths."""
    from uwprior.io import save_depth_png16, save_image, save_json, save_npy
    from uwprior.viz import depth_png

    metric = pred.kind == "metric"
    lo, hi = METRIC_RANGE if metric else RELATIVE_RANGE
    lo = lo if vmin is None else float(vmin)
    hi = hi if vmax is None else float(vmax)
    label = "depth m" if metric else "relative\ndepth"
    paths = [save_npy(out / f"{stem}_depth.npy", pred.depth.astype(np.float32), overwrite=overwrite),
             save_image(out / f"{stem}_depth.png", depth_png(pred.depth, vmin=lo, vmax=hi, label=label),
                        overwrite=overwrite)]
    if metric:
        paths.append(save_depth_png16(out / f"{stem}_depth_mm.png", pred.depth, overwrite=overwrite))
    if intrinsics is not None:
        xyz, col = point_cloud(pred.depth, rgb, intrinsics, stride=ply_stride)
        paths.append(save_ply(out / f"{stem}.ply", xyz, col, overwrite=overwrite))
    meta = {"kind": pred.kind,
            "unit": "m" if metric else "relative (larger = farther, [1e-4, 1], per-image scale)",
            "npy": "float32 HxW depth along the optical axis (not disparity)",
            "png_range": [lo, hi], **pred.info}
    paths.append(save_json(out / f"{stem}_depth.json", meta, overwrite=overwrite))
    return paths


class Predictor:
    """A loaded model plus what ``predict`` needs around it.

    ``Predictor(path=None)`` loads the shipped default model (``uwdepth/refine/weights/fused.pt``).
    The file is read once, safely (:func:`uwdepth.refine.runs.read_checkpoint`, ``weights_only``:
    no code from the file runs), and its header's ``kind`` decides what it is. A checkpoint written
    by ``uwdepth train-ssl`` runs through :func:`uwdepth.refine.ssl.depthnet_from_checkpoint`; its
    depth (1 / disparity, arbitrary scale) is divided by the frame's maximum so that it shares the
    [0, 1] relative range of the supervised models.
    """

    def __init__(self, path: str | os.PathLike | None = None, *, device: str = "cpu"):
        from .model import DEFAULT_WEIGHTS, model_from_checkpoint
        from .runs import read_checkpoint
        from .ssl import CHECKPOINT_KIND, depthnet_from_checkpoint

        self.path = Path(path) if path is not None else DEFAULT_WEIGHTS
        ck = read_checkpoint(self.path)
        self.ssl = depthnet_from_checkpoint(ck) if ck["kind"] == CHECKPOINT_KIND else None
        if self.ssl is None:
            self.model, self.preprocess = model_from_checkpoint(ck, path=self.path, device=device)
        self.variant = "ssl-depthnet" if self.ssl is not None else self.model.config.variant

    def __call__(self, rgb: np.ndarray, *, sparse: np.ndarray | None = None,
                 sparse_shape: tuple | None = None) -> Prediction:
        if self.ssl is not None:
            depth = self.ssl(rgb).depth
            depth = (depth / max(float(depth.max()), 1e-12)).astype(np.float32)
        else:
            depth = self.model.infer(rgb).depth
        info = {"model": self.path.name, "variant": self.variant}
        if sparse is None:
            return Prediction(depth, "relative", info)
        metric, fit = to_metric(depth, sparse, shape=sparse_shape)
        return Prediction(metric, "metric", {**info, "sparse_fit": fit})


def predict_video(path: Path, out: Path, predictor: Predictor, *, vmin: float | None = None,
                  vmax: float | None = None, frames_npy: bool = False, overwrite: bool = False,
                  progress: bool = True) -> dict:
    """Depth video of a video file; frames already written survive a read error or early end.

    The colourised video uses one fixed range for every frame ([0, 1] relative). Frames are
    written to a temporary file that is renamed into place when reading stops for any reason
    (end, early end, decode error, Ctrl-C), so no frame already written is lost.
    """
    import cv2
    from tqdm import tqdm

    from uwprior.io import as_float_rgb, check_writable, save_npy
    from uwprior.viz import depth_png

    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: cannot open video (corrupt or unsupported codec)")
    ok, frame = cap.read()
    if not ok or frame is None:
        cap.release()
        raise InputError(f"{path}: video has no readable frames")
    expected = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    fps = float(cap.get(cv2.CAP_PROP_FPS) or 0) or 10.0
    final = out / f"{path.stem}_depth.mp4"
    frame_dir = out / f"{path.stem}_depth"
    check_writable([final] + ([frame_dir] if frames_npy else []), overwrite=overwrite)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".{path.stem}_depth.tmp.mp4"
    lo, hi = RELATIVE_RANGE
    lo = lo if vmin is None else vmin
    hi = hi if vmax is None else vmax
    writer = None
    n = 0
    error = None
    bar = tqdm(total=expected or None, desc=path.name, unit="frame", disable=not progress)
    try:
        while ok:
            rgb = as_float_rgb(frame[..., ::-1], name=f"{path} frame {n}")
            pred = predictor(rgb)
            vis = depth_png(pred.depth, vmin=lo, vmax=hi)
            if writer is None:
                writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps,
                                         (vis.shape[1], vis.shape[0]))
                if not writer.isOpened():
                    raise InputError(f"{final}: cannot create the output video (no mp4v encoder)")
            writer.write(np.ascontiguousarray(vis[..., ::-1]))
            if frames_npy:
                save_npy(frame_dir / f"{n:06d}.npy", pred.depth, overwrite=overwrite)
            n += 1
            bar.update(1)
            try:
                ok, frame = cap.read()
            except cv2.error as exc:  # a decode failure mid-stream ends the video here
                ok, error = False, str(exc)
    finally:
        bar.close()
        cap.release()
        if writer is not None:
            writer.release()
            if n > 0:
                os.replace(tmp, final)
        if tmp.exists():
            tmp.unlink()
    early = expected > 0 and n < expected
    return {"frames": n, "expected": expected, "ended_early": early or error is not None,
            "video": str(final), "error": error}
