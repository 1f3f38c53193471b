"""Prediction with the shipped (or a given) network: :class:`Predictor` and its helpers.

:class:`Predictor` returns a :class:`Prediction`: float32 HxW at the input's resolution,
**relative depth** (larger = farther, in [1e-4, 1], per-image scale) by default, **metric depth
in metres** when sparse ranges are given (least-squares scale and shift fitted to them,
:func:`uwprior.metrics.align_sparse`). The files ``uwdepth predict`` writes from it (npy, PNG,
16-bit mm PNG, JSON, PLY, video) are listed once in :mod:`uwdepth.cli.outputs`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from uwprior.errors import InputError
from uwprior.result import DepthResult
from uwprior.io import parse_intrinsics  # noqa: F401  (one parser; re-exported for callers here)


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


def ply_writer(xyz: np.ndarray, colors: np.ndarray):
    """Writer (for :func:`uwprior.io.atomic_write_set`) of a binary little-endian PLY with float
    xyz and uchar rgb."""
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
    return w


def save_ply(path, xyz: np.ndarray, colors: np.ndarray, *, overwrite: bool = False) -> Path:
    """Binary little-endian PLY with float xyz and uchar rgb, atomically."""
    from uwprior.io import atomic_write

    return atomic_write(path, ply_writer(xyz, colors), overwrite=overwrite)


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
