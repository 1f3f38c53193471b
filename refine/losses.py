"""Supervised losses of ULAD-Depth (Sec. III-C, Eq. 4-11).

All take (B, 1, H, W) depth tensors (prediction and target in the same units, here relative depth
in (0, 1], larger = farther) and a boolean (B, 1, H, W) mask of pixels with ground truth; images
are (B, 3, H, W) RGB in [0, 1]. Each returns a scalar tensor.

Where the paper leaves a choice open, the choice made here is stated in the docstring:
sums of Eq. (4), (9) are taken as means (the weights of Eq. (11) then do not depend on the image
size), and the background light of Eq. (8) uses a soft version of the "farthest 0.1 %" selection
so that the attenuation loss has a gradient with respect to the predicted depth.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# Eq. (5) constants (alpha 10, lambda 0.85, "following [AdaBins]") and the Eq. (7)-(8) fractions
# (darkest 0.05 % discarded, next 0.1 % are M_dark; B from the farthest 0.1 %) have one home each
# in uwprior; the NumPy versions of the equations are there too (uwprior.attenuation).
from uwprior.attenuation import DARK_DISCARD, DARK_FRACTION, FAR_FRACTION
from uwprior.metrics import SILOG_ALPHA, SILOG_LAMBDA

#: Eq. (11) weights mu_L2, mu_S, mu_D, mu_E (ULAD-Depth, Sec. III-C)
LOSS_WEIGHTS = {"l2": 0.2, "silog": 0.6, "attenuation": 0.1, "edge": 0.1}
#: terms beyond the paper, off by default (weight 0; ``uwdepth train --loss-weight ssi=W``):
#: the scale-and-shift-invariant loss and gradient matching of Ranftl et al. (MiDaS, TPAMI 2022)
EXTRA_LOSS_WEIGHTS = {"ssi": 0.0, "grad": 0.0}
#: every weight :func:`total_loss` knows, with its default
ALL_LOSS_WEIGHTS = {**LOSS_WEIGHTS, **EXTRA_LOSS_WEIGHTS}


def _check(pred, target, mask):
    if pred.ndim != 4 or pred.shape[1] != 1:
        raise ValueError(f"pred must be (B, 1, H, W), got {tuple(pred.shape)}")
    if target.shape != pred.shape or mask.shape != pred.shape:
        raise ValueError(f"target {tuple(target.shape)} and mask {tuple(mask.shape)} must match "
                         f"pred {tuple(pred.shape)}")


def relative_target(depth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Ground truth divided by its per-image maximum over valid pixels -> relative depth in (0, 1].

    The network's bins head outputs relative depth in [1e-4, 1] (ULAD-Depth, Sec. III-B); metric
    labels are brought to that range this way. Invalid pixels become 1 (they are masked anyway).
    """
    _check(depth, depth, mask)
    big = torch.where(mask, depth, torch.zeros_like(depth)).flatten(1).amax(dim=1)
    big = big.clamp_min(1e-6).view(-1, 1, 1, 1)
    return torch.where(mask, depth / big, torch.ones_like(depth))


def l2_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """ULAD-Depth Eq. (4), the "L2 loss": squared error over valid pixels, as a mean. The paper
    writes a sum of per-pixel norms ||d^ - d||_2, which for a scalar depth is the absolute error;
    it names the term the L2 loss, and the squared error is what that name means in practice
    (the shipped networks were trained with this form)."""
    _check(pred, target, mask)
    n = mask.sum().clamp_min(1)
    return ((pred - target) ** 2 * mask).sum() / n


