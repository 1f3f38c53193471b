"""Prediction with the shipped (or a given) network: :class:`Predictor` and its helpers.

:class:`Predictor` returns a :class:`Prediction`: float32 HxW at the input's resolution,
**relative depth** (larger = farther, in [1e-4, 1], per-image scale) by default, **metric depth
in metres** when sparse ranges are given (least-squares scale and shift fitted to them,
:func:`uwprior.metrics.align_sparse`). The files ``uwdepth predict`` writes from it (npy, PNG,
16-bit mm PNG, JSON, PLY, video) are listed once in :mod:`uwdepth.cli.outputs`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwprior.errors import InputError


@dataclass
class Prediction:
    """depth: float32 HxW; kind: "relative" (larger = farther) or "metric" (metres)."""

    depth: np.ndarray
    kind: str
    info: dict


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


def parse_intrinsics(spec: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` in pixels -> floats (fx, fy > 0)."""
    try:
        fx, fy, cx, cy = (float(v) for v in spec.split(","))
    except ValueError:
        raise InputError(f"intrinsics {spec!r}: expected fx,fy,cx,cy in pixels") from None
    if not (fx > 0 and fy > 0):
        raise InputError(f"intrinsics {spec!r}: fx and fy must be > 0")
    return fx, fy, cx, cy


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
    A checkpoint written by ``uwdepth train-ssl`` is recognised and run through
    :func:`uwdepth.refine.ssl.load_depthnet`; its depth (1 / disparity, arbitrary scale) is divided
    by the frame's maximum so that it shares the [0, 1] relative range of the supervised models.
    """

    def __init__(self, path: str | os.PathLike | None = None, *, device: str = "cpu"):
        from .model import DEFAULT_WEIGHTS, load_model
        from .ssl import is_ssl_checkpoint, load_depthnet

        self.path = Path(path) if path is not None else DEFAULT_WEIGHTS
        self.ssl = load_depthnet(self.path) if path is not None and is_ssl_checkpoint(self.path) else None
        if self.ssl is None:
            self.model, self.preprocess = load_model(self.path, device=device)
        self.variant = "ssl-depthnet" if self.ssl is not None else self.model.config.variant

    def __call__(self, rgb: np.ndarray, *, sparse: np.ndarray | None = None,
                 sparse_shape: tuple | None = None) -> Prediction:
        if self.ssl is not None:
            depth = self.ssl(rgb)
            depth = (depth / max(float(depth.max()), 1e-12)).astype(np.float32)
        else:
            depth = self.model.infer(rgb)["depth"]
        info = {"model": self.path.name, "variant": self.variant}
        if sparse is None:
            return Prediction(depth, "relative", info)
        metric, fit = to_metric(depth, sparse, shape=sparse_shape)
        return Prediction(metric, "metric", {**info, "sparse_fit": fit})
