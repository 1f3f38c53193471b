"""Plain NumPy twins of the synthetic-scene kernels (slow; for tests): each computes the quantity of
its compiled counterpart in :mod:`uwprior.synth.raycast` / :mod:`uwprior.synth.noise` another way.
"""

from __future__ import annotations

import numpy as np

from ._raycast_kernels import MAT_MIN, TRI_MIN
from .camera import Camera
from .raycast import AO_SAMPLES, NEAR_M, _check_ao, _check_mesh, ao_kernel, mip_atlas


def to_camera_reference(vertices_world: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Plain NumPy twin of :func:`to_camera`."""
    T = np.asarray(cam_to_world, np.float64)
    return np.einsum("nj,jk->nk", np.asarray(vertices_world, np.float64) - T[:3, 3], T[:3, :3])


def rasterize_reference(vertices_cam: np.ndarray, faces: np.ndarray, camera: Camera, *,
                        near: float = NEAR_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain NumPy twin of :func:`rasterize`: ray-triangle intersection (Moller & Trumbore 1997)
    of every pixel ray (x, y, 1), keeping the nearest hit with z >= ``near``. Slow; for tests."""
    v, f = _check_mesh(vertices_cam, faces)
    d = camera.rays().reshape(-1, 3).astype(np.float64)
    best = np.full(len(d), np.inf)
    fid = np.full(len(d), -1, np.int32)
    bb = np.zeros((len(d), 2))
    for k, (a, b, c) in enumerate(f):
        e1, e2 = v[b] - v[a], v[c] - v[a]
        p = np.cross(d, e2)
        det = p @ e1
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = -v[a]  # ray origin is the camera centre
        u = (p @ s) * inv
        q = np.cross(s, e1)
        vv = (d @ q) * inv
        t = (q @ e2) * inv  # ray z component is 1, so t is the z-depth
        hit = ok & (u >= 0) & (vv >= 0) & (u + vv <= 1) & (t >= near) & (t < best)
        best[hit], fid[hit] = t[hit], k
        bb[hit, 0], bb[hit, 1] = u[hit], vv[hit]
    shape = (camera.height, camera.width)
    depth = np.where(fid >= 0, best, 0.0).astype(np.float32).reshape(shape)
    return depth, fid.reshape(shape), bb.astype(np.float32).reshape(shape + (2,))


def shade_reference(face, bary, depth, faces, vertices, normals, tint, materials, textures,
                    tile_m, camera: Camera, eye) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain NumPy twin of :func:`shade` (vectorised over pixels, same sampling rules)."""
    faces = np.asarray(faces, np.int64)
    textures = np.asarray(textures, np.float32)
    atlas, offs, nlev = mip_atlas(textures)
    s0 = textures.shape[1]
    tile_m = np.asarray(tile_m, np.float64)
    hit = face >= 0
    f = face[hit]
    wb, wc = bary[hit, 0].astype(np.float64), bary[hit, 1].astype(np.float64)
    wa = 1 - wb - wc
    tri = faces[f]

    def interp(attr, dtype=np.float32):
        attr = np.asarray(attr, dtype).astype(np.float64)  # the kernel reads attributes as float32
        return wa[:, None] * attr[tri[:, 0]] + wb[:, None] * attr[tri[:, 1]] + wc[:, None] * attr[tri[:, 2]]

    p, n = interp(vertices, np.float64), interp(normals)
    n = n / (np.linalg.norm(n, axis=1, keepdims=True) + 1e-12)
    n[((np.asarray(eye, np.float64).reshape(1, 3) - p) * n).sum(1) < 0] *= -1
    tw = n ** 4 / (n ** 4).sum(1, keepdims=True)
    tw = np.where(tw >= TRI_MIN, tw, 0.0)
    tw /= tw.sum(1, keepdims=True)
    mw = interp(materials)
    mw = np.where(mw >= MAT_MIN, mw, 0.0)
    mw /= np.maximum(mw.sum(1, keepdims=True), 1e-12)
    view = p - np.asarray(eye, np.float64).reshape(1, 3)
    cosv = np.abs((view * n).sum(1)) / (np.linalg.norm(view, axis=1) + 1e-12)
    foot = depth[hit].astype(np.float64) * 2.0 / (camera.fx + camera.fy) / np.maximum(cosv, 0.25)
    col = np.zeros((len(f), 3))
    planes = ((1, 2), (0, 2), (0, 1))
    for m in range(textures.shape[0]):
        ratio = foot / (tile_m[m] / s0)
        lev = np.zeros(len(f), np.int64)
        for _ in range(nlev - 1):
            more = (ratio > 1.0) & (lev < nlev - 1)
            ratio = np.where(more, ratio * 0.5, ratio)
            lev += more
        for ax, (i, j) in enumerate(planes):
            wgt = mw[:, m] * tw[:, ax]
            s, t = p[:, i] / tile_m[m], p[:, j] / tile_m[m]
            size = s0 >> lev
            x = (s - np.floor(s)) * size - 0.5
            y = (t - np.floor(t)) * size - 0.5
            xi, yi = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
            fx, fy = (x - xi)[:, None], (y - yi)[:, None]
            r0, c0 = offs[lev, 0], offs[lev, 1]

            def tap(dy, dx):
                return atlas[m, r0 + (yi + dy) % size, c0 + (xi + dx) % size]

            val = (tap(0, 0) * (1 - fx) + tap(0, 1) * fx) * (1 - fy) + (tap(1, 0) * (1 - fx) + tap(1, 1) * fx) * fy
            col += wgt[:, None] * val
    alb = col * interp(tint)
    h, w = depth.shape
    out = [np.zeros((h, w, 3), np.float32) for _ in range(3)]
    for o, v in zip(out, (p, n, alb)):
        o[hit] = v
    return tuple(out)


def ambient_occlusion_reference(depth, normal_cam, camera: Camera, *, radius_m: float = 0.3,
                                samples: int = AO_SAMPLES) -> np.ndarray:
    """Plain NumPy twin of :func:`ambient_occlusion` (vectorised over pixels)."""
    depth, nrm = _check_ao(depth, normal_cam)
    h, w = depth.shape
    kern = ao_kernel()
    y, x = np.mgrid[0:h, 0:w]
    z = depth
    p = np.stack([(x - camera.cx) / camera.fx * z, (y - camera.cy) / camera.fy * z, z], -1)
    start = (x * 7 + y * 13) % len(kern)
    occ = np.zeros((h, w))
    cnt = np.zeros((h, w))
    for k in range(samples):
        d = kern[(start + k) % len(kern)]
        d = np.where(((d * nrm).sum(-1) < 0)[..., None], -d, d)
        sp = p + radius_m * d
        ok = sp[..., 2] > 1e-3
        sz = np.where(ok, sp[..., 2], 1.0)
        u = np.floor(camera.fx * sp[..., 0] / sz + camera.cx + 0.5).astype(np.int64)
        v = np.floor(camera.fy * sp[..., 1] / sz + camera.cy + 0.5).astype(np.int64)
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        zs = depth[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)]
        cnt += ok
        occ += ok & (zs > 0) & (zs < sz - 0.02 * radius_m) & (sz - zs < 2.0 * radius_m)
    out = np.where(cnt > 0, 1.0 - occ / np.maximum(cnt, 1), 1.0)
    out[z <= 0] = 1.0
    return out.astype(np.float32)


def _hash2_np(ix, iy, seed):
    m = np.int64(0xFFFFFFFF)
    h = (ix * 374761393 + iy * 668265263 + seed * 1442695041) & m
    h = ((h ^ (h >> 13)) * 1274126177) & m
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777215.0 * 2.0 - 1.0


def fbm_reference(x, y, *, seed: int, octaves: int = 6, base_m: float = 8.0,
                  gain: float = 0.5, min_wavelength_m=None) -> np.ndarray:
    """Plain NumPy twin of :func:`fbm`."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    mw = np.zeros(x.shape) if min_wavelength_m is None else np.broadcast_to(
        np.asarray(min_wavelength_m, np.float64), x.shape)
    seed = int(seed) & 0xFFFF
    acc = np.zeros(x.shape)
    amp, freq = 1.0, 1.0 / base_m
    for o in range(octaves):
        keep = (o == 0) | (freq * mw <= 1.0)
        px, py = x * freq, y * freq
        ix, iy = np.floor(px).astype(np.int64), np.floor(py).astype(np.int64)
        fx, fy = px - ix, py - iy
        sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
        s = seed + 7919 * o
        a, b = _hash2_np(ix, iy, s), _hash2_np(ix + 1, iy, s)
        c, d = _hash2_np(ix, iy + 1, s), _hash2_np(ix + 1, iy + 1, s)
        acc += keep * amp * ((a * (1 - sx) + b * sx) * (1 - sy) + (c * (1 - sx) + d * sx) * sy)
        amp *= gain
        freq *= 2.0
    return acc