def silog_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, *,
               alpha: float = SILOG_ALPHA, lam: float = SILOG_LAMBDA,
               eps: float = 1e-6) -> torch.Tensor:
    """Eq. (5): alpha * sqrt(mean g^2 - lam * (mean g)^2), g = log pred - log target.

    Computed per image over its K valid pixels and averaged over the batch; with ``lam = 1`` it is
    invariant to a per-image scale of ``pred``. Images without valid pixels are skipped.
    """
    _check(pred, target, mask)
    m = mask.float()
    g = (torch.log(pred.clamp_min(eps)) - torch.log(target.clamp_min(eps))) * m
    k = m.flatten(1).sum(1)
    ok = k > 0
    if not ok.any():
        return pred.sum() * 0.0
    k = k[ok]
    g = g.flatten(1)[ok]
    mean_sq = (g ** 2).sum(1) / k
    mean = g.sum(1) / k
    var = (mean_sq - lam * mean ** 2).clamp_min(1e-12)
    return alpha * torch.sqrt(var).mean()


def dark_indices(gray: torch.Tensor, discard: float = DARK_DISCARD,
                 fraction: float = DARK_FRACTION) -> torch.Tensor:
    """M_dark of Eq. (7) on a flat (N,) intensity: the torch twin of
    :func:`uwprior.attenuation.dark_pixels` (same pixels; tests/test_attenuation.py)."""
    n = gray.numel()
    k_skip = int(round(discard * n))
    k_take = max(1, int(round(fraction * n)))
    idx = torch.topk(gray, min(n, k_skip + k_take), largest=False, sorted=True).indices
    return idx[k_skip:k_skip + k_take]


def soft_far_background(image: torch.Tensor, depth: torch.Tensor, *,
                        fraction: float = FAR_FRACTION, temperature: float = 0.01) -> torch.Tensor:
    """Background light B^c of Eq. (8) from the farthest ``fraction`` of ``depth``, softly.

    The paper's B is the mean colour of the farthest 0.1 % pixels of the predicted depth; that
    selection has no gradient. Here each pixel weighs sigmoid((d - q) / (temperature * range))
    with q the depth of the k-th farthest pixel (k = 0.1 %), so the weights are ~1 on the farthest
    pixels, ~0 elsewhere, and the depth gets a gradient; ``temperature -> 0`` is the hard mean of
    :func:`uwprior.attenuation.far_pixels` (tests/test_attenuation.py).

    image (3, N), depth (N,) -> B (3,).
    """
    k = max(1, int(round(fraction * depth.numel())))
    d = depth
    q = torch.topk(d.detach(), k).values[-1]
    span = (d.detach().max() - d.detach().min()).clamp_min(1e-6)
    w = torch.sigmoid((d - q) / (temperature * span))
    return (image * w).sum(1) / w.sum().clamp_min(1e-6)


def beta_maps(pixels: torch.Tensor, background: torch.Tensor, *, eps: float = 1e-3) -> torch.Tensor:
    """Eq. (8) at given pixels: [beta^{G,R}, beta^{B,R}] -> (2, K).

    beta^{c,R} = ln(B^c (B^R - I^R) / (B^R (B^c - I^c))) = d (beta_c - beta_R) under J = 0, which
    is < 0 when red attenuates fastest. Both differences are clamped at ``eps`` (a pixel brighter
    than the background has no J = 0 explanation; its ratio is then bounded, not NaN as in the
    NumPy :func:`uwprior.attenuation.beta_ratio_maps`, which it equals where both are defined).
    """
    Bv = background.clamp_min(eps)
    num = Bv[1:, None] * (Bv[0] - pixels[0]).clamp_min(eps)[None]        # B^c (B^R - I^R)
    den = Bv[0] * (Bv[1:, None] - pixels[1:]).clamp_min(eps)             # B^R (B^c - I^c)
    return torch.log(num / den)


