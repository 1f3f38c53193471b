"""Numba kernels of :mod:`uwprior.synth.raycast` (private): the z-buffer rasteriser, the camera
transform, texture-atlas shading and screen-space ambient occlusion. Each has a plain NumPy twin in
:mod:`uwprior.synth.reference`."""

from __future__ import annotations

import numba as nb
import numpy as np

# Shading skips triplanar planes and materials whose weight is below these (the rest are
# renormalised): at most a few per cent of a pixel's colour, for 2-3x fewer texture look-ups.
TRI_MIN = 0.1
MAT_MIN = 0.05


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


@nb.njit(cache=True, nogil=True)
def _to_camera(v, R, t, out):
    for k in range(v.shape[0]):
        a = v[k, 0] - t[0]
        b = v[k, 1] - t[1]
        c = v[k, 2] - t[2]
        for j in range(3):
            out[k, j] = a * R[0, j] + b * R[1, j] + c * R[2, j]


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
