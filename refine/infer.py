"""Prediction with the shipped (or a given) network: :class:`Predictor` and its helpers.

:class:`Predictor` returns a :class:`Prediction`: float32 HxW at the input's resolution,
**relative depth** (larger = farther, in [1e-4, 1], per-image scale) by default, **metric depth
in metres** when sparse ranges are given (completed by its ``sparse_method``:
:func:`uwprior.completion.complete` or the learned :mod:`uwdepth.refine.completion`). The files ``uwdepth predict`` writes from it (npy, PNG,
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

#: How ``--sparse`` ranges become metric depth (:func:`uwprior.completion.complete`; ``learned``:
#: :mod:`uwdepth.refine.completion`). ``spline``, ``interp`` and ``learned`` do not run the
#: relative-depth network at all; ``local`` and ``affine`` use its output.
SPARSE_METHODS = ("spline", "learned", "local", "affine", "interp")
#: the best measured method (README "Metric depth from sparse ranges", bench/bench_sparse.py)
DEFAULT_SPARSE_METHOD = "spline"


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


#: what a PLY's points mean, by the depth's kind (written as ``comment`` lines of its header)
PLY_UNITS = {"metric": "metres (metric depth)",
             "relative": "relative depth units, those of the npy (not metres; larger z = farther)"}


def ply_comments(kind: str) -> list[str]:
    """The ``comment`` lines of a point cloud's PLY header: units, axes, relative or metric."""
    if kind not in PLY_UNITS:
        raise ValueError(f"kind must be one of {', '.join(PLY_UNITS)}, got {kind!r}")
    return [f"uwdepth point cloud, {kind} depth",
            f"units: {PLY_UNITS[kind]}",
            "axes: camera frame, x right, y down, z forward (depth along the optical axis, not range)",
            "x = (u - cx) z / fx, y = (v - cy) z / fy, pixel (row i, col j) centred at (u, v) = (j, i)"]