def attenuation_prior_loss(image: torch.Tensor, pred: torch.Tensor, *,
                           discard: float = DARK_DISCARD, dark_fraction: float = DARK_FRACTION,
                           far_fraction: float = FAR_FRACTION, temperature: float = 0.01,
                           eps: float = 1e-3) -> torch.Tensor:
    """Attenuation prior loss L_ULAD, Eq. (7)-(9) of ULAD-Depth.

    Per image: M_dark = the darkest 0.1 % of pixels by mean intensity after discarding the
    darkest 0.05 % (where J ~ 0); B from the farthest 0.1 % of the **predicted** depth
    (:func:`soft_far_background`); loss = mean over M_dark of ReLU(beta^{G,R}) + ReLU(beta^{B,R})
    (:func:`beta_maps`). The paper's Eq. (9) indexes the sum by M_far; the maps are only defined
    under J = 0, i.e. on M_dark, which is what is used here. Zero when the prediction puts the
    background where the image says far is; grows when the depth order is wrong.

    image (B, 3, H, W) in [0, 1], pred (B, 1, H, W) relative depth (larger = farther).
    """
    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image must be (B, 3, H, W), got {tuple(image.shape)}")
    if pred.ndim != 4 or pred.shape[1] != 1 or pred.shape[-2:] != image.shape[-2:]:
        raise ValueError(f"pred must be (B, 1, H, W) of the image's size, got {tuple(pred.shape)}")
    losses = []
    for img, d in zip(image.flatten(2), pred.flatten(1)):
        dark = dark_indices(img.detach().mean(0), discard, dark_fraction)
        B = soft_far_background(img, d, fraction=far_fraction, temperature=temperature)
        beta = beta_maps(img[:, dark], B, eps=eps)
        losses.append(F.relu(beta).sum(0).mean())
    return torch.stack(losses).mean()


def edge_weights(image: torch.Tensor, *, size: int = 3) -> torch.Tensor:
    """G(I) of Eq. (10), the edge weight map -> (B, 1, H, W) in [0, 1], no gradient.

    The paper names "gradient computation and morphological erosion"; this is the morphological
    gradient of the gray image, dilation minus erosion over a ``size`` x ``size`` window,
    normalised per image by its maximum. (A Sobel magnitude followed by an erosion would erase the
    two-pixel-wide response of every step edge.)
    """
    with torch.no_grad():
        gray = image.mean(1, keepdim=True)
        p = size // 2
        padded = F.pad(gray, (p, p, p, p), mode="replicate")
        grad = _box_max(padded, size) + _box_max(-padded, size)
        return grad / grad.flatten(1).amax(1).clamp_min(1e-6).view(-1, 1, 1, 1)


def _box_max(x: torch.Tensor, size: int) -> torch.Tensor:
    """``F.max_pool2d(x, size, stride=1)`` (no padding) as a separable running maximum over
    shifted views: the same values, ~20x faster on CPU than max_pool2d, which also builds indices."""
    h, w = x.shape[-2] - size + 1, x.shape[-1] - size + 1
    rows = x[..., :, :w]
    for i in range(1, size):
        rows = torch.maximum(rows, x[..., :, i:i + w])
    out = rows[..., :h, :]
    for i in range(1, size):
        out = torch.maximum(out, rows[..., i:i + h, :])
    return out


def edge_loss(image: torch.Tensor, pred: torch.Tensor, target: torch.Tensor,
              mask: torch.Tensor, *, size: int = 3) -> torch.Tensor:
    """Eq. (10): sum_x G(I(x)) |pred - target| / (W H), over valid pixels (invalid ones count 0)."""
    _check(pred, target, mask)
    w = edge_weights(image, size=size)
    return (w * (pred - target).abs() * mask).mean()


