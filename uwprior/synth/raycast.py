"""Exact per-pixel depth of triangle meshes: a Numba z-buffer, plus shading look-ups.

Each compiled kernel has a plain NumPy reference here (``*_reference``) that computes the same
quantity another way, and a test that they agree (``tests/test_synth_raycast.py``):

* :func:`rasterize` -- z-buffer rasteriser with near-plane clipping and perspective-correct
  barycentrics; reference :func:`rasterize_reference` intersects every pixel ray with every
  triangle (Moller & Trumbore 1997).
* :func:`shade` -- surface point, normal and albedo per pixel (triplanar, mip-mapped texture
  atlas, per-vertex material weights and tint); reference :func:`shade_reference`.
* :func:`fbm` -- fractal value noise; reference :func:`fbm_reference`.
* :func:`ambient_occlusion` -- screen-space ambient occlusion from the depth buffer;
  reference :func:`ambient_occlusion_reference`.

Units: metres. Depth is the **z-depth** along the optical axis (camera frame z), 0 where no
triangle is hit.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..errors import InputError
from .camera import Camera

NEAR_M = 0.05  # near clipping plane (m): closer surfaces are cut away
# Shading skips triplanar planes and materials whose weight is below these (the rest are
# renormalised): at most a few per cent of a pixel's colour, for 2-3x fewer texture look-ups.
TRI_MIN = 0.1
MAT_MIN = 0.05


# ------------------------------------------------------------------------------- rasteriser
@nb.njit(cache=True, nogil=True)
def _raster_tri(P, Bc, n, fx, fy, cx, cy, face, zbuf, fid, b1, b2):
    """Fill one (clipped) polygon of n <= 4 vertices as a fan of triangles."""
    h, w = zbuf.shape
    for k in range(1, n - 1):
        i0, i1, i2 = 0, k, k + 1
        w0 = 1.0 / P[i0, 2]
        w1 = 1.0 / P[i1, 2]
        w2 = 1.0 / P[i2, 2]
        u0 = fx * P[i0, 0] * w0 + cx
        v0 = fy * P[i0, 1] * w0 + cy
        u1 = fx * P[i1, 0] * w1 + cx
        v1 = fy * P[i1, 1] * w1 + cy
        u2 = fx * P[i2, 0] * w2 + cx
        v2 = fy * P[i2, 1] * w2 + cy
        area = (u1 - u0) * (v2 - v0) - (v1 - v0) * (u2 - u0)
        if abs(area) < 1e-12:
            continue
        inv_area = 1.0 / area
        xmin = max(0, int(np.ceil(min(u0, u1, u2))))
        xmax = min(w - 1, int(np.floor(max(u0, u1, u2))))
        ymin = max(0, int(np.ceil(min(v0, v1, v2))))
        ymax = min(h - 1, int(np.floor(max(v0, v1, v2))))
        if xmin > xmax or ymin > ymax:
            continue
        for y in range(ymin, ymax + 1):
            for x in range(xmin, xmax + 1):
                l0 = ((u1 - x) * (v2 - y) - (v1 - y) * (u2 - x)) * inv_area
                l1 = ((u2 - x) * (v0 - y) - (v2 - y) * (u0 - x)) * inv_area
                l2 = 1.0 - l0 - l1
                if l0 < 0.0 or l1 < 0.0 or l2 < 0.0:
                    continue
                iz = l0 * w0 + l1 * w1 + l2 * w2
                z = 1.0 / iz
                if z < zbuf[y, x]:
                    zbuf[y, x] = z
                    fid[y, x] = face
                    p0 = l0 * w0 / iz
                    p1 = l1 * w1 / iz
                    p2 = 1.0 - p0 - p1
                    b1[y, x] = p0 * Bc[i0, 1] + p1 * Bc[i1, 1] + p2 * Bc[i2, 1]
                    b2[y, x] = p0 * Bc[i0, 2] + p1 * Bc[i1, 2] + p2 * Bc[i2, 2]


@nb.njit(cache=True, nogil=True)
def _rasterize(vc, faces, fx, fy, cx, cy, near, zbuf, fid, b1, b2):
    """Z-buffer all faces of camera-frame vertices ``vc`` (N, 3) into preallocated maps."""
    h, w = zbuf.shape
    # frustum half-slopes with a one-pixel margin, for cheap culling
    xl = (-1.0 - cx) / fx
    xr = (w - cx) / fx
    yt = (-1.0 - cy) / fy
    yb = (h - cy) / fy
    P = np.empty((4, 3), np.float64)
    Bc = np.empty((4, 3), np.float64)
    Q = np.empty((3, 3), np.float64)
    for f in range(faces.shape[0]):
        behind = 0
        left = 0
        right = 0
        top = 0
        bottom = 0
        for k in range(3):
            vi = faces[f, k]
            Q[k, 0] = vc[vi, 0]
            Q[k, 1] = vc[vi, 1]
            Q[k, 2] = vc[vi, 2]
            z = Q[k, 2]
            if z < near:
                behind += 1
            if Q[k, 0] < xl * z:
                left += 1
            if Q[k, 0] > xr * z:
                right += 1
            if Q[k, 1] < yt * z:
                top += 1
            if Q[k, 1] > yb * z:
                bottom += 1
        if behind == 3 or left == 3 or right == 3 or top == 3 or bottom == 3:
            continue
        if behind == 0:
            for k in range(3):
                for c in range(3):
                    P[k, c] = Q[k, c]
                    Bc[k, c] = 1.0 if c == k else 0.0
            n = 3
        else:
            # Sutherland-Hodgman against z = near; barycentrics follow the cut vertices
            n = 0
            for k in range(3):
                a = k
                b = (k + 1) % 3
                za = Q[a, 2]
                zb = Q[b, 2]
                if za >= near:
                    for c in range(3):
                        P[n, c] = Q[a, c]
                        Bc[n, c] = 1.0 if c == a else 0.0
                    n += 1
                if (za >= near) != (zb >= near):
                    s = (near - za) / (zb - za)
                    for c in range(3):
                        P[n, c] = Q[a, c] + s * (Q[b, c] - Q[a, c])
                        Bc[n, c] = (1.0 - s) * (1.0 if c == a else 0.0) + s * (1.0 if c == b else 0.0)
                    n += 1
        _raster_tri(P, Bc, n, fx, fy, cx, cy, f, zbuf, fid, b1, b2)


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


@nb.njit(cache=True, nogil=True)
def _to_camera(v, R, t, out):
    for k in range(v.shape[0]):
        a = v[k, 0] - t[0]
        b = v[k, 1] - t[1]
        c = v[k, 2] - t[2]
        for j in range(3):
            out[k, j] = a * R[0, j] + b * R[1, j] + c * R[2, j]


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


def to_camera_reference(vertices_world: np.ndarray, cam_to_world: np.ndarray) -> np.ndarray:
    """Plain NumPy twin of :func:`to_camera`."""
    T = np.asarray(cam_to_world, np.float64)
    return np.einsum("nj,jk->nk", np.asarray(vertices_world, np.float64) - T[:3, 3], T[:3, :3])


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


# ----------------------------------------------------------------------------------- shading
@nb.njit(cache=True, nogil=True)
def _sample(atlas, m, level, offs, size0, s, t, out, wgt):
    """Bilinear, wrapping sample of mip ``level`` of texture ``m`` at (s, t) in tiles; adds
    ``wgt`` x colour to ``out``."""
    size = size0 >> level
    r0 = offs[level, 0]
    c0 = offs[level, 1]
    x = (s - np.floor(s)) * size - 0.5
    y = (t - np.floor(t)) * size - 0.5
    xi = int(np.floor(x))
    yi = int(np.floor(y))
    fx = x - xi
    fy = y - yi
    xa = xi % size
    xb = (xi + 1) % size
    ya = yi % size
    yb = (yi + 1) % size
    for c in range(3):
        top = atlas[m, r0 + ya, c0 + xa, c] * (1 - fx) + atlas[m, r0 + ya, c0 + xb, c] * fx
        bot = atlas[m, r0 + yb, c0 + xa, c] * (1 - fx) + atlas[m, r0 + yb, c0 + xb, c] * fx
        out[c] += wgt * (top * (1 - fy) + bot * fy)


@nb.njit(cache=True, nogil=True)
def _shade(fid, b1, b2, depth, faces, vpos, vnrm, vtint, vmat, atlas, offs, size0, nlev,
           tex_m, inv_f, eye, pos, nrm, alb):
    h, w = fid.shape
    nm = vmat.shape[1]
    col = np.zeros(3, np.float64)
    for y in range(h):
        for x in range(w):
            f = fid[y, x]
            if f < 0:
                for c in range(3):
                    pos[y, x, c] = 0.0
                    nrm[y, x, c] = 0.0
                    alb[y, x, c] = 0.0
                continue
            a = faces[f, 0]
            b = faces[f, 1]
            cc = faces[f, 2]
            wb = b1[y, x]
            wc = b2[y, x]
            wa = 1.0 - wb - wc
            nl = 0.0
            for c in range(3):
                pos[y, x, c] = wa * vpos[a, c] + wb * vpos[b, c] + wc * vpos[cc, c]
                nv = wa * vnrm[a, c] + wb * vnrm[b, c] + wc * vnrm[cc, c]
                nrm[y, x, c] = nv
                nl += nv * nv
            nl = np.sqrt(nl) + 1e-12
            # two-sided surfaces: the normal faces the camera
            vdot = 0.0
            for c in range(3):
                vdot += nrm[y, x, c] * (eye[c] - pos[y, x, c])
            if vdot < 0:
                nl = -nl
            ax = 0.0
            for c in range(3):
                nrm[y, x, c] /= nl
                ax += nrm[y, x, c] ** 4
            # triplanar weights |n|^4, normalised; planes under TRI_MIN dropped, the rest renormalised
            tw0 = nrm[y, x, 0] ** 4 / ax
            tw1 = nrm[y, x, 1] ** 4 / ax
            tw2 = nrm[y, x, 2] ** 4 / ax
            tw0 = tw0 if tw0 >= TRI_MIN else 0.0
            tw1 = tw1 if tw1 >= TRI_MIN else 0.0
            tw2 = tw2 if tw2 >= TRI_MIN else 0.0
            tsum = tw0 + tw1 + tw2
            tw0 /= tsum
            tw1 /= tsum
            tw2 /= tsum
            msum = 0.0
            for m in range(nm):
                wm = wa * vmat[a, m] + wb * vmat[b, m] + wc * vmat[cc, m]
                msum += wm if wm >= MAT_MIN else 0.0
            msum = max(msum, 1e-12)
            for c in range(3):
                col[c] = 0.0
            # metres per pixel on the surface, stretched by 1/cos of the viewing angle (clamped)
            vx = pos[y, x, 0] - eye[0]
            vy = pos[y, x, 1] - eye[1]
            vz = pos[y, x, 2] - eye[2]
            vl = np.sqrt(vx * vx + vy * vy + vz * vz) + 1e-12
            cosv = abs(vx * nrm[y, x, 0] + vy * nrm[y, x, 1] + vz * nrm[y, x, 2]) / vl
            footprint = depth[y, x] * inv_f / max(cosv, 0.25)
            for m in range(nm):
                wm = wa * vmat[a, m] + wb * vmat[b, m] + wc * vmat[cc, m]
                if wm < MAT_MIN:
                    continue
                wm /= msum
                texel = tex_m[m] / size0
                lev = 0
                ratio = footprint / texel
                while ratio > 1.0 and lev < nlev - 1:
                    ratio *= 0.5
                    lev += 1
                px = pos[y, x, 0] / tex_m[m]
                py = pos[y, x, 1] / tex_m[m]
                pz = pos[y, x, 2] / tex_m[m]
                if tw0 > 0.0:
                    _sample(atlas, m, lev, offs, size0, py, pz, col, wm * tw0)
                if tw1 > 0.0:
                    _sample(atlas, m, lev, offs, size0, px, pz, col, wm * tw1)
                if tw2 > 0.0:
                    _sample(atlas, m, lev, offs, size0, px, py, col, wm * tw2)
            for c in range(3):
                tint = wa * vtint[a, c] + wb * vtint[b, c] + wc * vtint[cc, c]
                alb[y, x, c] = col[c] * tint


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


@nb.njit(cache=True, nogil=True)
def _ssao(depth, nrm, fx, fy, cx, cy, radius, kernel, nsamp, out):
    h, w = depth.shape
    nk = kernel.shape[0]
    for y in range(h):
        for x in range(w):
            z = depth[y, x]
            if z <= 0:
                out[y, x] = 1.0
                continue
            px = (x - cx) / fx * z
            py = (y - cy) / fy * z
            start = (x * 7 + y * 13) % nk  # a different subset of the kernel per pixel
            occ = 0
            cnt = 0
            for k in range(nsamp):
                d0 = kernel[(start + k) % nk, 0]
                d1 = kernel[(start + k) % nk, 1]
                d2 = kernel[(start + k) % nk, 2]
                if d0 * nrm[y, x, 0] + d1 * nrm[y, x, 1] + d2 * nrm[y, x, 2] < 0:
                    d0, d1, d2 = -d0, -d1, -d2  # into the hemisphere above the surface
                sx = px + radius * d0
                sy = py + radius * d1
                sz = z + radius * d2
                if sz <= 1e-3:
                    continue
                u = int(np.floor(fx * sx / sz + cx + 0.5))
                v = int(np.floor(fy * sy / sz + cy + 0.5))
                if u < 0 or u >= w or v < 0 or v >= h:
                    continue
                cnt += 1
                zs = depth[v, u]
                # occluded: a surface lies in front of the sample point, and not far in front
                if zs > 0 and zs < sz - 0.02 * radius and sz - zs < 2.0 * radius:
                    occ += 1
            out[y, x] = 1.0 - occ / cnt if cnt > 0 else 1.0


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


# ------------------------------------------------------------------------------------- noise
@nb.njit(cache=True, nogil=True, inline="always")
def _hash2(ix, iy, seed):
    h = (ix * 374761393 + iy * 668265263 + seed * 1442695041) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777215.0 * 2.0 - 1.0


@nb.njit(cache=True, nogil=True)
def _fbm(x, y, seed, octaves, base_m, gain, min_wl, out):
    for k in range(x.size):
        amp = 1.0
        freq = 1.0 / base_m
        acc = 0.0
        for o in range(octaves):
            if o > 0 and freq * min_wl[k] > 1.0:  # wavelength 1/freq below this point's limit
                break
            px = x[k] * freq
            py = y[k] * freq
            ix = int(np.floor(px))
            iy = int(np.floor(py))
            fx = px - ix
            fy = py - iy
            sx = fx * fx * (3 - 2 * fx)
            sy = fy * fy * (3 - 2 * fy)
            s = seed + 7919 * o
            a = _hash2(ix, iy, s)
            b = _hash2(ix + 1, iy, s)
            c = _hash2(ix, iy + 1, s)
            d = _hash2(ix + 1, iy + 1, s)
            acc += amp * ((a * (1 - sx) + b * sx) * (1 - sy) + (c * (1 - sx) + d * sx) * sy)
            amp *= gain
            freq *= 2.0
        out[k] = acc


def fbm(x, y, *, seed: int, octaves: int = 6, base_m: float = 8.0, gain: float = 0.5,
        min_wavelength_m=None) -> np.ndarray:
    """Fractal value noise at world points (x, y) (m): ``octaves`` octaves of smoothly
    interpolated lattice noise in [-1, 1], the first with wavelength ``base_m``, each next one
    at half the wavelength and ``gain`` times the amplitude. ``min_wavelength_m`` (scalar or
    per point) drops the octaves shorter than it (the first octave is always kept): a mesh
    vertex of a coarse cell then gets the smooth, not the aliased, height. Returns float64 of
    x's shape."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if x.shape != y.shape:
        raise ValueError(f"x {x.shape} and y {y.shape} differ")
    if octaves < 1 or base_m <= 0:
        raise InputError(f"need octaves >= 1 and base_m > 0, got {octaves}, {base_m}")
    mw = np.zeros(x.shape) if min_wavelength_m is None else np.broadcast_to(
        np.asarray(min_wavelength_m, np.float64), x.shape)
    out = np.empty(x.size, np.float64)
    _fbm(np.ascontiguousarray(x).ravel(), np.ascontiguousarray(y).ravel(), int(seed) & 0xFFFF,
         int(octaves), float(base_m), float(gain), np.ascontiguousarray(mw).ravel(), out)
    return out.reshape(x.shape)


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