def ply_writer(xyz: np.ndarray, colors: np.ndarray, *, kind: str):
    """Writer (for :func:`uwprior.io.atomic_write_set`) of a binary little-endian PLY with float
    xyz and uchar rgb; ``kind`` (``"metric"``: metres, or ``"relative"``) is stated in the
    header's ``comment`` lines with the axes (:func:`ply_comments`)."""
    comments = "".join(f"comment {c}\n" for c in ply_comments(kind))
    header = ("ply\nformat binary_little_endian 1.0\n" + comments +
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


def save_ply(path, xyz: np.ndarray, colors: np.ndarray, *, kind: str, overwrite: bool = False) -> Path:
    """Binary little-endian PLY with float xyz and uchar rgb, atomically; ``kind`` as in
    :func:`ply_writer`."""
    from uwprior.io import atomic_write

    return atomic_write(path, ply_writer(xyz, colors, kind=kind), overwrite=overwrite)


class Predictor:
    """A loaded model plus what ``predict`` needs around it.

    ``Predictor(path=None)`` loads the shipped default model (``uwdepth/refine/weights/fused.pt``).
    The file is read once, safely (:func:`uwdepth.refine.runs.read_checkpoint`, ``weights_only``:
    no code from the file runs), and its header's ``kind`` decides what it is. A checkpoint written
    by ``uwdepth train-ssl`` runs through :func:`uwdepth.refine.ssl.depthnet_from_checkpoint`; its
    depth (1 / disparity, arbitrary scale) is divided by the frame's maximum so that it shares the
    [0, 1] relative range of the supervised models. A sparse-completion checkpoint (kind
    ``completion``, ``weights/sparse.pt``) is refused with :class:`InputError`: it is no depth
    network, and runs as ``sparse_method="learned"``.

    ``flip_tta=True``: horizontal-flip test-time averaging of the relative depth (the network sees
    the image and its mirror image; :meth:`DepthNet.infer` ``flip``); off by default.
    """

    def __init__(self, path: str | os.PathLike | None = None, *, device: str = "cpu",
                 sparse_method: str = DEFAULT_SPARSE_METHOD, completion: str | os.PathLike | None = None,
                 flip_tta: bool = False):
        from .model import DEFAULT_WEIGHTS, model_from_checkpoint
        from .runs import read_checkpoint
        from .ssl import CHECKPOINT_KIND, depthnet_from_checkpoint

        self.path = Path(path) if path is not None else DEFAULT_WEIGHTS
        self.given = path is not None  # a user's file: its path goes into the JSON (two runs' model.pt differ)
        ck = read_checkpoint(self.path)
        if ck["kind"] == "completion":
            raise InputError(f"{self.path}: a sparse-completion checkpoint (metric depth from known ranges), "
                             "not a depth network: it runs as uwdepth predict --sparse CSV --sparse-method learned; "
                             "--model takes a depth network (a shipped fused/rgb/prior.pt or a RUN/model.pt)")
        try:
            self.ssl = depthnet_from_checkpoint(ck) if ck["kind"] == CHECKPOINT_KIND else None
        except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
            lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()] or [type(exc).__name__]
            raise InputError(f"{self.path}: invalid train-ssl checkpoint ({lines[-1][:200]})") from None
        if self.ssl is not None and "optim_state" in ck:  # train-ssl's resume file, not its model.pt
            import warnings

            warnings.warn(f"{self.path}: a train-ssl resume checkpoint (its BatchNorm statistics track the last "
                          f"few batches only); {self.path.with_name('model.pt')} holds the network to predict "
                          "with (BatchNorm recomputed)", stacklevel=2)
        if self.ssl is None:
            self.model, self.preprocess = model_from_checkpoint(ck, path=self.path, device=device)
        self.variant = "ssl-depthnet" if self.ssl is not None else self.model.config.variant
        if sparse_method not in SPARSE_METHODS:
            raise InputError(f"unknown sparse method {sparse_method!r}; choose from {', '.join(SPARSE_METHODS)}")
        self.sparse_method = sparse_method
        self.flip_tta = bool(flip_tta)
        self._completion_path = completion
        self._completion = None

    def relative(self, rgb: np.ndarray) -> np.ndarray:
        """Relative depth (larger = farther, [0, 1]) of the loaded network at the input's size."""
        if self.ssl is not None:
            depth = self.ssl(rgb).depth
            if self.flip_tta:
                depth = 0.5 * (depth + self.ssl(np.ascontiguousarray(rgb[:, ::-1])).depth[:, ::-1])
            depth = (depth / max(float(depth.max()), 1e-12)).astype(np.float32)
        else:
            depth = self.model.infer(rgb, flip=self.flip_tta).depth
        return depth

    def __call__(self, rgb: np.ndarray, *, sparse: np.ndarray | None = None,
                 sparse_shape: tuple | None = None, name: str = "sparse points") -> Prediction:
        """Relative depth, or metric depth (metres) when ``sparse`` ranges are given.

        ``sparse``: (N, 3) ``row, col, depth_m`` at full-resolution pixel coordinates of ``rgb``
        (or of ``sparse_shape``, rescaled with pixel-centre alignment); completed by
        ``self.sparse_method``.
        """
        from uwprior.completion import complete
        from uwprior.io import as_float_rgb

        rgb = as_float_rgb(rgb)
        info = {"model": self.path.name, **({"model_path": str(self.path)} if self.given else {}),
                "variant": self.variant, **({"flip_tta": True} if self.flip_tta else {})}
        if sparse is None:
            return Prediction(self.relative(rgb), "relative", info)
        pts = np.array(sparse, dtype=np.float64, copy=True)
        h, w = rgb.shape[:2]
        if sparse_shape is not None and tuple(sparse_shape) != (h, w) and pts.ndim == 2 and pts.shape[1:] == (3,):
            pts[:, 0] = (pts[:, 0] + 0.5) * h / sparse_shape[0] - 0.5
            pts[:, 1] = (pts[:, 1] + 0.5) * w / sparse_shape[1] - 0.5
        method = self.sparse_method
        if method == "learned":
            from .completion import load_completion

            if self._completion is None:
                self._completion = load_completion(self._completion_path)
            out = self._completion.infer(rgb, pts, name=name)
            name_ = Path(self._completion_path).name if self._completion_path else "sparse.pt"
            return Prediction(out["depth"], "metric",
                              {"completion": "learned", "completion_model": name_, **out["info"]})
        if method in ("spline", "interp"):
            res = complete(pts, (h, w), method=method, name=name)
            return Prediction(res.depth, "metric", {"completion": method, **res.info})
        res = complete(pts, (h, w), relative=self.relative(rgb), method=method, name=name)
        return Prediction(res.depth, "metric", {**info, "completion": method, **res.info})
