"""Exact per-pixel depth of triangle meshes: a Numba z-buffer, plus shading look-ups.

Split along the priors' pattern: this module holds the typed public functions, the compiled
kernels are in :mod:`uwprior.synth._raycast_kernels`, the value noise in :mod:`uwprior.synth.noise`,
and each kernel's plain NumPy twin (``*_reference``) in :mod:`uwprior.synth.reference`, with a test
that they agree (``tests/test_synth_raycast.py``):

* :func:`rasterize` -- z-buffer rasteriser with near-plane clipping and perspective-correct
  barycentrics; reference :func:`rasterize_reference` intersects every pixel ray with every
  triangle (Moller & Trumbore 1997).
* :func:`shade` -- surface point, normal and albedo per pixel (triplanar, mip-mapped texture
  atlas, per-vertex material weights and tint); reference :func:`shade_reference`.
* :func:`uwprior.synth.noise.fbm` -- fractal value noise; reference :func:`fbm_reference`.
* :func:`ambient_occlusion` -- screen-space ambient occlusion from the depth buffer;
  reference :func:`ambient_occlusion_reference`.

Units: metres. Depth is the **z-depth** along the optical axis (camera frame z), 0 where no
triangle is hit.
"""

from __future__ import annotations

import numpy as np

from ._raycast_kernels import _rasterize, _shade, _ssao, _to_camera
from .camera import Camera

NEAR_M = 0.05  # near clipping plane (m): closer surfaces are cut away


# ------------------------------------------------------------------------------- rasteriser
def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int32)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"faces must be (M, 3), got shape {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("faces index vertices out of range")
    return v, f


