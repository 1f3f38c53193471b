"""Self-supervised depth from monocular underwater video (Yang et al. 2022, Sec. 3).

Monodepth2-style view synthesis (DepthNet + PoseNet, min reprojection, auto-masking) with the
paper's underwater parts: CLAHE-enhanced images in the loss only ("Enh BP"), the Sobel gradient
constraint, edge-aware smoothness, and the depth / optical-flow consistency constraint with the
forward-backward occlusion mask (OpenCV DIS/Farneback flow instead of FlowNet2).

>>> from uwdepth.refine.ssl import load_depthnet                   # doctest: +SKIP
>>> depth_fn = load_depthnet("runs/ssl/model.pt")                  # doctest: +SKIP
>>> rel = depth_fn(rgb).depth   # float32 HxW relative depth, larger = farther, unknown scale

Modules: :mod:`.geometry` (Eq. 1), :mod:`.losses` (Eqs. 2-7), :mod:`.flow`, :mod:`.nets`,
:mod:`.data`, :mod:`.train` (Eq. 8 and the loop); the CLI is ``uwdepth train-ssl``.
:mod:`.adapt` fine-tunes the shipped supervised network on one video with the same objective
(``uwdepth adapt``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwprior.errors import InputError
from uwprior.result import DepthResult

from ..runs import read_checkpoint
from .nets import DepthNet, DepthNetConfig, ModelConfig, PoseNet, PoseNetConfig, disp_to_depth
from .train import CHECKPOINT_KIND, TrainConfig


class SSLDepth:
    """A trained DepthNet as a callable: RGB HxWx3 in [0, 1] -> :class:`~uwprior.result.DepthResult`.

    The frame is resized to the training size (area), run through DepthNet (after CLAHE when the
    model was trained with ``enh_fp``), and the depth (1 / scaled disparity) is resized back
    bilinearly. Output: relative depth, larger = farther, arbitrary scale (self-supervised
    monocular depth has no metric scale); align it to metres with median scaling or a sparse fit.
    """

    def __init__(self, depth_net: DepthNet, train_cfg: TrainConfig):
        self.net = depth_net.eval()
        self.cfg = train_cfg
        self.size = (train_cfg.height, train_cfg.width)

    @torch.inference_mode()
    def __call__(self, rgb: np.ndarray) -> DepthResult:
        from uwprior.io import as_float_rgb

        from .data import _resize, enhance

        rgb = as_float_rgb(rgb)
        h0, w0 = rgb.shape[:2]
        x = _resize(rgb, self.size)
        if self.cfg.enh_fp:
            x = enhance(x)
        t = torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None]
        depth = self.net.depth(t)
        depth = F.interpolate(depth, size=(h0, w0), mode="bilinear", align_corners=False)
        return DepthResult(depth[0, 0].numpy().astype(np.float32), "relative", {"variant": CHECKPOINT_KIND})


def load_depthnet(path: str | Path) -> SSLDepth:
    """Load ``model.pt`` / ``checkpoint.pt`` written by ``uwdepth train-ssl``.

    Returns a callable ``rgb (HxWx3 float [0, 1] or uint8) -> DepthResult`` (float32 HxW relative
    depth, larger = farther, arbitrary scale). Raises :class:`InputError` for a missing file or another checkpoint kind.
    """
    return depthnet_from_checkpoint(read_checkpoint(path, kinds=(CHECKPOINT_KIND,)))


def depthnet_from_checkpoint(ck: dict) -> SSLDepth:
    """The :class:`SSLDepth` of a checkpoint dict already read by
    :func:`uwdepth.refine.runs.read_checkpoint` (kind ``ssl-depthnet``)."""
    cfg = TrainConfig.from_dict(ck["config"]["train"])
    net = DepthNet(cfg.model.depth)
    net.load_state_dict(ck["depth_state"])
    return SSLDepth(net, cfg)


def is_ssl_checkpoint(path: str | Path) -> bool:
    """True if ``path`` is a checkpoint written by ``uwdepth train-ssl`` (read safely, with
    ``weights_only=True``; any unreadable or foreign file is simply not one)."""
    try:
        return read_checkpoint(path)["kind"] == CHECKPOINT_KIND
    except InputError:
        return False


__all__ = ["load_depthnet", "is_ssl_checkpoint", "SSLDepth", "DepthNet", "DepthNetConfig", "PoseNet",
           "PoseNetConfig", "ModelConfig", "TrainConfig", "disp_to_depth", "CHECKPOINT_KIND"]
