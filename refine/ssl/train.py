"""The self-supervised training objective (Yang et al. 2022, Eq. 8) and loop.

``L = L_p + lambda_s L_s + lambda_c L_c + lambda_g L_g`` averaged over four disparity scales
(each upsampled to the input size for the view-synthesis terms, as in Monodepth2), with the
per-pixel minimum over the two source frames (previous and next) and auto-masking.

Ablation switches of Yang et al. 2022, Table 2 (:class:`TrainConfig`): ``enh_bp`` (CLAHE images in the
loss), ``enh_fp`` (CLAHE images into the networks), ``consistency`` (Eqs. 5-6 and the occlusion
mask M of Eq. 3 in the photometric terms), ``gradient`` (Eq. 7).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwprior.errors import InputError

from ..runs import VERSION, RunFolder, header, learning_rate

from .geometry import invert_pose, pose_to_matrix, rigid_correspondence, sample
from .losses import (ALPHA, consistency, masked_mean, min_reprojection, photometric_error,
                     smoothness, sobel_gradient)
from .nets import DepthNet, ModelConfig, PoseNet, disp_to_depth

#: Checkpoint ``kind`` understood by :func:`uwdepth.refine.ssl.load_depthnet` (header of
#: :mod:`uwdepth.refine.runs`; the files load with ``torch.load(weights_only=True)``).
CHECKPOINT_KIND = "ssl-depthnet"
CHECKPOINT_VERSION = VERSION
#: ``constant``; ``step``: x0.1 for the last quarter of the steps (Monodepth2's 15 of 20 epochs);
#: ``cosine``: half-cosine from lr to lr/100 (:func:`uwdepth.refine.runs.learning_rate`).
LR_SCHEDULES = ("constant", "step", "cosine")


@dataclass
class TrainConfig:
    """Everything that defines a self-supervised run (stored in its checkpoints).

    Loss weights are Yang et al. 2022's (Sec. 3.4): lambda_s = 1e-4, lambda_c = 8e-3, lambda_g = 1;
    alpha = 0.85 (Eq. 2); Th = 1 px for the forward-backward flow check (Eq. 3). The paper trains
    with Adam at lr 1e-4 and 384x384; the defaults here are sized for a CPU.

    ``lr_schedule`` is one of :data:`LR_SCHEDULES`. ``augment`` applies Monodepth2's training
    augmentation: a random horizontal flip of the whole triplet (frames, flow, masks and K), and
    brightness/contrast/saturation jitter (+-0.2, same for the three frames) on the *network input
    only*; hue is not jittered, because the hue of water carries depth (the loss sees the
    unjittered images).

    ``init_encoder`` starts DepthNet's encoder from the RGB encoder of a supervised
    :mod:`uwdepth.refine` checkpoint (a path, or ``"shipped:rgb"`` / ``"shipped:fused"`` for
    ``refine/weights``) instead of random weights: the analogue of the paper's ImageNet
    initialisation, but one trained *with ground-truth depth* on synthetic data, so such a run is
    no longer video-only (say so when reporting it). The DepthNet width must match that encoder's.

    ``precise_bn``: before a model is saved as ``model.pt`` or handed to the evaluation hook, the
    BatchNorm statistics of a *copy* of DepthNet are recomputed over this many training target
    frames ("precise BN", Wu & Johnson 2021; 0 = off). The running averages kept during training
    (momentum 0.1 over batches of 4) track the last few batches only, and evaluating with them
    moved held-out rho by +-0.05 between checkpoints; the training state itself is not touched
    (so ``checkpoint.pt`` keeps the running averages: predict with ``model.pt``).
    """

    height: int = 128
    width: int = 160
    batch_size: int = 4
    steps: int = 2000
    lr: float = 1e-4
    seed: int = 0
    stride: int = 1
    enh_bp: bool = True
    enh_fp: bool = False
    consistency: bool = True
    camera_space: bool = True
    gradient: bool = True
    occlusion: bool | None = None
    auto_mask: bool = True
    alpha: float = ALPHA
    lambda_s: float = 1e-4
    lambda_c: float = 8e-3
    lambda_g: float = 1.0
    flow_method: str = "dis"
    flow_th: float = 1.0
    photo_th: float = 0.1
    save_every: int = 200
    lr_schedule: str = "constant"
    augment: bool = False
    init_encoder: str | None = None
    precise_bn: int = 256
    model: ModelConfig = field(default_factory=ModelConfig)

    def __post_init__(self):
        if isinstance(self.model, dict):
            self.model = ModelConfig.from_dict(self.model)
        if self.occlusion is None:
            # M comes from the same optical flow as L_c; the Table 2 rows without the consistency
            # constraint are Monodepth2 + enhancement, which has no flow at all.
            self.occlusion = self.consistency
        if self.height % 32 or self.width % 32:
            raise InputError(f"--size must be multiples of 32, got {self.height}x{self.width}")
        if self.batch_size < 1 or self.steps < 1 or self.lr <= 0:
            raise InputError("batch size, steps and learning rate must be positive")
        if self.lr_schedule not in LR_SCHEDULES:
            raise InputError(f"lr schedule {self.lr_schedule!r}: choose from {', '.join(LR_SCHEDULES)}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["model"] = self.model.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        return cls(**d)


@dataclass
class LossTerms:
    """Per-step loss components (already weighted sums are in ``total``)."""

    total: torch.Tensor
    photometric: float
    smooth: float
    consistency: float
    gradient: float


def predict_poses(pose_net: PoseNet, frames: torch.Tensor) -> list[torch.Tensor]:
    """T_{t->s} (B, 4, 4) for s = previous, next; ``frames`` (B, 3, 3, H, W) = (prev, target, next).

    PoseNet always sees its two frames in temporal order (earlier, later), as in Monodepth2:
    T_{t->next} = PoseNet(target, next) and T_{t->prev} = PoseNet(prev, target)^-1. Asked for
    (target, prev) instead, a PoseNet trained from scratch on forward-moving video learns one
    forward motion for both sources (measured: translation cosine -0.9 to the truth for the
    previous frame), which leaves only one source usable.
    """
    prev, target, nxt = frames[:, 0], frames[:, 1], frames[:, 2]
    aa, tr = pose_net(prev, target)
    T_prev = invert_pose(pose_to_matrix(aa, tr))
    aa, tr = pose_net(target, nxt)
    return [T_prev, pose_to_matrix(aa, tr)]


def lr_at(cfg: TrainConfig, step: int) -> float:
    """Learning rate for ``step`` (0-based) under ``cfg.lr_schedule`` and ``cfg.steps``."""
    return learning_rate(cfg.lr_schedule, cfg.lr, step, cfg.steps)


def augment_batch(batch: dict, cfg: TrainConfig, generator: torch.Generator) -> dict:
    """Monodepth2-style augmentation of a :meth:`TripletSet.batch` (see :class:`TrainConfig`).

    Flipped samples get every image-space tensor mirrored, the flow's u component negated and
    ``cx -> W - 1 - cx`` (pixel centres at integer u), which is the same rigid scene seen in a
    mirror, so the view-synthesis geometry stays exact. The jittered network input is stored under
    ``"net"``; ``"raw"``/``"enh"`` (used by the loss) are only flipped.
    """
    out = dict(batch)
    b = batch["raw"].shape[0]
    w = batch["raw"].shape[-1]
    flip = torch.rand(b, generator=generator) < 0.5
    if flip.any():
        f = flip.view(b, 1, 1, 1, 1)
        for k in ("raw", "enh", "mask"):
            out[k] = torch.where(f, batch[k].flip(-1), batch[k])
        fl = batch["flow"].flip(-1) * torch.tensor([-1.0, 1.0]).view(1, 1, 2, 1, 1)
        out["flow"] = torch.where(f, fl, batch["flow"])
        K = batch["K"].clone()
        K[flip, 0, 2] = (w - 1) - K[flip, 0, 2]
        out["K"] = K
    src = out["enh"] if cfg.enh_fp else out["raw"]
    u = lambda: (torch.rand(b, generator=generator) * 0.4 + 0.8).view(b, 1, 1, 1, 1)  # noqa: E731
    bright, contrast, sat = u(), u(), u()
    x = src * bright
    mean = x.mean(dim=(1, 2, 3, 4), keepdim=True)
    x = (x - mean) * contrast + mean
    gray = x.mean(dim=2, keepdim=True)
    x = (x - gray) * sat + gray
    out["net"] = x.clamp(0.0, 1.0)
    return out


def network_input(batch: dict, cfg) -> torch.Tensor:
    """The frames the networks see, (B, 3, 3, H, W): ``batch["net"]`` when present
    (:func:`augment_batch`), else the raw frames (or the CLAHE ones with ``cfg.enh_fp``)."""
    if "net" in batch:
        return batch["net"]
    return batch["enh"] if getattr(cfg, "enh_fp", False) else batch["raw"]


def compute_losses(depth_net: DepthNet, pose_net: PoseNet, batch: dict, cfg: TrainConfig) -> LossTerms:
    """Yang et al. 2022, Eq. 8 on one batch of triplets from :class:`uwdepth.refine.ssl.data.TripletSet`.

    ``batch["net"]``, when present (:func:`augment_batch`), is the network input; otherwise the raw
    frames (or the enhanced ones with ``enh_fp``).
    """
    net_in = network_input(batch, cfg)
    h, w = net_in.shape[-2:]
    disps = depth_net(net_in[:, 1])
    poses = predict_poses(pose_net, net_in)
    mc = cfg.model.depth
    depths = [disp_to_depth(d if s == 0 else F.interpolate(d, size=(h, w), mode="bilinear", align_corners=False),
                            min_depth=mc.min_depth, max_depth=mc.max_depth) for s, d in enumerate(disps)]
    return view_synthesis_losses(depths, disps, poses, batch, cfg)


def view_synthesis_losses(depths: list, disps: list, poses: list, batch: dict, cfg) -> LossTerms:
    """The self-supervised objective (Yang et al. 2022, Eq. 8) for given depth maps and poses.

    Shared by :func:`compute_losses` (the DepthNet of this package) and
    :mod:`uwdepth.refine.ssl.adapt` (the supervised network fine-tuned on a video).

    Parameters
    ----------
    depths : list of Tensor (B, 1, H, W)
        The target frame's depth at the batch's size, one per scale (finest first): z-depth,
        larger = farther, in the units of PoseNet's translation (any positive scale: every term
        is invariant to a common scale of depth and translation).
    disps : list of Tensor (B, 1, h_s, w_s)
        The disparity (any positive scale) at each scale's own resolution, for the smoothness
        term (Eq. 4, weighted 1 / 2^s).
    poses : list of Tensor (B, 4, 4)
        T_{t->prev}, T_{t->next} (:func:`predict_poses`).
    batch : dict
        From :meth:`uwdepth.refine.ssl.data.TripletSet.batch`.
    cfg :
        Any config with the loss fields of :class:`TrainConfig` (``enh_bp``, ``occlusion``,
        ``auto_mask``, ``alpha``, ``gradient``, ``consistency``, ``camera_space``, ``lambda_s``,
        ``lambda_c``, ``lambda_g``).
    """
    img = batch["enh"] if cfg.enh_bp else batch["raw"]
    K = batch["K"]
    target = img[:, 1]
    sources = [img[:, 0], img[:, 2]]
    occ = [batch["mask"][:, 0], batch["mask"][:, 1]] if cfg.occlusion else None
    identity = [photometric_error(s, target, alpha=cfg.alpha) for s in sources] if cfg.auto_mask else None
    g_target = sobel_gradient(target) if cfg.gradient else None
    lp = ls = lc = lg = target.new_zeros(())
    for s, (depth, disp) in enumerate(zip(depths, disps)):
        errs, gerrs, masks, corr = [], [], [], []
        for j, (src, T) in enumerate(zip(sources, poses)):
            uv, pts, valid = rigid_correspondence(depth, T, K)
            warped = sample(src, uv)
            errs.append(photometric_error(warped, target, alpha=cfg.alpha))
            if cfg.gradient:
                gerrs.append(photometric_error(sobel_gradient(warped), g_target, alpha=cfg.alpha))
            masks.append(valid if occ is None else valid & occ[j])
            corr.append((uv, pts))
        best, index, keep = min_reprojection(errs, identity, masks)
        lp = lp + masked_mean(best, keep)
        if cfg.gradient:
            gbest = torch.cat(gerrs, 1).gather(1, index)
            lg = lg + masked_mean(gbest, keep)
        img_s = (target if disp.shape[-2:] == target.shape[-2:]
                 else F.interpolate(target, size=disp.shape[-2:], mode="area"))
        ls = ls + smoothness(disp, img_s) / (2 ** s)
        if cfg.consistency:
            for j, (uv, pts) in enumerate(corr):
                l_ci, l_cc = consistency(uv, pts, batch["flow"][:, j], K, masks[j],
                                         camera_space=cfg.camera_space)
                lc = lc + 0.5 * (l_ci + l_cc)
    n = len(depths)
    lp, ls, lc, lg = lp / n, ls / n, lc / n, lg / n
    total = lp + cfg.lambda_s * ls
    if cfg.consistency:
        total = total + cfg.lambda_c * lc
    if cfg.gradient:
        total = total + cfg.lambda_g * lg
    return LossTerms(total=total, photometric=float(lp.detach()), smooth=float(ls.detach()), consistency=float(lc.detach()),
                     gradient=float(lg.detach()))


def build_models(cfg: TrainConfig) -> tuple[DepthNet, PoseNet]:
    torch.manual_seed(cfg.seed)
    depth_net, pose_net = DepthNet(cfg.model.depth), PoseNet(cfg.model.pose)
    if cfg.init_encoder:
        load_refine_encoder(depth_net, cfg.init_encoder)
    return depth_net, pose_net


def _refine_checkpoint(source: str) -> tuple[Path, dict, float]:
    """(path, state dict of the RGB encoder, its width) of a refine checkpoint or ``shipped:NAME``."""
    from ..model import WEIGHTS_DIR, read_checkpoint as read_refine

    path = WEIGHTS_DIR / f"{source[8:]}.pt" if source.startswith("shipped:") else Path(source)
    if not path.is_file():
        raise InputError(f"{path}: no such refine checkpoint (init_encoder {source!r})")
    ck = read_refine(path)
    try:
        state = ck["state_dict"]
        width = float(ck["config"]["rgb_width"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a refine checkpoint with an RGB encoder ({type(exc).__name__})") from None
    enc = {k[len("rgb_encoder."):]: v.float() for k, v in state.items() if k.startswith("rgb_encoder.")}
    if not enc:
        raise InputError(f"{path}: this refine variant has no RGB encoder")
    if ck["config"].get("coords"):
        # the encoder's first convolution also reads the row/column channels (ModelConfig.coords,
        # appended after RGB); DepthNet feeds RGB only, so only the RGB input weights are kept
        first = next(k for k, v in enc.items() if v.ndim == 4)  # the stem convolution
        if enc[first].shape[1] != 5:
            raise InputError(f"{path}: unexpected first-layer shape {tuple(enc[first].shape)} for coordinate inputs")
        enc[first] = enc[first][:, :3].contiguous()
    return path, enc, width


def refine_encoder_width(source: str) -> float:
    """Width multiplier of the RGB encoder in a refine checkpoint (for ``DepthNetConfig.width``)."""
    return _refine_checkpoint(source)[2]


def load_refine_encoder(depth_net: DepthNet, source: str) -> None:
    """Copy the RGB encoder of a refine checkpoint into ``depth_net.encoder`` (see ``TrainConfig.init_encoder``)."""
    path, enc, width = _refine_checkpoint(source)
    mc = depth_net.config
    if mc.encoder != "mnv4" or abs(mc.width - width) > 1e-9:
        raise InputError(f"{path}: its RGB encoder is mnv4 x{width}; DepthNet is {mc.encoder} x{mc.width}")
    depth_net.encoder.load_state_dict(enc)


def precise_bn(depth_net: DepthNet, triplets, cfg: TrainConfig) -> DepthNet:
    """A copy of ``depth_net`` (eval mode) whose BatchNorm statistics are the exact mean/variance
    over ``cfg.precise_bn`` training target frames, evenly spaced over ``triplets`` (network input
    as in training: raw frames, or CLAHE ones with ``enh_fp``; no augmentation). Deterministic.
    """
    import copy

    net = copy.deepcopy(depth_net)
    n = min(int(cfg.precise_bn), len(triplets))
    if n <= 0:
        return net.eval()
    bns = [m for m in net.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over all forward passes
    idx = np.linspace(0, len(triplets) - 1, n).round().astype(int)
    key = "enh" if cfg.enh_fp else "raw"
    net.train()
    with torch.no_grad():
        for i in range(0, n, 8):
            x = torch.stack([triplets[int(j)][key][1] for j in idx[i:i + 8]])
            net(x)
    for m in bns:
        m.momentum = 0.1
    return net.eval()


def _batch_indices(n: int, step: int, batch_size: int, seed: int) -> np.ndarray:
    """Deterministic shuffled batches: epoch e is a permutation seeded by (seed, e); resumable by step."""
    per_epoch = max(1, n // batch_size) if n >= batch_size else 1
    epoch, pos = divmod(step, per_epoch)
    perm = np.random.default_rng([seed, epoch]).permutation(n)
    if n < batch_size:
        return np.resize(perm, batch_size)
    return perm[pos * batch_size:(pos + 1) * batch_size]


def checkpoint_dict(depth_net, pose_net, optimizer, cfg: TrainConfig, step: int, *, full: bool) -> dict:
    """A self-describing checkpoint (``kind`` = :data:`CHECKPOINT_KIND`)."""
    d = {
        **header(CHECKPOINT_KIND),
        "output": "DepthNet sigmoid disparity -> depth = 1/(1/max_depth + (1/min_depth - 1/max_depth) disp); "
                  "relative depth, larger = farther, scale unknown (self-supervised)",
        "input": "RGB float [0, 1], (B, 3, H, W); trained at config.train.height x width "
                 "(raw frames unless train.enh_fp)",
        "config": {"model": cfg.model.to_dict(), "train": cfg.to_dict()},
        "step": step,
        "depth_state": depth_net.state_dict(),
    }
    if full:
        d["pose_state"] = pose_net.state_dict()
        d["optim_state"] = optimizer.state_dict()
        d["torch_rng"] = torch.get_rng_state()
    return d


def train(triplets, cfg: TrainConfig, out_dir: str | Path, *, resume: bool = False,
          progress: bool = True, time_limit_s: float | None = None, log=None,
          hook=None, hook_every: int = 0) -> dict:
    """Train DepthNet and PoseNet jointly with Adam (Yang et al. 2022, Sec. 4.2).

    Parameters
    ----------
    triplets : TripletSet
    cfg : TrainConfig
    out_dir : path
        Receives ``checkpoint.pt`` (everything, for ``resume``), ``model.pt`` (DepthNet only, for
        ``uwdepth predict --model``), ``config.json`` and ``log.jsonl`` (one line per logged step).
    resume : bool
        Continue from ``out_dir/checkpoint.pt`` (the stored config must match ``cfg`` except for
        ``steps``).
    time_limit_s : float, optional
        Stop early (after saving) when this much wall time has passed.
    log : callable, optional
        Called with the dict of loss terms after every step.
    hook, hook_every : callable, int
        ``hook(step, depth_fn)`` every ``hook_every`` steps with a copy of the current DepthNet
        (after :func:`precise_bn`) wrapped as :class:`uwdepth.refine.ssl.SSLDepth`, e.g. to
        score held-out frames during training. Its time counts against ``time_limit_s``.

    Returns
    -------
    dict
        ``step`` reached, ``seconds``, last loss terms.
    """
    run = RunFolder(out_dir, resume=resume, overwrite=True, resume_file="checkpoint.pt")
    out_dir = run.mkdir()
    ckpt_path = out_dir / "checkpoint.pt"
    torch.manual_seed(cfg.seed)
    depth_net, pose_net = build_models(cfg)
    params = list(depth_net.parameters()) + list(pose_net.parameters())
    optimizer = torch.optim.Adam(params, lr=cfg.lr)
    step = 0
    if resume:
        ck = run.load_resume(kinds=(CHECKPOINT_KIND,),
                             needs=("config", "step", "depth_state", "pose_state", "optim_state", "torch_rng"))
        old = dict(ck["config"]["train"])
        new = cfg.to_dict()
        old.pop("steps"), new.pop("steps")
        for k in new:  # options added after that checkpoint was written
            old.setdefault(k, new[k])
        if old != new:
            diff = sorted(k for k in new if old.get(k) != new[k])
            raise InputError(f"{ckpt_path}: --resume with a different configuration ({', '.join(diff)})")
        depth_net.load_state_dict(ck["depth_state"])
        pose_net.load_state_dict(ck["pose_state"])
        optimizer.load_state_dict(ck["optim_state"])
        torch.set_rng_state(ck["torch_rng"])
        step = int(ck["step"])
        run.resume_log("step", step)  # lines of steps after the checkpoint are done again
    run.save_json("config.json", cfg.to_dict())
    depth_net.train()
    pose_net.train()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="train-ssl", unit="step", dynamic_ncols=True)
    t0 = time.time()
    last = {}
    try:
        gen = torch.Generator()
        while step < cfg.steps:
            for g in optimizer.param_groups:
                g["lr"] = lr_at(cfg, step)
            batch = triplets.batch(_batch_indices(len(triplets), step, cfg.batch_size, cfg.seed))
            if cfg.augment:  # seeded per step, so that --resume continues the same augmentation
                batch = augment_batch(batch, cfg, gen.manual_seed(cfg.seed * 1_000_003 + step))
            terms = compute_losses(depth_net, pose_net, batch, cfg)
            if not torch.isfinite(terms.total):
                raise RuntimeError(f"non-finite loss at step {step}")
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            step += 1
            last = {"step": step, "loss": float(terms.total.detach()), "photometric": terms.photometric,
                    "smooth": terms.smooth, "consistency": terms.consistency,
                    "gradient": terms.gradient, "seconds": round(time.time() - t0, 2)}
            if step % 10 == 0 or step == cfg.steps:
                run.log(last)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.4f}")
            if log is not None:
                log(last)
            if hook is not None and hook_every > 0 and step % hook_every == 0:
                from . import SSLDepth

                hook(step, SSLDepth(precise_bn(depth_net, triplets, cfg), cfg))
            stop = time_limit_s is not None and time.time() - t0 > time_limit_s
            if stop and not (step % 10 == 0 or step == cfg.steps):
                run.log(last)  # the step a --time-limit stopped at is in the log
            if step % cfg.save_every == 0 or step == cfg.steps or stop:
                run.save("checkpoint.pt", checkpoint_dict(depth_net, pose_net, optimizer, cfg, step, full=True))
            if stop:
                break
    finally:
        if bar is not None:
            bar.close()
    run.save("model.pt", checkpoint_dict(precise_bn(depth_net, triplets, cfg), pose_net, optimizer, cfg,
                                                step, full=False))
    return {"step": step, "seconds": time.time() - t0, **last}


def mean_loss(triplets, cfg: TrainConfig, depth_net: DepthNet, pose_net: PoseNet, *, n: int = 8) -> float:
    """Mean total loss over the first ``n`` triplets in eval mode (a fixed yardstick for tests/benches)."""
    depth_net.eval()
    pose_net.eval()
    with torch.no_grad():
        idx = np.arange(min(n, len(triplets)))
        torch.manual_seed(0)
        val = float(compute_losses(depth_net, pose_net, triplets.batch(idx), cfg).total)
    depth_net.train()
    pose_net.train()
    return val if math.isfinite(val) else float("nan")
