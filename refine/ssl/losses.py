"""Self-supervised losses of Yang et al. 2022 (Sec. 3.4) on top of Monodepth2.

All image tensors are (B, C, H, W) in [0, 1]; all per-pixel error maps are (B, 1, H, W).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from uwprior.colour import LUMA_BT601

from .geometry import sample

#: Weight of SSIM against L1 in the photometric error, Yang et al. 2022, Eq. 2 (from Monodepth2).
ALPHA = 0.85
#: SSIM stabilisers for signals in [0, 1] (Wang et al. 2004: (0.01 L)^2, (0.03 L)^2 with L = 1).
_C1 = 0.01 ** 2
_C2 = 0.03 ** 2
#: Auto-masking tie breaker (Monodepth2): a tiny noise on the identity error so that exact ties
#: on textureless pixels go to "static".
_IDENTITY_NOISE = 1e-5
#: The 3x3 Sobel response to a unit step is 4; dividing by it keeps gradient maps in [0, 1],
#: the range the SSIM constants assume.
_SOBEL_NORM = 4.0


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3x3 windows (reflection padding), (B, C, H, W) -> (B, C, H, W), in [-1, 1]."""
    if x.shape != y.shape or x.ndim != 4:
        raise ValueError(f"ssim: x and y must be equal (B, C, H, W), got {tuple(x.shape)}, {tuple(y.shape)}")
    xp = F.pad(x, (1, 1, 1, 1), mode="reflect")
    yp = F.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(xp, 3, 1)
    mu_y = F.avg_pool2d(yp, 3, 1)
    sxx = F.avg_pool2d(xp * xp, 3, 1) - mu_x * mu_x
    syy = F.avg_pool2d(yp * yp, 3, 1) - mu_y * mu_y
    sxy = F.avg_pool2d(xp * yp, 3, 1) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _C1) * (2 * sxy + _C2)
    den = (mu_x * mu_x + mu_y * mu_y + _C1) * (sxx + syy + _C2)
    return num / den


def photometric_error(pred: torch.Tensor, target: torch.Tensor, *, alpha: float = ALPHA) -> torch.Tensor:
    """Yang et al. 2022, Eq. 2 per pixel: ``alpha/2 (1 - SSIM) + (1 - alpha) |pred - target|_1``, channel mean.

    Returns (B, 1, H, W), >= 0; 0 iff the images agree (and locally in structure).
    """
    l1 = (pred - target).abs().mean(1, keepdim=True)
    s = (0.5 * alpha) * (1.0 - ssim(pred, target)).mean(1, keepdim=True)
    return s + (1.0 - alpha) * l1


def sobel_gradient(image: torch.Tensor) -> torch.Tensor:
    """Sobel gradient magnitude of the luma of an RGB (or 1-channel) image, /4 so that it lies in [0, ~1].

    The gradient map ``g`` of Yang et al. 2022, Eq. 7 (Sec. 3.2: "The Sobel operator is applied to obtain the
    gradient map"). (B, 3 or 1, H, W) -> (B, 1, H, W), replicate padding.
    """
    if image.ndim != 4 or image.shape[1] not in (1, 3):
        raise ValueError(f"sobel_gradient: expected (B, 1|3, H, W), got {tuple(image.shape)}")
    if image.shape[1] == 3:
        w = torch.from_numpy(LUMA_BT601).to(dtype=image.dtype, device=image.device)
        image = (image * w[None, :, None, None]).sum(1, keepdim=True)
    kx = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]],
                      dtype=image.dtype, device=image.device)
    k = torch.stack([kx, kx.t()])[:, None]
    g = F.conv2d(F.pad(image, (1, 1, 1, 1), mode="replicate"), k)
    return torch.sqrt((g * g).sum(1, keepdim=True) + 1e-12) / _SOBEL_NORM