def to_camera(vertices_world: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """World points (N, 3) -> camera frame (N, 3) float64, for a camera-to-world pose
    (p_cam = R^T (p_world - t))."""
    T = np.asarray(cam_to_world, np.float64)
    v = np.ascontiguousarray(vertices_world, np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or T.shape != (4, 4):
        raise ValueError(f"need (N, 3) points and a 4x4 pose, got {v.shape} and {T.shape}")
    out = np.empty_like(v)
    _to_camera(v, np.ascontiguousarray(T[:3, :3]), np.ascontiguousarray(T[:3, 3]), out)
    return out


def rasterize(vertices_cam: np.ndarray, faces: np.ndarray, camera: Camera, *,
              near: float = NEAR_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer a triangle mesh given in the camera frame.

    Parameters
    ----------
    vertices_cam : (N, 3) float
        Vertices in the camera frame (x right, y down, z forward), metres.
    faces : (M, 3) int
        Vertex indices of each triangle (either winding; nothing is back-face culled).
    camera : Camera
        Pinhole intrinsics and image size.
    near : float
        Near clipping plane (m); parts of triangles closer than this are cut away.

    Returns
    -------
    depth : float32 HxW
        z-depth (m) of the nearest surface, 0 where no triangle covers the pixel centre.
    face : int32 HxW
        Index of that triangle, -1 where none.
    bary : float32 HxWx2
        Perspective-correct barycentric weights (b1, b2) of the triangle's 2nd and 3rd vertex
        at the hit point (b0 = 1 - b1 - b2).
    """
    v, f = _check_mesh(vertices_cam, faces)
    h, w = camera.height, camera.width
    zbuf = np.full((h, w), np.inf, np.float64)
    fid = np.full((h, w), -1, np.int32)
    b1 = np.zeros((h, w), np.float64)
    b2 = np.zeros((h, w), np.float64)
    _rasterize(v, f, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
               float(near), zbuf, fid, b1, b2)
    depth = np.where(fid >= 0, zbuf, 0.0).astype(np.float32)
    return depth, fid, np.stack([b1, b2], axis=2).astype(np.float32)


# ----------------------------------------------------------------------------------- shading
def mip_atlas(textures: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Pack (M, S, S, 3) textures (S a power of two) with their box-filtered mip levels into an
    atlas (M, S, S + S/2, 3): level 0 at [0:S, 0:S], level l > 0 stacked in the right column.
    Returns (atlas float32, offsets (L, 2) int64 of each level's top-left corner, L)."""
    tex = np.asarray(textures, np.float32)
    m, s = tex.shape[0], tex.shape[1]
    if tex.ndim != 4 or tex.shape[2] != s or tex.shape[3] != 3 or s & (s - 1):
        raise ValueError(f"textures must be (M, S, S, 3) with S a power of two, got {tex.shape}")
    nlev = int(np.log2(s)) + 1
    atlas = np.zeros((m, s, s + s // 2, 3), np.float32)
    offs = np.zeros((nlev, 2), np.int64)
    row = 0
    for lev in range(nlev):
        size = s >> lev
        r0, c0 = (0, 0) if lev == 0 else (row, s)
        offs[lev] = (r0, c0)
        if lev == 0:
            atlas[:, :s, :s] = tex
        else:
            # 2x2 box average of the previous level (exact for power-of-two sizes)
            pr, pc = offs[lev - 1]
            prev = atlas[:, pr:pr + 2 * size, pc:pc + 2 * size]
            atlas[:, r0:r0 + size, c0:c0 + size] = 0.25 * (prev[:, 0::2, 0::2] + prev[:, 1::2, 0::2]
                                                          + prev[:, 0::2, 1::2] + prev[:, 1::2, 1::2])
            row += size
    return atlas, offs, nlev


def _check_shade_inputs(face, bary, depth, faces, vpos, vnrm, vtint, vmat, textures, tex_m):
    if face.shape != depth.shape or bary.shape != depth.shape + (2,):
        raise ValueError(f"face {face.shape}, bary {bary.shape}, depth {depth.shape} disagree")
    n = len(vpos)
    for name, a, k in (("normals", vnrm, 3), ("tint", vtint, 3), ("material weights", vmat, None)):
        if a.ndim != 2 or a.shape[0] != n or (k is not None and a.shape[1] != k):
            raise ValueError(f"vertex {name} must be ({n}, {k or 'M'}), got shape {a.shape}")
    if textures.shape[0] != vmat.shape[1] or len(tex_m) != vmat.shape[1]:
        raise ValueError(f"{vmat.shape[1]} material weights per vertex but {textures.shape[0]} "
                         f"textures and {len(tex_m)} tile sizes")


def shade(face: np.ndarray, bary: np.ndarray, depth: np.ndarray, faces: np.ndarray,
          vertices: np.ndarray, normals: np.ndarray, tint: np.ndarray, materials: np.ndarray,
          textures: np.ndarray, tile_m: np.ndarray, camera: Camera, eye,
          *, atlas=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface point, unit normal and albedo at every pixel hit by :func:`rasterize`.

    Parameters
    ----------
    face, bary, depth : outputs of :func:`rasterize`.
    faces : (F, 3) int
    vertices, normals : (N, 3) float
        World positions (m) and (not necessarily unit) vertex normals.
    tint : (N, 3) float
        Per-vertex colour multiplier (large-scale variation).
    materials : (N, M) float
        Per-vertex weights of the M materials (rows sum to ~1).
    textures : (M, S, S, 3) float in [0, 1]
        One tileable texture per material, linear RGB.
    tile_m : (M,) float
        World size (m) of one texture tile.
    camera : Camera
    eye : (3,) float
        Camera centre in world coordinates (m).
    atlas : tuple, optional
        A precomputed :func:`mip_atlas` of ``textures`` (reused across the frames of a scene).

    Returns
    -------
    position : float32 HxWx3 (world, m), normal : float32 HxWx3 (unit, turned to face the
        camera: surfaces are two-sided), albedo : float32 HxWx3 in [0, 1] (0 where no surface).

    Notes
    -----
    Texture coordinates are triplanar (world y-z, x-z, x-y planes weighted by n^4), so steep
    walls are not smeared; the mip level follows the pixel footprint z / f so distant texture
    is averaged, not aliased: the level is the first whose texel is at least the pixel's
    footprint on the surface, (z / f) / max(|cos(view, normal)|, 0.25).
    """
    faces = np.ascontiguousarray(faces, np.int32)
    vpos, vnrm = np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(normals, np.float32)
    vtint, vmat = np.ascontiguousarray(tint, np.float32), np.ascontiguousarray(materials, np.float32)
    tex_m = np.ascontiguousarray(tile_m, np.float64).reshape(-1)
    textures = np.asarray(textures, np.float32)
    _check_shade_inputs(face, bary, depth, faces, vpos, vnrm, vtint, vmat, textures, tex_m)
    at, offs, nlev = atlas if atlas is not None else mip_atlas(textures)
    h, w = depth.shape
    pos = np.empty((h, w, 3), np.float32)
    nrm = np.empty((h, w, 3), np.float32)
    alb = np.empty((h, w, 3), np.float32)
    inv_f = 2.0 / (camera.fx + camera.fy)
    _shade(np.ascontiguousarray(face, np.int32), np.ascontiguousarray(bary[..., 0], np.float64),
           np.ascontiguousarray(bary[..., 1], np.float64), np.ascontiguousarray(depth, np.float64),
           faces, vpos, vnrm, vtint, vmat, at, offs, textures.shape[1], nlev, tex_m, inv_f,
           np.asarray(eye, np.float64).reshape(3), pos, nrm, alb)
    return pos, nrm, alb


# ------------------------------------------------------------------------ ambient occlusion
AO_SAMPLES = 12      # hemisphere samples per pixel (taken from a fixed kernel of AO_KERNEL)
AO_KERNEL = 32


def ao_kernel(n: int = AO_KERNEL, seed: int = 7) -> np.ndarray:
    """Fixed (n, 3) sample offsets inside the unit ball, denser near the centre (as in SSAO,
    Mittring 2007 / Crytek): directions uniform on the sphere, lengths 0.1-1 quadratically."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    scale = 0.1 + 0.9 * (np.arange(n) / n) ** 2
    return (d * rng.permutation(scale)[:, None]).astype(np.float64)


def _check_ao(depth, normal_cam):
    depth = np.ascontiguousarray(depth, np.float64)
    nrm = np.ascontiguousarray(normal_cam, np.float64)
    if depth.ndim != 2 or nrm.shape != depth.shape + (3,):
        raise ValueError(f"depth {depth.shape} and normals {nrm.shape} disagree")
    return depth, nrm


def ambient_occlusion(depth: np.ndarray, normal_cam: np.ndarray, camera: Camera, *,
                      radius_m: float = 0.3, samples: int = AO_SAMPLES) -> np.ndarray:
    """Screen-space ambient occlusion: the fraction of ``samples`` points in the hemisphere of
    radius ``radius_m`` (m) above each surface point that are not hidden behind the depth
    buffer (SSAO, Mittring 2007), with a range check so distant foreground does not darken.

    Parameters
    ----------
    depth : float32 HxW z-depth (m), 0 = no surface
    normal_cam : float HxWx3 unit normals in the camera frame, facing the camera

    Returns
    -------
    float32 HxW in [0, 1]: 1 = open (flat ground, open water), lower in crevices and under
    overhangs. Per-pixel sample subsets make it noisy; blur it before use.
    """
    depth, nrm = _check_ao(depth, normal_cam)
    out = np.empty(depth.shape, np.float64)
    _ssao(depth, nrm, float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy),
          float(radius_m), ao_kernel(), int(samples), out)
    return out.astype(np.float32)
