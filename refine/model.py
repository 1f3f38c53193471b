"""The depth network (ULAD-Depth, Sec. III-B), its preprocessing, factory and checkpoints.

Data path::

    RGB HxWx3 [0,1] --resize--> input_size --uwprior--> prior stack (AIS, ...)
        RGB   -> Encoder ----\\
                              FusionMamba at 1/32 (and 1/16) -> Decoder (skips) -> AdaptiveBins
        prior -> Encoder ----/                                   -> relative depth in [1e-4, 1]

Output depth is **relative**: larger = farther, in [min_depth, max_depth] = [1e-4, 1], trained
against ground truth divided by its per-image maximum (see :mod:`uwdepth.refine.losses`). It is
not metric; align it with known ranges (``uwdepth predict --sparse``) or a metric ground truth.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from uwprior.errors import InputError
from uwprior.io import as_float_rgb
from uwprior.result import DepthResult

from .bins import AdaptiveBins
from .blocks import Decoder, Encoder
from .config import PRIOR_CHANNELS, ModelConfig
from .runs import FORMAT, VERSION, header, save_checkpoint_file
from .runs import read_checkpoint as _read_checkpoint
from .ssm import FusionMamba, SelfMamba

#: header of the checkpoints written here (:mod:`uwdepth.refine.runs`)
CHECKPOINT_FORMAT, CHECKPOINT_VERSION, CHECKPOINT_KIND = FORMAT, VERSION, "refine-depthnet"
#: the shipped default model, found relative to this package (never the working directory)
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "fused.pt"
_STRIDES = (2, 4, 8, 16, 32)


# ------------------------------------------------------------------------------ preprocessing
def prior_stack(rgb: np.ndarray, maps, *, patch: int = 7, ais_variant: str = "paper") -> np.ndarray:
    """Stack prior maps of an RGB image as channels -> float32 (C, H, W).

    ``"ais"`` gives the 3 AIS channels of :func:`uwprior.priors.ulad.ais` (AD, L, gradient; ULAD-Depth
    Sec. III-A); any other name of :data:`uwprior.METHODS` gives that method's relative depth
    (larger = farther) min-max stretched to [0, 1].
    """
    import uwprior
    from uwprior.filters import stretch
    from uwprior.priors.ulad import ais

    chans = []
    for name in maps:
        if name == "ais":
            chans.append(ais(rgb, patch=patch, variant=ais_variant).transpose(2, 0, 1))
        else:
            d = uwprior.estimate(rgb, name).depth
            chans.append(stretch(np.nan_to_num(d.astype(np.float32)))[None])
    return np.ascontiguousarray(np.concatenate(chans, axis=0), dtype=np.float32)


class Preprocess:
    """Turn an RGB image into the network's inputs (the factory's second return value).

    ``pre(rgb)`` with rgb HxWx3 (float [0,1] or uint8/16) returns a dict of float32 tensors:
    ``"rgb"`` (3, h, w) in [0, 1] resized to ``config.input_size`` (area interpolation), and,
    where the variant uses priors, ``"prior"`` (C, h, w) computed on the resized image.
    ``resize=False`` keeps the given size (training crops are already at the training size).
    """

    def __init__(self, config: ModelConfig):
        self.config = config

    def resize(self, rgb: np.ndarray) -> np.ndarray:
        h, w = self.config.input_size
        if rgb.shape[:2] == (h, w):
            return rgb
        interp = cv2.INTER_AREA if rgb.shape[0] > h else cv2.INTER_LINEAR
        return cv2.resize(rgb, (w, h), interpolation=interp)

    def __call__(self, rgb: np.ndarray, *, resize: bool = True) -> dict:
        rgb = as_float_rgb(rgb)
        if resize:
            rgb = self.resize(rgb)
        out = {"rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1)))}
        if self.config.uses_prior:
            c = self.config
            out["prior"] = torch.from_numpy(prior_stack(rgb, c.prior_maps, patch=c.prior_patch,
                                                        ais_variant=c.ais_variant))
        return out


def coord_channels(x: torch.Tensor) -> torch.Tensor:
    """(B, 2, H, W) row and column of each pixel of ``x`` (B, C, H, W), pixel centres from -1
    (top / left edge) to +1 (bottom / right), in ``x``'s dtype, device and memory format."""
    b, _, h, w = x.shape
    rows = (torch.arange(h, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / h) - 1.0
    cols = (torch.arange(w, dtype=x.dtype, device=x.device) + 0.5) * (2.0 / w) - 1.0
    yx = torch.stack([rows[:, None].expand(h, w), cols[None, :].expand(h, w)])
    out = yx[None].expand(b, 2, h, w)
    if x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous():
        return out.contiguous(memory_format=torch.channels_last)
    return out.contiguous()


# ------------------------------------------------------------------------------------ network
class DepthNet(nn.Module):
    """Two-encoder fusion network; the branches present are ``config.rgb_branch`` / ``prior_branch``.

    ``forward(rgb, prior)`` (training): rgb (B, 3, H, W) in [0, 1], prior (B, C, H, W) or None;
    returns ``{"depth": (B, 1, H, W), "depth_low": (B, 1, H/s, W/s), "centers": (B, N)}``,
    relative depth in [min_depth, max_depth], larger = farther. ``infer(rgb)`` is the numpy
    entry point for one image. Input normalisation happens inside.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = c = config
        ssm = dict(d_state=c.d_state, expand=c.expand, d_conv=c.d_conv, chunk=c.scan_chunk)
        xy = 2 if c.coords else 0  # the row/column channels go to the first encoder present
        self.rgb_encoder = Encoder(3 + xy, width=c.rgb_width) if c.uses_rgb else None
        self.prior_encoder = (Encoder(c.prior_channels + (0 if c.uses_rgb else xy), width=c.prior_width)
                              if c.uses_prior else None)
        rc = self.rgb_encoder.channels if c.uses_rgb else [0] * 5
        pc = self.prior_encoder.channels if c.uses_prior else [0] * 5
        fusion_at = dict(c.fusion)
        self.fusion = nn.ModuleDict()
        dec_in = []
        for i, s in enumerate(_STRIDES):
            if s in fusion_at and c.cross_fusion:
                # each layer fuses the running result with the prior features again
                self.fusion[str(s)] = nn.ModuleList(FusionMamba(rc[i], pc[i], **ssm)
                                                    for _ in range(fusion_at[s]))
                dec_in.append(rc[i])
            elif s in fusion_at:
                ch = rc[i] or pc[i]
                self.fusion[str(s)] = nn.ModuleList(SelfMamba(ch, **ssm) for _ in range(fusion_at[s]))
                dec_in.append(ch)
            else:
                dec_in.append(rc[i] + pc[i])
        self.decoder = Decoder(dec_in, channels=c.decoder_channels, conv=c.decoder_conv)
        self.head = AdaptiveBins(self.decoder.out_channels, bins=c.bins, embed=c.bins_embed,
                                 queries=c.bins_queries, patch=c.bins_patch, layers=c.bins_layers,
                                 heads=c.bins_heads, min_depth=c.min_depth, max_depth=c.max_depth)
        self.preprocess = Preprocess(c)

    def _features(self, rgb, prior):
        c = self.config
        x_rgb = (rgb - 0.5) / 0.25 if c.uses_rgb else None
        x_prior = (prior - 0.5) / 0.25 if c.uses_prior else None
        if c.coords:
            if c.uses_rgb:
                x_rgb = torch.cat([x_rgb, coord_channels(x_rgb)], dim=1)
            else:
                x_prior = torch.cat([x_prior, coord_channels(x_prior)], dim=1)
        fr = self.rgb_encoder(x_rgb) if c.uses_rgb else None
        fp = self.prior_encoder(x_prior) if c.uses_prior else None
        feats = []
        for i, s in enumerate(_STRIDES):
            layers = self.fusion[str(s)] if str(s) in self.fusion else None
            if layers is not None and fr is not None and fp is not None:
                x = fr[i]
                for layer in layers:
                    x = layer(x, fp[i])
            elif layers is not None:
                x = fr[i] if fr is not None else fp[i]
                for layer in layers:
                    x = layer(x)
            else:
                x = torch.cat([f[i] for f in (fr, fp) if f is not None], dim=1)
            feats.append(x)
        return feats

    def forward(self, rgb: torch.Tensor | None, prior: torch.Tensor | None = None) -> dict:
        c = self.config
        ref = rgb if rgb is not None else prior
        if ref is None or ref.ndim != 4:
            raise ValueError(f"expected (B, C, H, W) inputs, got {None if ref is None else tuple(ref.shape)}")
        if c.uses_rgb and (rgb is None or rgb.shape[1] != 3):
            raise ValueError(f"variant {c.variant!r} needs rgb (B, 3, H, W), got "
                             f"{None if rgb is None else tuple(rgb.shape)}")
        if c.uses_prior and (prior is None or prior.shape[1] != c.prior_channels):
            raise ValueError(f"variant {c.variant!r} needs prior (B, {c.prior_channels}, H, W), got "
                             f"{None if prior is None else tuple(prior.shape)}")
        low, centers = self.head(self.decoder(self._features(rgb, prior)))
        depth = F.interpolate(low, size=ref.shape[-2:], mode="bilinear", align_corners=False)
        return {"depth": depth, "depth_low": low, "centers": centers}

    @torch.inference_mode()
    def infer(self, rgb: np.ndarray, *, flip: bool = False) -> dict:
        """Depth of one image.

        Parameters
        ----------
        rgb : ndarray
            HxWx3 RGB, float in [0, 1] or uint8/uint16.
        flip : bool
            Horizontal-flip test-time averaging: the network also sees the mirrored image (one
            batch of two) and the mirrored-back depth is averaged with the plain one. The prior
            maps are mirrored rather than recomputed (AIS is mirror-symmetric: per-pixel colour,
            a square min filter and a Sobel magnitude, reflected borders).

        Returns
        -------
        DepthResult
            ``.depth``: float32 HxW (the input's size) **relative depth**, larger = farther, in
            [min_depth, max_depth]; ``.kind``: ``"relative"``; ``.info``: the variant.
        """
        rgb = as_float_rgb(rgb)
        x = self.preprocess(self.preprocess.resize(rgb), resize=False)
        net = self.inference_net()
        dev = next(net.parameters()).device
        def batch(name):
            if name not in x:
                return None
            t = x[name][None].to(dev)
            if flip:
                t = torch.cat([t, t.flip(-1)])
            return t.contiguous(memory_format=torch.channels_last)

        # the head's low-resolution depth is upsampled once, straight to the input's size
        out = net(batch("rgb") if self.config.uses_rgb else None, batch("prior"))["depth_low"]
        if flip:
            out = 0.5 * (out[:1] + out[1:].flip(-1))
        h, w = rgb.shape[:2]
        if out.shape[-2:] != (h, w):
            out = F.interpolate(out, size=(h, w), mode="bilinear", align_corners=False)
        return DepthResult(out[0, 0].float().cpu().numpy().astype(np.float32), "relative",
                           {"variant": self.config.variant})

    def inference_net(self) -> "DepthNet":
        """The network :meth:`infer` runs: an eval-mode copy of this one with every BatchNorm
        folded into the convolution before it and channels-last weights (the same function up
        to float rounding, ~1e-6; about 25 % less CPU time). Built on first use and again
        whenever a weight or buffer of this network has changed in place (an optimiser step,
        ``load_state_dict``, BatchNorm statistics in training, ``.to()``: each bumps a version
        counter or moves the storage); this network itself is not modified. Replacing
        parameter objects (``load_state_dict(assign=True)``) is not seen: build a new network.
        """
        cached = self.__dict__.get("_inference_cache")
        if cached is not None:
            tensors, key, net = cached
            if (tensors[0] is next(self.parameters())
                    and key == tuple((t.data_ptr(), t._version) for t in tensors)):
                return net
        import copy

        from torch.nn.utils.fusion import fuse_conv_bn_eval

        self.__dict__.pop("_inference_cache", None)  # never deep-copy an old copy along
        net = copy.deepcopy(self).eval()
        for mod in net.modules():
            if isinstance(mod, nn.Sequential):
                names = list(mod._modules)
                for a, b in zip(names, names[1:]):
                    conv, bn = mod._modules[a], mod._modules[b]
                    if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                        mod._modules[a] = fuse_conv_bn_eval(conv, bn)
                        mod._modules[b] = nn.Identity()
        net = net.to(memory_format=torch.channels_last)
        for p in net.parameters():
            p.requires_grad_(False)
        # stored outside nn.Module's registries: not a submodule, not in state_dict(); listing
        # the tensors costs ~2.5 ms, so they are listed once and only their versions read later
        tensors = [*self.parameters(), *self.buffers()]
        self.__dict__["_inference_cache"] = (tensors, tuple((t.data_ptr(), t._version) for t in tensors), net)
        return net


def count_parameters(model: nn.Module) -> int:
    """Number of parameters (all are on the forward path)."""
    return sum(p.numel() for p in model.parameters())


def create_model(config: ModelConfig | None = None) -> tuple[DepthNet, Preprocess]:
    """Build a randomly initialised network and its preprocessing for ``config`` (default: fused)."""
    config = config or ModelConfig()
    model = DepthNet(config)
    return model, model.preprocess


# -------------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: str | os.PathLike, model: DepthNet, *, extra: dict | None = None,
                    half: bool = False) -> Path:
    """Save weights with their config (atomically). ``half`` stores float16 (halves the size)."""
    sd = {k: (v.half() if half and v.is_floating_point() else v).detach().cpu().contiguous()
          for k, v in model.state_dict().items()}
    obj = {**header(CHECKPOINT_KIND), "config": model.config.to_dict(), "state_dict": sd, **(extra or {})}
    return save_checkpoint_file(path, obj)


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Load a supervised-network checkpoint dict safely (``weights_only=True``), refusing missing,
    corrupt, foreign or self-supervised files with :class:`InputError`."""
    return _read_checkpoint(path, kinds=(CHECKPOINT_KIND,))


def load_model(path: str | os.PathLike | None = None, *, config: ModelConfig | None = None,
               device: str = "cpu") -> tuple[DepthNet, Preprocess]:
    """Build the network stored in a checkpoint (default: the shipped ``fused`` model).

    Parameters
    ----------
    path : path, optional
        Checkpoint file; ``None`` loads :data:`DEFAULT_WEIGHTS` from inside the package.
    config : ModelConfig, optional
        If given, the checkpoint's config must equal it, else :class:`InputError` names the
        differing fields (a checkpoint from another config is refused).
    """
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    return model_from_checkpoint(read_checkpoint(path), path=path, config=config, device=device)


def model_from_checkpoint(obj: dict, *, path: str | os.PathLike = "checkpoint", config: ModelConfig | None = None,
                          device: str = "cpu") -> tuple[DepthNet, Preprocess]:
    """The network of a checkpoint dict already read by :func:`read_checkpoint` (see
    :func:`load_model`; ``path`` only names the file in error messages)."""
    try:
        ck_config = ModelConfig.from_dict(obj["config"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: invalid model config in checkpoint ({exc})") from None
    if config is not None and config != ck_config:
        diff = ", ".join(f"{k}: checkpoint {a!r} vs requested {b!r}"
                         for k, (a, b) in ck_config.diff(config).items())
        raise InputError(f"{path}: checkpoint was trained with another config ({diff})")
    model = DepthNet(ck_config)
    sd = obj.get("state_dict")
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise InputError(f"{path}: checkpoint holds no state_dict (a dict of tensors)")
    sd = {k: v.float() if v.is_floating_point() else v for k, v in sd.items()}
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as exc:
        # torch's first line only names the class; the second says which keys or shapes differ
        lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()] or [type(exc).__name__]
        what = lines[1] if len(lines) > 1 else lines[0]
        what = what if len(what) <= 200 else what[:200] + "..."
        raise InputError(f"{path}: weights do not match the checkpoint's config ({what})") from None
    model.to(device).eval()
    return model, model.preprocess


__all__ = ["DepthNet", "Preprocess", "create_model", "load_model", "model_from_checkpoint", "save_checkpoint",
           "read_checkpoint", "prior_stack", "count_parameters", "DEFAULT_WEIGHTS", "WEIGHTS_DIR",
           "PRIOR_CHANNELS"]