def align_scale_shift(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """``s * pred + t`` with per-image (s, t) = argmin sum_valid (s pred + t - target)^2.

    The closed-form least-squares fit of Ranftl et al. (MiDaS, TPAMI 2022, Sec. 5, "scale- and
    shift-invariant losses"), the same alignment as ``uwdepth evaluate --align lstsq``. (s, t) are
    functions of ``pred``, so the gradient flows through them as in that paper. s may be negative
    (an inverted order fits too): the order is left to Eq. (11)'s terms. An image with
    fewer than two valid pixels or a constant prediction gets s = 1, t = 0.
    """
    _check(pred, target, mask)
    m = mask.flatten(1).to(pred.dtype)
    x, y = pred.flatten(1), target.flatten(1)
    n = m.sum(1)
    sx, sy = (m * x).sum(1), (m * y).sum(1)
    sxx, sxy = (m * x * x).sum(1), (m * x * y).sum(1)
    det = n * sxx - sx * sx
    ok = (n >= 2) & (det > 1e-12 * n.clamp_min(1) ** 2)
    safe = torch.where(ok, det, torch.ones_like(det))
    s = torch.where(ok, (n * sxy - sx * sy) / safe, torch.ones_like(det))
    t = torch.where(ok, (sxx * sy - sx * sxy) / safe, torch.zeros_like(det))
    return s.view(-1, 1, 1, 1) * pred + t.view(-1, 1, 1, 1)


def ssi_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Scale-and-shift-invariant loss: mean |s pred + t - target| over valid pixels after the
    per-image least-squares alignment of :func:`align_scale_shift` (Ranftl et al., MiDaS, Sec. 5;
    the absolute residual, their robust choice, with their least-squares alignment).

    Zero for any prediction that is an affine function of the target; on relative depth (larger =
    farther) it scores exactly what ``uwdepth evaluate --align lstsq`` aligns for.
    """
    r = (align_scale_shift(pred, target, mask) - target).abs() * mask
    return r.sum() / mask.sum().clamp_min(1)


def gradient_matching_loss(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, *,
                           scales: int = 4) -> torch.Tensor:
    """Multi-scale gradient matching of Ranftl et al. (MiDaS, Sec. 5, after Li & Snavely's
    MegaDepth): with R = aligned pred - target, the mean over ``scales`` of
    sum (|d_x R| + |d_y R|) / (valid pixels), at strides 1, 2, 4, 8, counting only differences
    between two valid pixels. Penalises blurred or shifted depth edges that a per-pixel loss
    tolerates; zero for an affine function of the target.
    """
    r = (align_scale_shift(pred, target, mask) - target) * mask
    m = mask.to(pred.dtype)
    total = pred.sum() * 0.0
    for k in range(scales):
        step = 2 ** k
        rk, mk = r[..., ::step, ::step], m[..., ::step, ::step]
        if rk.shape[-1] < 2 or rk.shape[-2] < 2:
            break
        gx = (rk[..., :, 1:] - rk[..., :, :-1]).abs() * (mk[..., :, 1:] * mk[..., :, :-1])
        gy = (rk[..., 1:, :] - rk[..., :-1, :]).abs() * (mk[..., 1:, :] * mk[..., :-1, :])
        total = total + (gx.sum() + gy.sum()) / mk.sum().clamp_min(1)
    return total / scales


def total_loss(image: torch.Tensor, pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor,
               *, weights: dict | None = None) -> tuple[torch.Tensor, dict]:
    """Eq. (11): mu_L2 L2 + mu_S SILog + mu_D L_ULAD + mu_E L_Edge with weights 0.2/0.6/0.1/0.1,
    plus ``ssi`` (:func:`ssi_loss`) and ``grad`` (:func:`gradient_matching_loss`), weight 0 by
    default (:data:`EXTRA_LOSS_WEIGHTS`).

    Returns the total and a dict of the detached parts (floats) for logging. A weight of 0 skips
    its term.
    """
    w = {**ALL_LOSS_WEIGHTS, **(weights or {})}
    parts = {}
    if w["l2"]:
        parts["l2"] = l2_loss(pred, target, mask)
    if w["silog"]:
        parts["silog"] = silog_loss(pred, target, mask)
    if w["attenuation"]:
        parts["attenuation"] = attenuation_prior_loss(image, pred)
    if w["edge"]:
        parts["edge"] = edge_loss(image, pred, target, mask)
    if w["ssi"]:
        parts["ssi"] = ssi_loss(pred, target, mask)
    if w["grad"]:
        parts["grad"] = gradient_matching_loss(pred, target, mask)
    total = sum(w[k] * v for k, v in parts.items())
    return total, {k: float(v.detach()) for k, v in parts.items()}
