"""View synthesis for self-supervised depth: back-project, rigid transform, project, sample.

Implements Yang et al. 2022, Eq. 1, ``p_s ~ K T_{t->s} D(p_t) K^-1 p_t``, followed by
differentiable bilinear sampling of the source frame at ``p_s``.

Conventions
-----------
* Pixel coordinates: ``u`` = column, ``v`` = row, the centre of pixel (row i, column j) is at
  ``(u, v) = (j, i)``; the intrinsics ``K`` use the same convention (``cx`` ~ (W - 1) / 2).
* Depth is metric-like depth along the optical axis (z), larger = farther; (B, 1, H, W).
* ``T_t2s`` (B, 4, 4) maps points in the target camera frame into the source camera frame.
* Camera axes: x right, y down, z forward (OpenCV).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# Points closer than this to the camera plane are treated as behind it (avoids division by ~0).
_EPS_Z = 1e-3


def _check_bchw(x: torch.Tensor, name: str, channels: int | None = None) -> None:
    if x.ndim != 4 or (channels is not None and x.shape[1] != channels):
        want = f"(B, {channels}, H, W)" if channels is not None else "(B, C, H, W)"
        raise ValueError(f"{name}: expected {want}, got {tuple(x.shape)}")


def _check_k(K: torch.Tensor, batch: int) -> None:
    if K.ndim != 3 or K.shape[1:] != (3, 3) or K.shape[0] not in (1, batch):
        raise ValueError(f"K: expected (B, 3, 3) or (1, 3, 3), got {tuple(K.shape)}")


def pixel_grid(height: int, width: int, *, device=None, dtype=torch.float32) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W): rows u (column index), v (row index), 1."""
    v, u = torch.meshgrid(torch.arange(height, device=device, dtype=dtype),
                          torch.arange(width, device=device, dtype=dtype), indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Lift every pixel to a 3-D point in its camera frame: ``P = D(p) K^-1 p``.

    Parameters
    ----------
    depth : Tensor (B, 1, H, W)
        Depth along the optical axis (z), > 0.
    K : Tensor (B, 3, 3)
        Pinhole intrinsics in pixels.

    Returns
    -------
    Tensor (B, 3, H*W)
        Camera-frame points, same units as ``depth``.
    """
    _check_bchw(depth, "depth", 1)
    b, _, h, w = depth.shape
    _check_k(K, b)
    pix = pixel_grid(h, w, device=depth.device, dtype=depth.dtype)
    rays = torch.linalg.inv(K) @ pix  # (B, 3, HW), z component = 1
    return rays * depth.reshape(b, 1, h * w)


def transform(points: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """Apply a rigid transform (B, 4, 4) to points (B, 3, N)."""
    if points.ndim != 3 or points.shape[1] != 3:
        raise ValueError(f"points: expected (B, 3, N), got {tuple(points.shape)}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T: expected (B, 4, 4), got {tuple(T.shape)}")
    return T[:, :3, :3] @ points + T[:, :3, 3:]


def project(points: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project camera-frame points (B, 3, N) with K; returns pixel coords (B, 2, N) and z (B, 1, N).

    Points with z <= 1e-3 get a clamped z, so their pixel coordinates are finite but meaningless:
    use the returned z to mask them (:func:`warp` does).
    """
    _check_k(K, points.shape[0])
    cam = K @ points
    z = cam[:, 2:3]
    uv = cam[:, :2] / z.clamp(min=_EPS_Z)
    return uv, points[:, 2:3]


def pixels_to_grid(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates (B, 2, H*W) -> ``grid_sample`` grid (B, H, W, 2) in [-1, 1], align_corners=False."""
    b = uv.shape[0]
    gx = (2.0 * uv[:, 0] + 1.0) / width - 1.0
    gy = (2.0 * uv[:, 1] + 1.0) / height - 1.0
    return torch.stack([gx, gy], -1).reshape(b, height, width, 2)


def sample(image: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample ``image`` (B, C, H, W) at pixel coordinates ``uv`` (B, 2, H*W) (border padding)."""
    _check_bchw(image, "image")
    b, c, h, w = image.shape
    grid = pixels_to_grid(uv, h, w)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=False)


def rigid_correspondence(depth_t: torch.Tensor, T_t2s: torch.Tensor, K: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Yang et al. 2022, Eq. 1: where each target pixel lands in the source view.

    Returns
    -------
    uv_s : Tensor (B, 2, H*W)
        Source pixel coordinates ``p_s^d``.
    points_s : Tensor (B, 3, H*W)
        The target points in the source camera frame ``P_s^d`` (units of ``depth_t``).
    valid : Tensor (B, 1, H, W) bool
        In front of the source camera and inside the source image.
    """
    _check_bchw(depth_t, "depth_t", 1)
    b, _, h, w = depth_t.shape
    points_s = transform(backproject(depth_t, K), T_t2s)
    uv_s, z = project(points_s, K)
    inside = ((uv_s[:, 0] >= -0.5) & (uv_s[:, 0] <= w - 0.5)
              & (uv_s[:, 1] >= -0.5) & (uv_s[:, 1] <= h - 0.5) & (z[:, 0] > _EPS_Z))
    return uv_s, points_s, inside.reshape(b, 1, h, w)


def warp(source: torch.Tensor, depth_t: torch.Tensor, T_t2s: torch.Tensor, K: torch.Tensor
         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Reconstruct the target view from a source frame (Yang et al. 2022, Eq. 1 + bilinear sampling).

    Parameters
    ----------
    source : Tensor (B, C, H, W)
        Source frame ``I_s``.
    depth_t : Tensor (B, 1, H, W)
        Depth of the target frame.
    T_t2s : Tensor (B, 4, 4)
        Target-to-source camera transform.
    K : Tensor (B, 3, 3)

    Returns
    -------
    warped : Tensor (B, C, H, W)
        ``\\hat I_t``.
    valid : Tensor (B, 1, H, W) bool
        Pixels whose correspondence lies inside the source image and in front of the camera.
    """
    uv_s, _, valid = rigid_correspondence(depth_t, T_t2s, K)
    return sample(source, uv_s), valid


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: rotation vectors (B, 3) (radians, axis * angle) -> rotation matrices (B, 3, 3)."""
    if axis_angle.ndim != 2 or axis_angle.shape[1] != 3:
        raise ValueError(f"axis_angle: expected (B, 3), got {tuple(axis_angle.shape)}")
    theta2 = (axis_angle * axis_angle).sum(1, keepdim=True)
    theta = torch.sqrt(theta2 + 1e-12)
    # Series expansions near 0 keep the map smooth and its gradient finite at the identity.
    small = theta2 < 1e-8
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    bcoef = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / (theta2 + 1e-12))
    x, y, z = axis_angle[:, 0], axis_angle[:, 1], axis_angle[:, 2]
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], 1).reshape(-1, 3, 3)
    eye = torch.eye(3, dtype=axis_angle.dtype, device=axis_angle.device).expand_as(k)
    return eye + a[:, :, None] * k + bcoef[:, :, None] * (k @ k)


def pose_to_matrix(axis_angle: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """6-DoF pose (rotation vector (B, 3), translation (B, 3)) -> homogeneous transform (B, 4, 4)."""
    if translation.ndim != 2 or translation.shape[1] != 3:
        raise ValueError(f"translation: expected (B, 3), got {tuple(translation.shape)}")
    b = axis_angle.shape[0]
    T = torch.zeros(b, 4, 4, dtype=axis_angle.dtype, device=axis_angle.device)
    T[:, :3, :3] = axis_angle_to_matrix(axis_angle)
    T[:, :3, 3] = translation
    T[:, 3, 3] = 1.0
    return T


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms (B, 4, 4): ``[R t; 0 1]^-1 = [R^T -R^T t; 0 1]``."""
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"T: expected (B, 4, 4), got {tuple(T.shape)}")
    Rt = T[:, :3, :3].transpose(1, 2)
    out = torch.zeros_like(T)
    out[:, :3, :3] = Rt
    out[:, :3, 3:] = -Rt @ T[:, :3, 3:]
    out[:, 3, 3] = 1.0
    return out


def scale_intrinsics(K, *, from_size: tuple[int, int], to_size: tuple[int, int]):
    """Rescale a 3x3 intrinsics matrix (numpy or torch) for an image resized from (H0, W0) to (H, W).

    With pixel centres at integer coordinates, ``u' = (u + 0.5) * W / W0 - 0.5``.
    """
    (h0, w0), (h, w) = from_size, to_size
    sx, sy = w / w0, h / h0
    out = K.clone() if isinstance(K, torch.Tensor) else K.copy()
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out
