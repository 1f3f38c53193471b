"""Tiny analytic scenes for the SSL tests: a textured plane (optionally plus a moving textured disc,
the "fish") seen by a pinhole camera from known poses. Exact depth by ray-plane intersection, so the
tests need neither files nor the synthetic-data renderer.

Frames are float32 HxWx3 RGB in [0, 1]; depth is z-depth (the target camera frame is the world frame).
"""

from __future__ import annotations

import numpy as np


def intrinsics(h: int, w: int, fov_deg: float = 60.0) -> np.ndarray:
    f = 0.5 * w / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]], np.float64)


def rodrigues(rvec) -> np.ndarray:
    r = np.asarray(rvec, np.float64)
    th = np.linalg.norm(r)
    if th < 1e-12:
        return np.eye(3)
    k = r / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def pose(rvec, t) -> np.ndarray:
    """4x4 T_{t->s}: a point P in the target (world) frame is R P + t in the source frame."""
    T = np.eye(4)
    T[:3, :3] = rodrigues(rvec)
    T[:3, 3] = t
    return T


def _texture(P: np.ndarray, seed: int) -> np.ndarray:
    """Band-limited colour texture of world points (..., 3): sums of sinusoids, values in [0.1, 0.9]."""
    rng = np.random.default_rng(seed)
    out = np.zeros(P.shape[:-1] + (3,), np.float64)
    for c in range(3):
        acc = np.zeros(P.shape[:-1])
        for _ in range(6):
            freq = rng.normal(size=3) * 6.0
            acc += np.sin(P @ freq + rng.uniform(0, 2 * np.pi))
        out[..., c] = acc / 6.0
    return 0.5 + 0.4 * np.tanh(out)


def render(K: np.ndarray, h: int, w: int, T_t2s: np.ndarray | None = None, *,
           plane=(0.0, 0.35, 1.0, 3.0), fish=None, seed: int = 0):
    """Render a view of the plane ``n . P = c`` (``plane = (nx, ny, nz, c)``, target frame).

    ``T_t2s`` is the pose of this view (None = the target view). ``fish = (center_xyz, radius)``
    adds a fronto-parallel textured disc (in the target frame's orientation) at that centre.

    Returns (rgb float32 HxWx3, depth float32 HxW z-depth in this view's frame, fish mask bool HxW).
    """
    T = np.eye(4) if T_t2s is None else np.asarray(T_t2s, np.float64)
    Tinv = np.linalg.inv(T)
    R, o = Tinv[:3, :3], Tinv[:3, 3]  # this view -> world: P_w = R P_v + o
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays_v = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d = rays_v @ R.T
    n, c = np.asarray(plane[:3], np.float64), float(plane[3])
    lam = (c - n @ o) / (d @ n)
    lam = np.where(lam > 0, lam, np.inf)
    P = o + lam[..., None] * d
    rgb = _texture(P, seed)
    is_fish = np.zeros((h, w), bool)
    if fish is not None:
        center, radius = np.asarray(fish[0], np.float64), float(fish[1])
        lam_f = (center[2] - o[2]) / d[..., 2]
        Pf = o + lam_f[..., None] * d
        is_fish = (np.linalg.norm(Pf[..., :2] - center[:2], axis=-1) < radius) & (lam_f > 0) & (lam_f < lam)
        tex = _texture((Pf - center) * 3.0, seed + 1)
        rgb = np.where(is_fish[..., None], tex, rgb)
        lam = np.where(is_fish, lam_f, lam)
    return rgb.astype(np.float32), lam.astype(np.float32), is_fish


def sequence(n: int, h: int, w: int, *, step=(0.0, 0.0, 0.08), rot=(0.0, 0.01, 0.0), seed: int = 0,
             plane=(0.0, 0.35, 1.0, 3.0)):
    """``n`` frames of a camera moving by a constant step (in its own frame) past the plane.

    Returns (frames list, depths list, K, poses list of 4x4 world->camera T_{0->i}).
    """
    K = intrinsics(h, w)
    step_T = np.linalg.inv(pose(rot, step))  # camera-to-previous-camera motion, inverted for world->cam
    frames, depths, poses = [], [], []
    T = np.eye(4)
    for _ in range(n):
        rgb, depth, _ = render(K, h, w, T, plane=plane, seed=seed)
        frames.append(rgb)
        depths.append(depth)
        poses.append(T.copy())
        T = step_T @ T
    return frames, depths, K, poses


def warp_pair(h: int, w: int):
    """Target and source views of the plane scene under one known small motion.

    Returns ``(I_t, D_t, I_s, K, T_t2s)`` as NumPy arrays: target image, target depth (m),
    source image, intrinsics (3x3) and the target-to-source pose (4x4).
    """
    K = intrinsics(h, w)
    T = pose([0.01, 0.03, -0.01], [0.05, -0.02, 0.15])
    I_t, D_t, _ = render(K, h, w)
    I_s, _, _ = render(K, h, w, T)
    return I_t, D_t, I_s, K, T