def min_reprojection(errors: list[torch.Tensor], identity: list[torch.Tensor] | None = None,
                     masks: list[torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-pixel minimum over source frames with Monodepth2 auto-masking and optional per-source masks.

    Parameters
    ----------
    errors : list of (B, 1, H, W)
        Photometric error of each warped source against the target.
    identity : list of (B, 1, H, W), optional
        Error of each *unwarped* source against the target. A pixel whose best identity error is
        below its best reprojection error looks static relative to the camera and is dropped
        (auto-masking, Godard et al. 2019 Sec. 3.3).
    masks : list of bool (B, 1, H, W), optional
        Per-source usable pixels (e.g. the occlusion mask M of Eq. 3 and the in-image check). A
        source is not eligible for the minimum where its mask is False.

    Returns
    -------
    best : (B, 1, H, W)
        The minimum reprojection error.
    index : (B, 1, H, W) long
        Which source attained it.
    keep : (B, 1, H, W) bool
        Pixels that enter the loss (some source usable, and not auto-masked).
    """
    err = torch.cat(errors, 1)
    if masks is not None:
        ok = torch.cat(masks, 1)
        err = torch.where(ok, err, torch.full_like(err, 1e4))
        keep = ok.any(1, keepdim=True)
    else:
        keep = torch.ones_like(err[:, :1], dtype=torch.bool)
    best, index = err.min(1, keepdim=True)
    if identity is not None:
        ident = torch.cat(identity, 1)
        ident = ident + _IDENTITY_NOISE * torch.randn_like(ident).abs()
        keep = keep & (best < ident.min(1, keepdim=True).values)
    return best, index, keep


def masked_mean(x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over pixels where ``keep``; 0 (with gradient) when nothing is kept."""
    k = keep.to(x.dtype)
    return (x * k).sum() / k.sum().clamp(min=1.0)


def smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness, Yang et al. 2022, Eq. 4 (Monodepth2 form, on mean-normalised disparity).

    ``mean(|d_x D*| exp(-|d_x I|) + |d_y D*| exp(-|d_y I|))`` with ``D* = D / mean(D)``; the
    normalisation (Wang et al. 2018, used by Monodepth2) stops the loss from shrinking the depth scale.
    """
    d = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy = (d[..., 1:, :] - d[..., :-1, :]).abs()
    ix = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(1, keepdim=True)
    iy = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def flow_correspondence(flow: torch.Tensor) -> torch.Tensor:
    """Target pixel + optical flow -> source pixel coordinates ``p_s^f`` (B, 2, H*W); flow (B, 2, H, W) = (du, dv)."""
    if flow.ndim != 4 or flow.shape[1] != 2:
        raise ValueError(f"flow: expected (B, 2, H, W), got {tuple(flow.shape)}")
    b, _, h, w = flow.shape
    v, u = torch.meshgrid(torch.arange(h, dtype=flow.dtype, device=flow.device),
                          torch.arange(w, dtype=flow.dtype, device=flow.device), indexing="ij")
    return (torch.stack([u, v])[None] + flow).reshape(b, 2, h * w)


def consistency(uv_depth: torch.Tensor, points_depth: torch.Tensor, flow: torch.Tensor,
                K: torch.Tensor, keep: torch.Tensor, *, camera_space: bool = True
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth/optical-flow consistency, Yang et al. 2022 Eqs. 5 and 6.

    Parameters
    ----------
    uv_depth : (B, 2, H*W)
        ``p_s^d``, the source pixel of each target pixel from depth and pose (Eq. 1).
    points_depth : (B, 3, H*W)
        ``P_s^d``, the target points in the source camera frame from depth and pose.
    flow : (B, 2, H, W)
        Optical flow target -> source in pixels, giving ``p_s^f = p_t + w``.
    K : (B, 3, 3)
    keep : bool (B, 1, H, W)
        Pixels that count: the occlusion mask M (Eq. 3) and the in-image check.
    camera_space : bool
        Include ``L_cc`` (Eq. 6).

    Returns
    -------
    l_ci, l_cc : Tensor
        Mean Euclidean distance over kept pixels: ``L_ci`` in pixels and ``L_cc`` in units of the
        mean target depth (0 if ``camera_space`` is False).

    Notes
    -----
    ``P_s^f`` is the ray through ``p_s^f`` at the depth of ``P_s^d`` (the flow gives no depth of
    its own), so ``|P_s^d - P_s^f| = z_s |K^-1 (p_s^d - p_s^f)|``. Both are divided by the mean
    target depth: monocular depth and translation share one unknown scale and an unnormalised
    camera-space distance would be reduced by shrinking that scale towards zero.
    """
    b = uv_depth.shape[0]
    uv_flow = flow_correspondence(flow)
    k = keep.reshape(b, 1, -1).to(uv_depth.dtype)
    norm = k.sum().clamp(min=1.0)
    l_ci = (torch.linalg.vector_norm(uv_depth - uv_flow, dim=1, keepdim=True) * k).sum() / norm
    if not camera_space:
        return l_ci, torch.zeros((), dtype=uv_depth.dtype, device=uv_depth.device)
    z = points_depth[:, 2:3]
    ones = torch.ones_like(uv_flow[:, :1])
    rays_f = torch.linalg.inv(K) @ torch.cat([uv_flow, ones], 1)
    P_f = rays_f * z
    scale = (z * k).sum((1, 2), keepdim=True) / k.sum((1, 2), keepdim=True).clamp(min=1.0)
    diff = (points_depth - P_f) / scale.clamp(min=1e-6)
    l_cc = (torch.linalg.vector_norm(diff, dim=1, keepdim=True) * k).sum() / norm
    return l_ci, l_cc


def occlusion_mask(image1: torch.Tensor, image2: torch.Tensor, flow_fw: torch.Tensor,
                   flow_bw: torch.Tensor, *, flow_th: float = 1.0, photo_th: float = 0.1
                   ) -> torch.Tensor:
    """Non-occlusion mask M of Yang et al. 2022, Eq. 3 (1 = usable, 0 = occluded / inconsistent).

    ``M = [|w^f(x) + w^b(x + w^f(x))| < Th] and [|I_1(x) - I_2(x + w^f(x))| < Th]``.

    Parameters
    ----------
    image1, image2 : (B, C, H, W) in [0, 1]
        ``I_1`` (the target) and ``I_2`` (the source).
    flow_fw : (B, 2, H, W)
        ``w^f``, flow from ``I_1`` to ``I_2`` in pixels.
    flow_bw : (B, 2, H, W)
        ``w^b``, flow from ``I_2`` to ``I_1``.
    flow_th : float
        Forward-backward threshold in pixels; the paper's Th = 1.
    photo_th : float
        Threshold on the channel-mean absolute difference, images in [0, 1]. The paper states
        Th = 1 for both checks without the intensity scale; on [0, 1] images 1 would accept
        everything and on [0, 255] it would reject almost every noisy underwater pixel, so the
        photometric threshold is a separate option (0.1 ~ 25 grey levels).

    Returns
    -------
    bool (B, 1, H, W)
        Also False where ``x + w^f(x)`` leaves the image.
    """
    if image1.shape != image2.shape:
        raise ValueError(f"occlusion_mask: image shapes differ, {tuple(image1.shape)} vs {tuple(image2.shape)}")
    if flow_fw.shape != flow_bw.shape or flow_fw.shape[1] != 2:
        raise ValueError(f"occlusion_mask: flows must be (B, 2, H, W), got {tuple(flow_fw.shape)}, {tuple(flow_bw.shape)}")
    b, _, h, w = image1.shape
    uv = flow_correspondence(flow_fw)
    bw_at = sample(flow_bw, uv)
    i2_at = sample(image2, uv)
    fb = torch.linalg.vector_norm(flow_fw + bw_at, dim=1, keepdim=True)
    photo = (image1 - i2_at).abs().mean(1, keepdim=True)
    inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5))
    return (fb < flow_th) & (photo < photo_th) & inside.reshape(b, 1, h, w)
