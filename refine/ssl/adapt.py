"""Adapt the shipped supervised network to one user's video without ground truth (``uwdepth adapt``).

The supervised two-encoder network of :mod:`uwdepth.refine.model` (RGB + AIS prior, FusionMamba
fusion, decoder, adaptive bins; ULAD-Depth, Sec. III-B) is fine-tuned as a whole on the user's
frames with the self-supervised objective of Yang et al. 2022 (Eq. 8:
:func:`uwdepth.refine.ssl.train.view_synthesis_losses`, photometric on CLAHE-enhanced targets,
depth/flow consistency with the occlusion mask, Sobel gradient term, edge-aware smoothness), with a
PoseNet (:class:`uwdepth.refine.ssl.nets.PoseNet`) trained alongside, plus a keep-close term that
ties it to the frozen starting network's own predictions, so that where the video says nothing
(texture-less water, static frames) it stays what it was.

Depth for the warp
    The network outputs *relative* depth in [1e-4, 1] (larger = farther; trained against ground
    truth divided by its per-image maximum), while view synthesis needs depth in the units of
    PoseNet's translation. Each target frame's depth is divided by its own median before warping
    (``D_w = D / median(D)``, not detached: the unit of translation is "the target frame's median
    depth"). Every term of Eq. 8 is then invariant to the scale of ``D``, so PoseNet carries the
    frame-to-frame scale (monocular video has no other) and the objective shapes the depth map
    only; no learnable scale is needed. The overall scale is held by the keep-close term.

Keep-close term
    ``keep_close * mean |Delta - median(Delta)| + max(KEEP_SCALE, keep_close) * |median(Delta)|`` per image, with
    ``Delta = log D - log D_ref`` and ``D_ref`` the frozen starting network's depth of the same
    frame: the first part is the median-scaled shape difference (mean absolute log ratio after a
    per-image median scale), weighted by the option ``keep_close``; the second holds the scale
    itself (which view synthesis cannot see) with weight ``max(KEEP_SCALE, keep_close)``.

Geometry term (``geometry > 0``, ``uwdepth adapt --geometry W``)
    Before the optimisation, each target frame t gets the depth the video's own two-view geometry
    determines: the essential matrix of its forward-backward consistent DIS flow to frames
    t - ``geometry_gap`` and t + ``geometry_gap``, then triangulation
    (:func:`uwprior.temporal.triangulated_depth`; relative, NaN where the rays meet at too small an
    angle, reproject badly or the two pairs disagree). The term ``geometry * mean |Delta -
    median Delta|`` with ``Delta = log D - log Z`` on the determined pixels (:func:`geometry_loss`,
    the keep-close shape distance towards the geometry) is added to the objective. Unlike view
    synthesis it does not go through the camera motion of every step nor through the photometric
    error of turbid water: it tells the network directly what the frames' parallax says. Where the
    video says nothing (no parallax, open water) there is no target and the keep-close term holds;
    a video whose targets determine less than :data:`GEOMETRY_MIN_VIDEO_COVER` of its pixels gets
    no geometry term at all (poor flow or motion: the few frames that pass the checks are poor
    too). ``geometry_parallax > 0`` weighs each pixel by its parallax (measured, not better; off).

Weight averaging (``average``, ``uwdepth adapt --average DECAY``)
    ``model.pt`` holds an exponential moving average of the network's weights over the steps
    (decay :data:`DEFAULT_AVERAGE`, a horizon of about 10 steps; Polyak averaging), not the last
    step's weights (those are in ``checkpoint.pt``). Adam moves every weight by about one learning
    rate per step whatever the size of the loss, so where a stiff term such as a large keep-close
    weight dominates, the weights jitter around their optimum by about that much instead of
    settling; the average cancels most of the jitter and lags a steady drift by ~10 steps. The
    average is :func:`uwdepth.refine.train.ema_model`'s, the one ``uwdepth train --ema`` keeps.

Other choices
    The network runs in eval mode throughout (BatchNorm statistics of the shipped model frozen:
    batches of a few frames of one video would overwrite them), gradients still reach every
    weight. For the first ``pose_warmup`` steps only PoseNet trains, against the frozen network's
    depth (so that a random PoseNet does not push the depth network around). No augmentation
    (the AIS prior is computed once per frame).

The result is a ``refine-depthnet`` checkpoint (:func:`uwdepth.refine.model.save_checkpoint`), so
``uwdepth predict --model RUN/model.pt`` runs it like the shipped model.
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from uwprior.errors import InputError

from ..runs import RunFolder, learning_rate
from .losses import ALPHA
from .nets import PoseNet, PoseNetConfig
from .train import LossTerms, _batch_indices, network_input, predict_poses, view_synthesis_losses

#: where the starting network comes from by default: the shipped fused model
DEFAULT_BASE = "shipped:fused"
#: the adaptation size must be a multiple of this (the supervised network's decoder and bins head
#: need 1/4 and 1/8 resolution maps of whole pixels; its own input size, 240x320, is one)
SIZE_MULTIPLE = 8
#: least weight of the scale part of the keep-close term, whatever ``keep_close`` is: view synthesis
#: on median-scaled depth cannot see the scale, so holding it costs nothing, and without it the
#: output's scale wanders in its bounded [1e-4, 1] range (measured with no keep-close term at all:
#: median log ratio to the shipped depth -0.6 to -1.0 after 25 steps on a 240x320 canyon sequence,
#: bench/bench_adapt.py smoke run)
KEEP_SCALE = 1.0
#: below this |log ratio| (1 % in depth) the keep-close distance is quadratic (:func:`keep_close_terms`)
KEEP_EPS = 0.01
#: default keep-close weight: the view-synthesis terms are ~0.1-0.3 per pixel, so 1 lets a change of
#: log depth by 0.1 (10 %) stand where it lowers them by 0.1 or more. 0.1 before: with the network
#: with coordinate inputs it lost 0.069 Pearson on the wall sequence of bench/bench_adapt.py (seed
#: 501), beyond the -0.02 the issue allows; 1 kept all three of its sequences within +-0.005
#: (chosen on those same sequences, the only ones measured: docs/adaptation-experiments.md)
DEFAULT_KEEP_CLOSE = 1.0
#: decay of the moving average of the network weights that ``model.pt`` holds (module notes, "Weight
#: averaging"; 0: the last step's weights, as before). 0.9 from the 6-frame 64x96 sequence of
#: tests/test_adapt.py, 40 steps at the default lr, keep-close 1000 (one thread): the held run's
#: shape / scale drift from the shipped predictions 0.0053 / 0.0208 with the last step's weights,
#: 0.0029 / 0.0051 (decay 0.8), 0.0022 / 0.0024 (0.9), 0.0016 / 0.0026 (0.95); without the term
#: (keep-close 0) the shape moves 0.031 / 0.029 / 0.026 / 0.020, the lag of the average
DEFAULT_AVERAGE = 0.9
#: where the camera motion of each triplet comes from: "posenet" (Yang et al. 2022, trained
#: alongside) or "pnp" (:func:`pnp_motion`: PnP of the current depth against the optical flow,
#: recomputed every step, no PoseNet)
POSE_SOURCES = ("posenet", "pnp")
#: default weight of the geometry term (:func:`geometry_loss`): 0, off (opt-in). The weight it is
#: best used with, 10, was chosen on the seed-600 tuning sequences (bench/bench_adapt.py, 5 minutes,
#: PoseNet: 3 / 10 / 30 gave lateral canyon 0.813 / 0.899 / 0.868, shipped 0.705); on the reported
#: sequences (seeds 500-502) it gained on the lateral wall (+0.047) but lost Pearson on both
#: canyons (-0.024 forward, -0.048 lateral), beyond the -0.02 a default may cost: docs/adaptation-experiments.md
DEFAULT_GEOMETRY = 0.0
#: frames between a target and each of the two frames its triangulated depth comes from
#: (:func:`uwprior.temporal.triangulated_depth` of frame t against t - gap and t + gap). 2 from a
#: first look at one pair per frame on the lateral seed-501 sequences (the wall among them is also
#: reported): Pearson against the rendered depth wall / canyon / rocks 0.985 / 0.919 / 0.912 with
#: frames 1 apart, 0.982 / 0.968 / 0.962 with 2 (more parallax, fewer consistent pixels)
GEOMETRY_GAP = 2
#: a target frame's triangulated depth joins the geometry term only where it covers at least this
#: fraction of the frame
GEOMETRY_MIN_COVER = 0.02
#: with ``P > 0`` each triangulated pixel's weight in the geometry term is
#: ``theta / sqrt(theta^2 + P^2)``, theta its parallax (:func:`uwprior.temporal.triangulated_depth`
#: ``return_parallax``): 1 / (the error of its log depth), up to a constant, for an error
#: ``sqrt((a / theta)^2 + b^2)``. On the 18 tuning sequences (seeds 600-602, 610-621, forward and
#: lateral; frames t -+ 2; every pixel against the rendered depth) the median |log Z - log z| per
#: octile of parallax fell from 0.090 (0.5-1.4 deg) to 0.042, 0.034, 0.027, 0.022, 0.019 (to
#: 6.2 deg) as 0.08-0.09 / theta, then stayed at 0.017-0.018 (6.2-20 deg): a = 0.085 (theta in
#: degrees), b = 0.017, P = a / b = 5 (bench/bench_geometry_parallax.py). Default 0 (every pixel
#: alike): adapting with --geometry 10 and P = 5 against P = 0 (bench/bench_adapt.py --minutes 5 --threads 1, seeds 610-615, the two side by
#: side) gave Pearson forward canyon / wall / rocks 0.924 / 0.911 / 0.906 against 0.952 / 0.914 /
#: 0.901, lateral 0.735 / 0.952 / 0.976 against 0.802 / 0.961 / 0.980: worse on 5 of 6
GEOMETRY_PARALLAX = 0.0
#: a video's geometry targets are used only where they determine at least this fraction of all its
#: target frames' pixels (frames without targets count as none): where the flow or the motion is
#: poor most frames fail the checks, and the few that pass are poor too. 0.25 from the 16 tuning
#: sequences of seeds 600-602 and 610-619 (the cover as adapt computes it): 0.135 forward rocks 612
#: (--geometry 10 lost 0.043 Pearson there; bench/bench_video_geometry.py: its targets' Pearson
#: against the rendered depth 0.691, the network's 0.928), 0.233 lateral canyon 619 (+0.002; 0.590
#: vs 0.891), then 0.304 forward wall 611 (+0.035), 0.345 forward canyon 616 (+0.090), the rest
#: 0.45-0.90
GEOMETRY_MIN_VIDEO_COVER = 0.25
#: with ``Q < 1`` each target frame's triangulated pixels beyond the ``Q``-quantile of its own
#: triangulated depth leave the geometry term (1: none leave; default). In the farthest quartile
#: of the rendered depth the targets are too near on five of six lateral videos (5-25 %; docs/adaptation-experiments.md,
#: "Where the far targets go wrong", bench/bench_video_geometry.py third table) while the nearer
#: three quartiles are 2-5x more accurate than the network. Measured at 0.75 on the lateral
#: tuning videos (bench/bench_adapt.py --minutes 5 --seed 613 --mode lateral, --geometry 10, side
#: by side with all targets): canyon / wall / rocks 0.747 / 0.955 / 0.970 against 0.819 / 0.963 /
#: 0.982, worse on all three: off
GEOMETRY_FAR = 1.0
#: what the geometry term asks of the network: ``"shape"`` (:func:`geometry_loss`: its log depth
#: equal to the targets' up to a scale; default) or ``"order"`` (:func:`geometry_order_loss`: only
#: the depth order of pixel pairs whose targets differ by more than :data:`GEOMETRY_ORDER_RATIO`,
#: which a monotone bias of the far targets -- "Where the far targets go wrong" -- leaves intact).
#: Measured with --geometry 10 on the reported lateral videos (bench/bench_adapt.py --minutes 10
#: --mode lateral, seeds 500-502): canyon / wall / rocks Pearson 0.855 / 0.922 / 0.972 against
#: 0.844 / 0.953 / 0.944 for "shape" (shipped 0.902 / 0.898 / 0.969): the canyon loses as much, the
#: wall gains half as much; "shape" stays the default
GEOMETRY_MODES = ("shape", "order")
#: default of ``AdaptConfig.geometry_mode`` (and of ``uwdepth adapt --geometry-mode``)
GEOMETRY_MODE = "shape"
#: pixel pairs of one image in :func:`geometry_order_loss`, drawn anew every step
GEOMETRY_ORDER_PAIRS = 4096
#: a pair counts only where its two targets differ by more than this ratio (log 1.1: the targets'
#: median |log error| is 0.01-0.06 on the three nearer quartiles, docs/adaptation-experiments.md, "Where the far targets go wrong")
GEOMETRY_ORDER_RATIO = 0.1
#: softness of the order hinge, in log depth (:func:`geometry_order_loss`)
GEOMETRY_ORDER_SOFT = 0.02
#: DIS preset of the flow the geometry targets are triangulated from (uwprior.metrics.DIS_PRESETS):
#: ``full`` (down to full resolution) made the farthest quartile of the targets less biased on 8
#: of the 9 tuning sequences of bench/bench_video_geometry.py --flow dis-full (docs/adaptation-experiments.md, "Where the
#: far targets go wrong"), but adapting with it did not gain (docs/adaptation-experiments.md, "A finer optical flow for the
#: targets"), so ``medium`` (under a third of the flow time) stays the default
GEOMETRY_FLOW = "medium"


@dataclass
class AdaptConfig:
    """Everything that defines an adaptation run (stored in its checkpoints).

    Loss fields as in :class:`uwdepth.refine.ssl.train.TrainConfig` (defaults: train-ssl's, i.e.
    lambda_s = 1e-3, lambda_c = 0.05, lambda_g = 1). ``height``/``width``: the size of the
    adaptation (None: the base network's ``input_size``, which is what ``predict`` runs at).
    ``lr`` is for the depth network (the shipped model was trained with peak 5e-4), ``pose_lr``
    for PoseNet (Yang et al. 2022: 1e-4). The depth network's lr rises linearly over its first
    ``lr_warmup`` steps (after the ``pose_warmup`` steps): Adam's first steps move every weight by
    about the full lr whatever the gradient's size, and one such step of the shipped network at
    lr 1e-4 moved its depth by 6 % in shape and 13 % in scale (a 64x96 rendered sequence).
    ``base``: ``"shipped:NAME"`` or a refine checkpoint path. ``geometry``: weight of the
    geometry term (:func:`geometry_loss`; 0: off, the objective of the versions before), ``geometry_gap``: its frame gap,
    ``geometry_parallax``: the parallax (degrees) below which a pixel's weight in it falls
    (:data:`GEOMETRY_PARALLAX`; 0: all alike), ``geometry_far``: the quantile of each frame's
    triangulated depth beyond which its targets are dropped (:data:`GEOMETRY_FAR`; 1: none),
    ``geometry_flow``: the DIS preset of the flow the targets are triangulated from
    (:data:`uwprior.metrics.DIS_PRESETS`, :data:`GEOMETRY_FLOW`); ``geometry_mode``: ``"shape"``
    (:func:`geometry_loss`) or ``"order"`` (:func:`geometry_order_loss`), :data:`GEOMETRY_MODES`.
    ``average``: decay of the moving average of the weights saved as ``model.pt``
    (:data:`DEFAULT_AVERAGE`; 0: the last step's weights).
    """

    height: int | None = None
    width: int | None = None
    batch_size: int = 4
    steps: int = 1000
    lr: float = 5e-5
    pose_lr: float = 1e-4
    lr_schedule: str = "constant"
    seed: int = 0
    stride: int = 1
    keep_close: float = DEFAULT_KEEP_CLOSE
    pose_warmup: int = 50
    lr_warmup: int = 20
    enh_bp: bool = True
    consistency: bool = True
    camera_space: bool = True
    gradient: bool = True
    occlusion: bool | None = None
    auto_mask: bool = True
    alpha: float = ALPHA
    lambda_s: float = 1e-3
    lambda_c: float = 0.05
    lambda_g: float = 1.0
    flow_method: str = "dis"
    flow_th: float = 1.0
    photo_th: float = 0.1
    save_every: int = 100
    base: str = DEFAULT_BASE
    poses: str = "posenet"
    geometry: float = DEFAULT_GEOMETRY
    geometry_gap: int = GEOMETRY_GAP
    geometry_parallax: float = GEOMETRY_PARALLAX
    geometry_far: float = GEOMETRY_FAR
    geometry_flow: str = GEOMETRY_FLOW
    geometry_mode: str = GEOMETRY_MODE
    average: float = DEFAULT_AVERAGE

    def __post_init__(self):
        if self.occlusion is None:
            self.occlusion = self.consistency
        if (self.height is None) != (self.width is None):
            raise InputError("give both height and width of the adaptation size, or neither")
        if self.height is not None and (self.height % SIZE_MULTIPLE or self.width % SIZE_MULTIPLE
                                        or min(self.height, self.width) < 32):
            raise InputError(f"--size must be multiples of {SIZE_MULTIPLE} and >= 32, "
                             f"got {self.height}x{self.width}")
        if self.batch_size < 1 or self.steps < 1 or self.lr <= 0 or self.pose_lr <= 0:
            raise InputError("batch size, steps and learning rates must be positive")
        if self.keep_close < 0 or self.pose_warmup < 0 or self.lr_warmup < 0:
            raise InputError("--keep-close, --pose-warmup and --lr-warmup must be >= 0")
        if not 0 <= self.average < 1:
            raise InputError(f"--average must be in [0, 1), got {self.average:g}")
        if self.geometry < 0 or self.geometry_gap < 1 or self.geometry_parallax < 0:
            raise InputError("--geometry and --geometry-parallax must be >= 0 and --geometry-gap >= 1")
        if not 0 < self.geometry_far <= 1:
            raise InputError(f"--geometry-far must be in (0, 1], got {self.geometry_far:g}")
        from uwprior.metrics import DIS_PRESETS

        if self.geometry_flow not in DIS_PRESETS:
            raise InputError(f"--geometry-flow {self.geometry_flow!r}: choose from {', '.join(DIS_PRESETS)}")
        if self.geometry_mode not in GEOMETRY_MODES:
            raise InputError(f"--geometry-mode {self.geometry_mode!r}: choose from {', '.join(GEOMETRY_MODES)}")
        if self.poses not in POSE_SOURCES:
            raise InputError(f"--poses {self.poses!r}: choose from {', '.join(POSE_SOURCES)}")
        if self.lr_schedule not in ("constant", "step", "cosine"):
            raise InputError(f"lr schedule {self.lr_schedule!r}: choose from constant, step, cosine")

    def to_dict(self) -> dict:
        return asdict(self)


def base_path(source: str) -> Path:
    """The checkpoint file of ``"shipped:NAME"`` (``refine/weights``) or a path."""
    from ..model import WEIGHTS_DIR

    source = str(source)
    return WEIGHTS_DIR / f"{source[8:]}.pt" if source.startswith("shipped:") else Path(source)


def load_base(source: str = DEFAULT_BASE):
    """The starting supervised network (eval mode) of ``source``; :class:`InputError` if unusable."""
    from ..model import load_model

    model, _ = load_model(base_path(source))
    return model.eval()


def network_depth(model, rgb: torch.Tensor, prior: torch.Tensor | None) -> torch.Tensor:
    """The supervised network's relative depth (B, 1, H, W) in [min_depth, max_depth], larger = farther."""
    c = model.config
    return model(rgb if c.uses_rgb else None, prior if c.uses_prior else None)["depth"]


def median_scaled(depth: torch.Tensor) -> torch.Tensor:
    """``depth / median(depth)`` per image (B, 1, H, W): the depth the warp uses (see module notes)."""
    med = depth.flatten(1).median(1).values.clamp(min=1e-12)
    return depth / med.view(-1, 1, 1, 1)


def pnp_motion(warp_depth: torch.Tensor, batch: dict) -> tuple[list[torch.Tensor], torch.Tensor]:
    """T_{t->prev}, T_{t->next} (B, 4, 4) from the target's depth and the batch's optical flow, by PnP.

    For each target frame, its pixels' 3-D points from ``warp_depth`` (B, 1, H, W; the
    median-scaled depth the warp uses, so the translation comes in its unit) and where the
    forward-backward consistent flow (``batch["flow"]``, ``batch["mask"]``) says they land in each
    source frame give the camera motion (:func:`uwprior.temporal.forward_pose`: EPnP in RANSAC,
    then Levenberg-Marquardt). No gradient. Also returns ``ok`` (B,) bool: False where either
    pair had too few consistent pixels or inliers (its motions are then the identity).
    """
    from uwprior.temporal import forward_pose

    d = warp_depth.detach().double().numpy()[:, 0]
    flow = batch["flow"].numpy()
    mask = batch["mask"].numpy()[:, :, 0]
    K = batch["K"].double().numpy()
    h, w = d.shape[1:]
    jj, ii = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    out = [np.tile(np.eye(4), (len(d), 1, 1)) for _ in range(2)]
    ok = np.ones(len(d), bool)
    for b in range(len(d)):
        for s in range(2):
            res = forward_pose(d[b], jj + flow[b, s, 0], ii + flow[b, s, 1], mask[b, s], K[b])
            if res is None:  # this triplet is out: the other pair need not be solved
                ok[b] = False
                break
            out[s][b, :3, :3], out[s][b, :3, 3] = res[0], res[1]
    for m in out:
        m[~ok] = np.eye(4)
    return [torch.from_numpy(m).float() for m in out], torch.from_numpy(ok)


def keep_close_terms(depth: torch.Tensor, depth_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(shape, scale) distance of ``depth`` to ``depth_ref``, each averaged over the batch.

    With ``Delta = log D - log D_ref`` per image: shape = ``mean |Delta - median Delta|`` (the mean
    absolute log ratio after a per-image median scale), scale = ``|median Delta|``. Both are 0 when
    ``depth`` equals ``depth_ref``. ``|.|`` is smoothed below :data:`KEEP_EPS` (1 % in depth): a
    plain absolute value has a gradient of full size however close the network is, and Adam
    (which normalises step sizes) then keeps the weights jittering around the reference by about
    one learning rate per step instead of settling.
    """
    delta = (torch.log(depth.clamp(min=1e-6)) - torch.log(depth_ref.clamp(min=1e-6))).flatten(1)
    med = delta.median(1, keepdim=True).values
    return _soft_abs(delta - med).mean(1).mean(), _soft_abs(med).mean()


def _soft_abs(x: torch.Tensor) -> torch.Tensor:
    """``|x|`` for ``|x| >> KEEP_EPS``, ``x^2 / (2 KEEP_EPS)`` near 0 (Charbonnier, shifted to 0 at 0)."""
    return torch.sqrt(x * x + KEEP_EPS ** 2) - KEEP_EPS


def keep_close_loss(depth: torch.Tensor, depth_ref: torch.Tensor) -> torch.Tensor:
    """Shape + scale distance of :func:`keep_close_terms` (about ``mean |log D - log D_ref|``)."""
    shape, scale = keep_close_terms(depth, depth_ref)
    return shape + scale


def _weighted_median(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """The lower weighted median of 1-D ``x`` with weights ``w`` > 0 (the plain median when all equal)."""
    order = torch.argsort(x)
    cw = torch.cumsum(w[order], 0)
    i = int(torch.searchsorted(cw, 0.5 * cw[-1]).clamp(max=len(x) - 1))
    return x[order[i]]


def geometry_loss(depth: torch.Tensor, geo: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Shape distance of ``depth`` to the video's triangulated depth ``geo``, pixels weighted by ``weight``.

    Per image, on its pixels of ``weight > 0`` (a bool mask weighs them alike), the weighted mean
    of ``|Delta - median_w Delta|`` with ``Delta = log D - log Z`` (Z:
    :func:`uwprior.temporal.triangulated_depth`, known up to scale; ``median_w`` the weighted
    median): the keep-close term's shape distance (:func:`keep_close_terms`), towards the geometry
    instead of the starting network, each pixel counted by how well its depth is determined
    (:func:`geometry_targets`). Images with a determined fraction below
    :data:`GEOMETRY_MIN_COVER` are left out; the mean over the rest (0 when none).
    """
    total, n = depth.new_zeros(()), 0
    for d, z, w in zip(depth, geo, weight):
        w = w.to(depth.dtype)
        m = w > 0
        if m.float().mean() < GEOMETRY_MIN_COVER:
            continue
        w = w[m]
        delta = torch.log(d[m].clamp(min=1e-6)) - torch.log(z[m].clamp(min=1e-6))
        med = _weighted_median(delta.detach(), w) if bool((w != w[0]).any()) else delta.median()
        total = total + (w * _soft_abs(delta - med)).sum() / w.sum()
        n += 1
    return total / max(n, 1)


def geometry_order_loss(depth: torch.Tensor, geo: torch.Tensor, weight: torch.Tensor, *,
                        pairs: int = GEOMETRY_ORDER_PAIRS, ratio: float = GEOMETRY_ORDER_RATIO,
                        soft: float = GEOMETRY_ORDER_SOFT, generator: torch.Generator | None = None
                        ) -> torch.Tensor:
    """Ordinal distance of ``depth`` to the triangulated depth ``geo``: how often, and by how much, pixel pairs are in the wrong order.

    Per image, ``pairs`` random pairs (i, j) of its pixels of ``weight > 0``; a pair counts where
    ``|log Z_i - log Z_j| > log(1 + ratio)``, with ``s = sign(log Z_i - log Z_j)``, as
    ``w_i w_j soft * softplus(-s (log D_i - log D_j) / soft)``: about ``|log D_i - log D_j|``
    where D orders the pair against the targets, near 0 where it agrees by more than ``soft``
    (the ranking loss of relative-depth supervision, with a soft hinge at 0). Unlike
    :func:`geometry_loss` it asks nothing of the depth's spacing, only of its order, so a
    monotone bias of the targets (far ones too near) does not pull the network. Images with a
    determined fraction below :data:`GEOMETRY_MIN_COVER`, or without a counted pair, are left out;
    the weighted mean over the counted pairs of the rest, averaged over images (0 when none).
    """
    total, n = depth.new_zeros(()), 0
    thr = float(np.log1p(ratio))
    for d, z, w in zip(depth, geo, weight):
        m = (w > 0).reshape(-1)
        if m.float().mean() < GEOMETRY_MIN_COVER:
            continue
        idx = torch.nonzero(m).squeeze(1)
        i = idx[torch.randint(len(idx), (pairs,), generator=generator)]
        j = idx[torch.randint(len(idx), (pairs,), generator=generator)]
        lz = torch.log(z.reshape(-1).clamp(min=1e-6))
        dz = lz[i] - lz[j]
        keep = dz.abs() > thr
        if not bool(keep.any()):
            continue
        ld = torch.log(d.reshape(-1).clamp(min=1e-6))
        sgn = torch.sign(dz[keep])
        wf = w.reshape(-1).to(depth.dtype)
        ww = (wf[i] * wf[j])[keep]
        hinge = soft * torch.nn.functional.softplus(-sgn * (ld[i] - ld[j])[keep] / soft)
        total = total + (ww * hinge).sum() / ww.sum()
        n += 1
    return total / max(n, 1)


def geometry_targets(triplets, *, gap: int = GEOMETRY_GAP, parallax: float = GEOMETRY_PARALLAX,
                     min_cover: float = GEOMETRY_MIN_VIDEO_COVER, far: float = GEOMETRY_FAR,
                     flow: str = GEOMETRY_FLOW, progress=None) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Triangulated depth of every triplet's target frame and its weights: (geo, weight, cover).

    ``geo`` and ``weight`` (N, 1, H, W); ``cover``: {sequence index: the fraction of its target
    frames' pixels the targets determine}, before the gate below.


    Target t of a sequence against its frames t - gap and t + gap, by
    :func:`uwprior.temporal.triangulated_depth` (which asks both pairs to agree, so a target
    within ``gap`` frames of either end gets no geometry: weight 0) on the raw frames at the adaptation size with the
    sequence's K: relative depth (median 1); weight ``theta / sqrt(theta^2 + parallax^2)`` in
    (0, 1) for a pixel of parallax theta (degrees; :data:`GEOMETRY_PARALLAX`), 1 for every
    determined pixel when ``parallax`` is 0, and 0 (geo 1) where not determined. A sequence whose
    targets determine less than ``min_cover`` of its target frames' pixels gets weight 0
    throughout (:data:`GEOMETRY_MIN_VIDEO_COVER`). With ``far < 1`` a frame's pixels whose
    triangulated depth is beyond its ``far``-quantile get weight 0 too (:data:`GEOMETRY_FAR`;
    ``cover`` counts them as determined, so the gate per video does not move). ``flow``: the DIS
    preset of the flow (:data:`uwprior.metrics.DIS_PRESETS`).
    """
    from uwprior.temporal import triangulated_depth

    geo, weights, dets = [], [], []
    it = progress(triplets.index) if progress is not None else triplets.index
    for si, t in it:
        frames = triplets.raw[si]
        rgb = lambda k: frames[k].numpy().transpose(1, 2, 0)  # noqa: E731
        others = [rgb(k) for k in (t - gap, t + gap) if 0 <= k < len(frames)]
        r = triangulated_depth(rgb(t), others, triplets.K[si].double().numpy(),
                               return_parallax=True, flow_preset=flow) if others else None
        z, theta = r if r is not None else (np.full(frames.shape[-2:], np.nan),) * 2
        det = np.isfinite(z)
        dets.append(float(det.mean()))
        ok = det & (z <= np.quantile(z[det], far)) if far < 1 and det.any() else det
        w = theta / np.sqrt(theta ** 2 + parallax ** 2) if parallax > 0 else np.ones_like(theta)
        geo.append(torch.from_numpy(np.where(det, z, 1.0)).float()[None])
        weights.append(torch.from_numpy(np.where(ok, w, 0.0)).float()[None])
    geo, weight = torch.stack(geo), torch.stack(weights)
    seq = np.array([si for si, _ in triplets.index])
    det = np.array(dets)
    cover = {int(si): float(det[seq == si].mean()) for si in np.unique(seq)}
    for si, c in cover.items():
        if c < min_cover:
            weight[torch.from_numpy(seq == si)] = 0.0
    return geo, weight, cover


class AdaptData:
    """Training triplets plus what the adapted network needs per target frame.

    Wraps a :class:`uwdepth.refine.ssl.data.TripletSet` (frames at the adaptation size, CLAHE,
    flow, occlusion masks, K) and adds, for each triplet's target frame, the prior stack of the
    base network (AIS of the raw frame, :func:`uwdepth.refine.model.prior_stack`) and the base
    network's own depth ``ref`` (relative, for the keep-close term and the pose warm-up), and
    with ``geometry_gap`` (the geometry term needs it) the triangulated depth ``geo`` and its
    per-pixel ``geo_weight`` (:func:`geometry_targets`, frames ``geometry_gap`` apart, weights of
    ``geometry_parallax``, far targets dropped by ``geometry_far``), and ``geo_cover`` {sequence
    index: fraction of its pixels determined}.
    """

    def __init__(self, triplets, base_model, *, progress=None, geometry_gap: int | None = None,
                 geometry_parallax: float = GEOMETRY_PARALLAX, geometry_far: float = GEOMETRY_FAR,
                 geometry_flow: str = GEOMETRY_FLOW):
        from ..model import prior_stack

        self.triplets = triplets
        c = base_model.config
        targets = [triplets.raw[si][t] for si, t in triplets.index]
        it = progress(targets) if progress is not None else targets
        priors = []
        for x in it:
            if c.uses_prior:
                rgb = x.numpy().transpose(1, 2, 0)
                priors.append(torch.from_numpy(prior_stack(rgb, c.prior_maps, patch=c.prior_patch,
                                                           ais_variant=c.ais_variant)))
            else:
                priors.append(torch.zeros(0, *x.shape[-2:]))
        self.prior = torch.stack(priors)
        refs = []
        with torch.no_grad():
            for i in range(0, len(targets), 8):
                refs.append(network_depth(base_model, torch.stack(targets[i:i + 8]), self.prior[i:i + 8]))
        self.ref = torch.cat(refs)
        self.geo = self.geo_weight = None
        self.geo_cover = {}
        if geometry_gap is not None:
            self.geo, self.geo_weight, self.geo_cover = geometry_targets(
                triplets, gap=geometry_gap, parallax=geometry_parallax, far=geometry_far, flow=geometry_flow,
                progress=progress)

    def __len__(self) -> int:
        return len(self.triplets)

    def batch(self, indices) -> dict:
        """:meth:`TripletSet.batch` plus ``prior`` (B, C, H, W) and ``ref`` (B, 1, H, W), and
        ``geo``, ``geo_weight`` (B, 1, H, W) when computed."""
        idx = torch.as_tensor(np.asarray(indices, dtype=np.int64))
        out = {**self.triplets.batch(indices), "prior": self.prior[idx], "ref": self.ref[idx]}
        if self.geo is not None:
            out.update(geo=self.geo[idx], geo_weight=self.geo_weight[idx])
        return out


@dataclass
class AdaptTerms:
    """Per-step loss components: the view-synthesis terms and the keep-close shape and scale terms (unweighted)."""

    total: torch.Tensor
    ssl: LossTerms
    keep: float
    scale: float
    geometry: float = 0.0


def adapt_losses(model, pose_net: PoseNet, batch: dict, cfg: AdaptConfig, *, depth_frozen: bool = False
                 ) -> AdaptTerms:
    """The adaptation objective on one :meth:`AdaptData.batch`.

    ``total = L_ssl(D / median D) + keep_close * shape(D, D_ref) + max(KEEP_SCALE, keep_close) * scale(D, D_ref)``
    (:func:`keep_close_terms`) ``+ geometry * geometry_loss(D, Z)`` when ``cfg.geometry > 0`` (the
    batch must then hold ``geo``); with ``depth_frozen`` the
    base network's stored depth ``batch["ref"]`` is used and the network is not run (pose warm-up).
    """
    net_in = network_input(batch, cfg)
    depth = batch["ref"] if depth_frozen else network_depth(model, net_in[:, 1], batch["prior"])
    warp_depth = median_scaled(depth)
    if cfg.poses == "pnp":
        poses, ok = pnp_motion(warp_depth, batch)
        if not bool(ok.any()):  # no view synthesis this step; the other terms still hold the network
            poses = None
        elif not bool(ok.all()):  # view synthesis only on the triplets whose motion PnP found
            batch = {k: (v[ok] if torch.is_tensor(v) and v.shape[:1] == ok.shape else v) for k, v in batch.items()}
            poses = [m[ok] for m in poses]
            depth, warp_depth = depth[ok], warp_depth[ok]
    else:
        poses = predict_poses(pose_net, net_in)
    if poses is None:
        terms = LossTerms(depth.sum() * 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        terms = view_synthesis_losses([warp_depth], [1.0 / warp_depth], poses, batch, cfg)
    total = terms.total
    keep = scale = geo = depth.new_zeros(())
    if not depth_frozen:
        keep, scale = keep_close_terms(depth, batch["ref"])
        total = total + cfg.keep_close * keep + max(KEEP_SCALE, cfg.keep_close) * scale
        if cfg.geometry > 0:
            if "geo" not in batch:
                raise ValueError("cfg.geometry > 0 needs the geometry targets (AdaptData(..., geometry_gap=N))")
            term = geometry_order_loss if cfg.geometry_mode == "order" else geometry_loss
            geo = term(depth, batch["geo"], batch["geo_weight"])
            total = total + cfg.geometry * geo
    return AdaptTerms(total=total, ssl=terms, keep=float(keep.detach()), scale=float(scale.detach()),
                      geometry=float(geo.detach()))


def _checkpoint(model, pose_net, optimizer, cfg: AdaptConfig, step: int, *, full: bool,
                average=None) -> dict:
    """Extra entries of the ``refine-depthnet`` checkpoint (``save_checkpoint(..., extra=)``)."""
    d = {"adapt": {"config": cfg.to_dict(), "step": step, "weights": "last step" if full else
                   (f"moving average, decay {cfg.average:g}" if cfg.average > 0 else "last step")},
         "output": "relative depth in [min_depth, max_depth], larger = farther (the base network's "
                   "convention), fine-tuned self-supervised on a video by uwdepth adapt"}
    if full:
        d["pose_config"] = pose_net.config.to_dict()
        d["pose_state"] = pose_net.state_dict()
        d["optim_state"] = optimizer.state_dict()
        d["torch_rng"] = torch.get_rng_state()
        if average is not None:
            d["average_state"] = average.state_dict()
    return d


def adapt(triplets, cfg: AdaptConfig, out_dir: str | Path, *, resume: bool = False, progress: bool = True,
          time_limit_s: float | None = None, log=None, data: AdaptData | None = None) -> dict:
    """Fine-tune the base network on ``triplets`` (see the module notes); write the run folder.

    Parameters
    ----------
    triplets : TripletSet
        At the adaptation size (``cfg.height`` x ``cfg.width``, or the base network's input size).
    cfg : AdaptConfig
    out_dir : path
        Receives ``model.pt`` (the adapted network, its weights averaged over the steps as
        ``cfg.average`` says; a ``refine-depthnet`` checkpoint for ``uwdepth predict --model``),
        ``checkpoint.pt`` (the last step's weights plus PoseNet, optimiser and the running
        average, for ``resume``; also loadable by ``predict``), ``config.json`` and
        ``log.jsonl``. The caller decides about overwriting (``RunFolder(..., overwrite=True)`` here).
    resume : bool
        Continue ``out_dir/checkpoint.pt`` (same configuration except ``steps``).
    time_limit_s : float, optional
        Stop early (after saving) once this much wall time has passed.
    log : callable, optional
        Called with the dict of loss terms after every step.
    data : AdaptData, optional
        Precomputed priors and reference depth for ``triplets`` (built here otherwise).

    Returns
    -------
    dict
        ``step`` reached, ``seconds``, last loss terms.
    """
    from ..model import save_checkpoint
    from ..runs import read_checkpoint
    from ..train import ema_model

    run = RunFolder(out_dir, resume=resume, overwrite=True, resume_file="checkpoint.pt")
    out_dir = run.mkdir()
    base = load_base(cfg.base)
    if data is None:
        data = AdaptData(triplets, base, geometry_gap=cfg.geometry_gap if cfg.geometry > 0 else None,
                         geometry_parallax=cfg.geometry_parallax, geometry_far=cfg.geometry_far,
                         geometry_flow=cfg.geometry_flow)
    model = copy.deepcopy(base).eval()  # eval throughout: BatchNorm statistics stay the shipped ones
    for p in model.parameters():
        p.requires_grad_(True)
    torch.manual_seed(cfg.seed)
    pose_net = PoseNet(PoseNetConfig())
    optimizer = torch.optim.Adam([{"params": list(model.parameters()), "lr": cfg.lr},
                                  {"params": list(pose_net.parameters()), "lr": cfg.pose_lr}])
    step = 0
    # the moving average of the network's weights (module notes "Weight averaging"; uwdepth train --ema's)
    average = ema_model(model, cfg.average) if cfg.average > 0 else None
    if resume:
        ck = read_checkpoint(out_dir / "checkpoint.pt", kinds=("refine-depthnet",))
        if "adapt" not in ck or "pose_state" not in ck:
            raise InputError(f"{out_dir / 'checkpoint.pt'}: not an adapt checkpoint")
        old, new = dict(ck["adapt"]["config"]), cfg.to_dict()
        old.pop("steps"), new.pop("steps")
        old.setdefault("geometry", 0.0)  # written before the geometry term: it ran without it
        old.setdefault("geometry_parallax", 0.0)  # written before the parallax weights: all pixels alike
        old.setdefault("average", 0.0)  # written before the weight averaging: the last step's weights
        for k in new:  # other options added after that checkpoint was written: their defaults
            old.setdefault(k, new[k])
        if old != new:
            diff = sorted(k for k in new if old.get(k) != new[k])
            raise InputError(f"{out_dir / 'checkpoint.pt'}: --resume with a different configuration "
                             f"({', '.join(diff)})")
        model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in ck["state_dict"].items()})
        pose_net.load_state_dict(ck["pose_state"])
        optimizer.load_state_dict(ck["optim_state"])
        torch.set_rng_state(ck["torch_rng"])
        step = int(ck["adapt"]["step"])
        if average is not None:
            average.load_state_dict(ck["average_state"])
        run.resume_log("step", step)  # lines of steps after the checkpoint are done again
    run.save_json("config.json", cfg.to_dict())
    pose_net.train()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="adapt", unit="step", dynamic_ncols=True)
    t0 = time.time()
    last = {}
    pose_warmup = 0 if cfg.poses == "pnp" else cfg.pose_warmup  # PnP needs no PoseNet warm-up

    def save(name: str, full: bool) -> None:
        net = model if full or average is None else average.module
        save_checkpoint(out_dir / name, net, extra=_checkpoint(model, pose_net, optimizer, cfg, step, full=full,
                                                               average=average))

    try:
        while step < cfg.steps:
            factor = learning_rate(cfg.lr_schedule, 1.0, step, cfg.steps)
            ramp = min(1.0, (step - pose_warmup + 1) / max(1, cfg.lr_warmup))
            optimizer.param_groups[0]["lr"] = cfg.lr * factor * max(0.0, ramp)
            optimizer.param_groups[1]["lr"] = cfg.pose_lr * factor
            warm = step < pose_warmup
            batch = data.batch(_batch_indices(len(data), step, cfg.batch_size, cfg.seed))
            terms = adapt_losses(model, pose_net, batch, cfg, depth_frozen=warm)
            if not torch.isfinite(terms.total):
                raise RuntimeError(f"non-finite loss at step {step}")
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            if average is not None:
                average.update_parameters(model)
            step += 1
            s = terms.ssl
            last = {"step": step, "loss": float(terms.total.detach()), "photometric": s.photometric,
                    "smooth": s.smooth, "consistency": s.consistency, "gradient": s.gradient,
                    "keep": terms.keep, "keep_scale": terms.scale, "geometry": terms.geometry,
                    "pose_warmup": warm,
                    "seconds": round(time.time() - t0, 2)}
            if step % 10 == 0 or step == cfg.steps:
                run.log(last)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.4f}", keep=f"{terms.keep:.4f}")
            if log is not None:
                log(last)
            stop = time_limit_s is not None and time.time() - t0 > time_limit_s
            if stop and not (step % 10 == 0 or step == cfg.steps):
                run.log(last)  # the step a --time-limit stopped at is in the log
            if step % cfg.save_every == 0 or step == cfg.steps or stop:
                save("checkpoint.pt", True)
            if stop:
                break
    finally:
        if bar is not None:
            bar.close()
    save("model.pt", False)
    return {"step": step, "seconds": time.time() - t0, **last}


def mean_adapt_loss(data: AdaptData, cfg: AdaptConfig, model, pose_net: PoseNet, *, n: int = 8) -> float:
    """Mean total loss over the first ``n`` triplets (eval mode, fixed noise seed): a yardstick."""
    pose_net.eval()
    with torch.no_grad():
        torch.manual_seed(0)
        val = float(adapt_losses(model, pose_net, data.batch(np.arange(min(n, len(data)))), cfg).total)
    pose_net.train()
    return val


__all__ = ["DEFAULT_AVERAGE", "AdaptConfig", "AdaptData", "adapt", "adapt_losses", "geometry_loss", "geometry_targets", "keep_close_loss", "keep_close_terms", "median_scaled",
           "pnp_motion",
           "network_depth", "load_base", "base_path", "mean_adapt_loss", "DEFAULT_BASE", "DEFAULT_GEOMETRY", "DEFAULT_KEEP_CLOSE",
           "KEEP_SCALE"]
