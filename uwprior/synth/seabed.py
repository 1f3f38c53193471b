"""Procedural seabed scenes: fractal terrain, rock fields, boulders, canyons, walls with overhangs,
pilings, wrecks and fish, as one triangle mesh with per-vertex materials, plus tileable textures.

World frame: metres, z up (see :mod:`uwprior.synth.camera`). Everything is drawn from a
``numpy.random.Generator``, so a scene is reproducible from its seed.

Materials (columns of :attr:`Scene.materials`): 0 sand, 1 rock, 2 weed, 3 encrusting life
(coral/sponge colours), 4 "crop" (a crop of an in-air frame when one is given, else a second,
darker rock). Textures are linear RGB albedo in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..colour import srgb_to_linear
from ..errors import InputError
from .noise import fbm
from .raycast import mip_atlas

MATERIALS = ("sand", "rock", "weed", "life", "crop")
SCENE_KINDS = ("rocks", "boulders", "canyon", "wall", "reef", "pilings", "wreck", "flat")
# How often each kind is drawn: canyons and walls are frequent because the real dev set
# (FLSea) is full of them (FEASIBILITY.md).
SCENE_WEIGHTS = (0.2, 0.14, 0.2, 0.18, 0.1, 0.05, 0.05, 0.08)
TEX_SIZE = 256
HALF_EXTENT_M = 80.0  # terrain reaches this far from the focus; beyond it rays miss (open water)
DETAIL_FADE_M = 8.0   # fine relief fades out this far outside the focus box


# ----------------------------------------------------------------------------------- meshes
@dataclass
class Mesh:
    """Triangles: vertices (N, 3) float64 metres, faces (F, 3) int32, per-vertex material weights
    (N, M), colour tint (N, 3) and unit normals (N, 3) (float32 once concatenated)."""

    vertices: np.ndarray
    faces: np.ndarray
    materials: np.ndarray
    tint: np.ndarray
    normals: np.ndarray | None = None

    def with_normals(self) -> "Mesh":
        """This mesh with vertex normals (computed if missing)."""
        if self.normals is None:
            self.normals = vertex_normals(self.vertices, self.faces)
        return self

    @staticmethod
    def concat(meshes: list["Mesh"]) -> "Mesh":
        """One mesh from several (vertex normals computed where missing)."""
        meshes = [m.with_normals() for m in meshes]
        off = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return Mesh(np.concatenate([m.vertices for m in meshes], dtype=np.float64),
                    np.concatenate([m.faces + np.int32(o) for m, o in zip(meshes, off)], dtype=np.int32),
                    np.concatenate([m.materials for m in meshes], dtype=np.float32),
                    np.concatenate([m.tint for m in meshes], dtype=np.float32),
                    np.concatenate([m.normals for m in meshes], dtype=np.float32))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N, 3), unit length (zero for unused vertices)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for k in range(3):
        for c in range(3):
            out[:, c] += np.bincount(f[:, k], weights=fn[:, c], minlength=len(v))
    return out / (np.linalg.norm(out, axis=1, keepdims=True) + 1e-12)


_FACES_CACHE: dict = {}


def grid_faces(nr: int, nc: int) -> np.ndarray:
    """Two triangles per cell of an nr x nc vertex grid (row-major vertex order), int32 (F, 3).
    Cached per grid shape (read-only)."""
    key = (int(nr), int(nc))
    if key not in _FACES_CACHE:
        if len(_FACES_CACHE) > 16:
            _FACES_CACHE.clear()
        a = (np.arange(nr - 1, dtype=np.int32)[:, None] * nc + np.arange(nc - 1, dtype=np.int32)[None]).ravel()
        out = np.empty((2 * a.size, 3), np.int32)
        out[:a.size, 0], out[:a.size, 1], out[:a.size, 2] = a, a + nc, a + 1
        out[a.size:, 0], out[a.size:, 1], out[a.size:, 2] = a + 1, a + nc, a + nc + 1
        out.flags.writeable = False
        _FACES_CACHE[key] = out
    return _FACES_CACHE[key]


_ICO_CACHE: dict = {}


def icosphere(level: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere subdivided ``level`` times -> (vertices (N, 3), faces (F, 3))."""
    if level in _ICO_CACHE:
        return _ICO_CACHE[level]
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t),
         (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(level):
        mid = {}
        nf = []

        def m(a, b):
            key = (min(a, b), max(a, b))
            if key not in mid:
                p = verts[a] + verts[b]
                verts.append(p / np.linalg.norm(p))
                mid[key] = len(verts) - 1
            return mid[key]

        for a, b, c in f:
            ab, bc, ca = m(a, b), m(b, c), m(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    out = (np.array(verts), np.array(f, np.int32))
    _ICO_CACHE[level] = out
    return out


def _onehot(n: int, weights) -> np.ndarray:
    out = np.zeros((n, len(MATERIALS)))
    out[:] = np.asarray(weights, float)
    return out


def _rot_z(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def rock_field(rng: np.random.Generator, centres_xy: np.ndarray, radii: np.ndarray, terrain: "Terrain", *,
               level: int = 2, rough: float = 0.25) -> tuple[Mesh, list]:
    """Lumpy rocks, all at once: icospheres displaced by random sinusoids of direction, scaled
    to semi-axes (0.7-1.4, 0.7-1.4, 0.4-0.9) x radius (m), turned about z and sunk 10-50 % of
    their height into the terrain at ``centres_xy`` (n, 2). Weed and encrusting life settle on
    their upper sides. Returns (mesh, obstacles as (x, y, z, bounding radius))."""
    n = len(radii)
    v, f = icosphere(level)
    nv = len(v)
    k = rng.normal(size=(n, 10, 3)) * rng.uniform(1.0, 4.0, (n, 10, 1))
    amp = rough * rng.uniform(0.2, 1.0, (n, 10)) / np.arange(1, 11) ** 0.5
    phase = rng.uniform(0, 2 * np.pi, (n, 10))
    r = 1.0 + (amp[:, None] * np.sin(np.einsum("vc,nkc->nvk", v, k) + phase[:, None])).sum(2)
    r = np.clip(r, 0.45, None)
    sz = radii[:, None] * rng.uniform([0.7, 0.7, 0.4], [1.4, 1.4, 0.9], (n, 3))
    a = rng.uniform(0, 2 * np.pi, n)
    c, si = np.cos(a), np.sin(a)
    local = v[None] * r[..., None] * sz[:, None, :]
    z = terrain.height(centres_xy[:, 0], centres_xy[:, 1]) - sz[:, 2] * rng.uniform(0.1, 0.5, n)
    p = np.empty_like(local)
    p[..., 0] = c[:, None] * local[..., 0] - si[:, None] * local[..., 1] + centres_xy[:, 0, None]
    p[..., 1] = si[:, None] * local[..., 0] + c[:, None] * local[..., 1] + centres_xy[:, 1, None]
    p[..., 2] = local[..., 2] + z[:, None]
    top = np.clip(v[:, 2], 0, 1)[None]
    life = rng.uniform(0, 0.5, (n, 1)) * top ** 2
    weed = rng.uniform(0, 0.6, (n, 1)) * top ** 3
    mat = np.zeros((n, nv, len(MATERIALS)))
    rock_kind = np.where(rng.random(n) < 0.6, 1, 4)
    mat[np.arange(n), :, rock_kind] = 1.0 - np.clip(life + weed, 0, 0.9)
    mat[..., 3] = life
    mat[..., 2] = weed
    mat /= mat.sum(2, keepdims=True)
    tint = rng.uniform(0.7, 1.2, (n, 1)) * rng.uniform(0.85, 1.15, (n, 3))
    faces = (f[None] + (np.arange(n) * nv)[:, None, None]).reshape(-1, 3)
    mesh = Mesh(p.reshape(-1, 3), faces.astype(np.int32), mat.reshape(-1, len(MATERIALS)),
                np.repeat(tint, nv, axis=0))
    obstacles = [(float(x), float(y), float(zz), float(m * 1.3)) for (x, y), zz, m in
                 zip(centres_xy, z, sz.max(axis=1))]
    return mesh, obstacles


def wall_mesh(rng: np.random.Generator, origin, heading: float, width: float, height: float, *,
              lean: float = 0.0, rough: float = 0.6, step: float = 0.15) -> Mesh:
    """A vertical rock face: a grid ``width`` x ``height`` (m) whose base line starts at
    ``origin`` and runs along ``heading`` (rad), displaced along its normal by fractal noise
    and by ``lean`` (v / height)^2 metres at height v (positive = overhang towards +normal,
    the normal being the heading turned +90 degrees)."""
    nu, nv = max(2, int(width / step) + 1), max(2, int(height / step) + 1)
    u, v = np.meshgrid(np.linspace(0, width, nu), np.linspace(-1.0, height, nv), indexing="ij")
    seed = int(rng.integers(1 << 16))
    d = rough * fbm(u, v, seed=seed, octaves=6, base_m=3.0)
    d += 0.5 * rough * np.abs(fbm(u * 0.5, v * 2.0, seed=seed + 1, octaves=3, base_m=2.0))  # ledges
    d += lean * np.clip(v / height, 0, None) ** 2
    t = np.array([np.cos(heading), np.sin(heading), 0.0])
    n = np.array([-np.sin(heading), np.cos(heading), 0.0])
    p = (np.asarray(origin, float)[None, None] + u[..., None] * t + v[..., None] * np.array([0, 0, 1.0])
         + d[..., None] * n).reshape(-1, 3)
    mat = np.zeros((nu * nv, len(MATERIALS)))
    life = np.clip(fbm(u, v, seed=seed + 2, octaves=4, base_m=2.0).ravel() * 1.5, 0, 1) * rng.uniform(0, 0.6)
    mat[:, 1] = 1.0 - 0.8 * life
    mat[:, 3] = 0.8 * life * rng.uniform(0.3, 1.0)
    mat[:, 2] = 0.8 * life - mat[:, 3]
    tint = 1.0 + 0.25 * fbm(u, v, seed=seed + 3, octaves=3, base_m=6.0).ravel()
    return Mesh(p, grid_faces(nu, nv), mat, np.tile(tint[:, None], (1, 3)) * rng.uniform(0.8, 1.1, 3))


def cylinder_mesh(centre_xy, z0: float, z1: float, radius: float, *, segments: int = 24,
                  rows: int = 16, materials=(0, 0.8, 0.2, 0, 0)) -> Mesh:
    """An open vertical cylinder (a piling) from z0 to z1 (m)."""
    a, z = np.meshgrid(np.linspace(0, 2 * np.pi, segments + 1), np.linspace(z0, z1, rows), indexing="ij")
    p = np.stack([centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a), z], -1).reshape(-1, 3)
    n = len(p)
    return Mesh(p, grid_faces(segments + 1, rows), _onehot(n, materials), np.ones((n, 3)))


def wreck_mesh(rng: np.random.Generator, centre, length: float, beam: float, *, heading: float) -> Mesh:
    """An open hull lying on the seabed: a U-shaped cross-section (beam ``beam``, depth ~0.45
    beam) swept along ``length`` (m) with tapered ends, listed (rolled) 0-35 degrees, sunk 20-50 %
    into the sediment, its plates dented by noise. Two-sided, so its inside shows from above."""
    nl, ns = 48, 24
    u = np.linspace(-0.5, 0.5, nl)[:, None]                   # along the hull
    a = np.linspace(-np.pi / 2 - 1.2, np.pi / 2 + 1.2, ns)[None]  # around the section, past vertical
    taper = np.sqrt(np.clip(1 - (2 * u) ** 6, 0.05, 1))
    depth = 0.45 * beam
    x = u * length * np.ones_like(a)
    y = 0.5 * beam * taper * np.sin(a)
    z = depth * (1 - np.cos(np.clip(a, -np.pi / 2, np.pi / 2))) * taper ** 0.5 - depth
    z = np.where(np.abs(a) > np.pi / 2, 0.0, z) * np.ones_like(x)  # sides above the bilge rise vertically
    seed = int(rng.integers(1 << 16))
    arc = a * beam * np.ones_like(x)  # position around the section (m, roughly)
    dent = 0.05 * beam * fbm(x, arc, seed=seed, octaves=4, base_m=1.5)
    y += dent * np.sign(np.sin(a))
    roll = np.radians(rng.uniform(0, 35)) * rng.choice([-1, 1])
    yr, zr = y * np.cos(roll) - z * np.sin(roll), y * np.sin(roll) + z * np.cos(roll)
    sink = depth * rng.uniform(0.2, 0.5)
    c, si = np.cos(heading), np.sin(heading)
    p = np.stack([c * x - si * yr + centre[0], si * x + c * yr + centre[1], zr + centre[2] + depth - sink], -1)
    mat = np.zeros((nl * ns, len(MATERIALS)))
    life = np.clip(fbm(x, arc, seed=seed + 1, octaves=3, base_m=3.0).ravel() + 0.2, 0, 1) * rng.uniform(0.2, 0.8)
    mat[:, 4] = 1 - life
    mat[:, 3] = life * 0.6
    mat[:, 2] = life * 0.4
    rust = np.array([1.1, 0.8, 0.6]) * rng.uniform(0.7, 1.2)
    return Mesh(p.reshape(-1, 3), grid_faces(nl, ns), mat, np.tile(rust, (nl * ns, 1)))


# ---------------------------------------------------------------------------------- terrain
def _axis(centre: float, lo_fine: float, hi_fine: float, step: float, growth: float,
          half_extent: float) -> np.ndarray:
    """1-D grid: uniform ``step`` over [lo_fine, hi_fine], then spacing growing by ``growth``
    per cell out to centre +- half_extent (fine near the camera, coarse far away)."""
    fine = np.arange(lo_fine, hi_fine + step / 2, step)
    out = [fine]
    for sign, start in ((-1, fine[0]), (1, fine[-1])):
        pts, x, s = [], start, step
        while abs(x - centre) < half_extent:
            s *= growth
            x += sign * s
            pts.append(x)
        out.append(np.array(pts[::-1] if sign < 0 else pts))
    return np.concatenate([out[1], out[0], out[2]])


def _smooth_field(X: np.ndarray, Y: np.ndarray, *, step: int = 4, **noise) -> np.ndarray:
    """Low-frequency :func:`fbm` on a grid, evaluated at every ``step``-th grid point and
    resized (bilinearly, in grid-index space) to the full grid: masks and tints need no more."""
    import cv2

    sub = fbm(X[::step, ::step], Y[::step, ::step], **noise).astype(np.float32)
    return cv2.resize(sub, (X.shape[1], X.shape[0]), interpolation=cv2.INTER_LINEAR).astype(np.float64)


@dataclass
class Terrain:
    """Height field z = height(x, y) (m): fractal noise plus an optional canyon."""

    seed: int
    amp: float
    base_m: float
    slope: tuple
    canyon: dict | None = None
    terraces: dict | None = None
    detail_box: tuple | None = None

    def height(self, x, y, *, min_wavelength_m=None) -> np.ndarray:
        """Height (m) at (x, y); ``min_wavelength_m`` (per point) leaves out relief finer than
        it (a mesh vertex of a coarse cell gets the smooth height, not an aliased one)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = self.amp * fbm(x, y, seed=self.seed, octaves=7, base_m=self.base_m, min_wavelength_m=min_wavelength_m)
        h += 0.04 * self.amp * self._detail(x, y)
        h += self.slope[0] * x + self.slope[1] * y
        if self.terraces:
            t = self.terraces
            q = t["step"] * (fbm(x, y, seed=self.seed + 9, octaves=3, base_m=t["scale"]) + 1) * t["levels"] / 2
            k = np.floor(q / t["step"])
            frac = q / t["step"] - k
            h += t["step"] * (k + np.clip((frac - 0.85) / 0.15, 0, 1))  # flat benches, steep risers
        if self.canyon:
            h += self.canyon_height(x, y)
        return h

    def _detail(self, x, y) -> np.ndarray:
        """Fine relief (wavelengths 0.15-0.6 m), only within ``detail_box`` (fading out over
        ``DETAIL_FADE_M``): far away it is below a pixel and not worth evaluating."""
        if self.detail_box is None:
            return fbm(x, y, seed=self.seed + 5, octaves=3, base_m=0.6)
        (x0, y0), (x1, y1) = self.detail_box
        dist = np.maximum(np.maximum(x0 - x, x - x1), np.maximum(y0 - y, y - y1))
        w = np.clip(1.0 - dist / DETAIL_FADE_M, 0.0, 1.0)
        out = np.zeros(np.shape(x))
        m = w > 0
        if m.any():
            out[m] = w[m] * fbm(x[m], y[m], seed=self.seed + 5, octaves=3, base_m=0.6)
        return out

    def canyon_height(self, x, y) -> np.ndarray:
        c = self.canyon
        x = x - c["centre"][0]
        y = y - c["centre"][1]
        along = x * np.cos(c["angle"]) + y * np.sin(c["angle"])
        across = -x * np.sin(c["angle"]) + y * np.cos(c["angle"])
        zero = np.zeros(1)
        m0 = fbm(zero, zero, seed=self.seed + 7, octaves=3, base_m=25.0)[0]
        s = across - c["meander"] * (fbm(along, np.zeros_like(along), seed=self.seed + 7, octaves=3,
                                         base_m=25.0) - m0)
        wob = 1.0 + 0.3 * fbm(x, y, seed=self.seed + 8, octaves=5, base_m=4.0)
        e = np.clip((np.abs(s) - c["width"] / 2) / c["edge"], 0, 1)
        return c["height"] * wob * e * e * (3 - 2 * e)

    def mesh(self, rng: np.random.Generator, focus_lo, focus_hi, *, step: float = 0.08,
             growth: float = 1.06, half_extent: float = HALF_EXTENT_M) -> Mesh:
        """Mesh of the height field, fine (``step``) over the focus box, coarser outside."""
        cx, cy = (focus_lo[0] + focus_hi[0]) / 2, (focus_lo[1] + focus_hi[1]) / 2
        xs = _axis(cx, focus_lo[0], focus_hi[0], step, growth, half_extent)
        ys = _axis(cy, focus_lo[1], focus_hi[1], step, growth, half_extent)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        cell = np.maximum(np.gradient(xs)[:, None], np.gradient(ys)[None, :])
        Z = self.height(X, Y, min_wavelength_m=2.0 * cell)  # Nyquist: two cells per wavelength
        p = np.stack([X, Y, Z], -1).reshape(-1, 3)
        # materials: sand on the flat, rock on steep ground and where a patch mask says so
        gx, gy = np.gradient(Z, xs, ys)
        nrm = np.stack([-gx, -gy, np.ones_like(gx)], -1).reshape(-1, 3)
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        slope = np.sqrt(gx ** 2 + gy ** 2).ravel()
        rockmask = _smooth_field(X, Y, seed=self.seed + 11, octaves=3, base_m=6.0).ravel()
        weedmask = _smooth_field(X, Y, seed=self.seed + 12, octaves=3, base_m=3.0).ravel()
        lifemask = _smooth_field(X, Y, seed=self.seed + 13, octaves=3, base_m=2.0).ravel()
        rock_frac = rng.uniform(-0.3, 0.4)
        mat = np.zeros((len(p), len(MATERIALS)), np.float32)
        mat[:, 1] = np.clip((slope - 0.6) * 2.0, 0, 1) + np.clip((rockmask + rock_frac) * 3, 0, 1)
        mat[:, 2] = np.clip((weedmask - rng.uniform(0.0, 0.5)) * 3, 0, 1)
        mat[:, 3] = np.clip((lifemask - rng.uniform(0.3, 0.8)) * 3, 0, 1) * (mat[:, 1] > 0.3)
        mat[:, 0] = np.clip(1.0 - mat[:, 1:].sum(1), 0, 1)
        mat /= mat.sum(1, keepdims=True) + np.float32(1e-12)
        tint = 1.0 + 0.3 * _smooth_field(X, Y, seed=self.seed + 14, octaves=2, base_m=12.0).ravel()
        tint = (tint[:, None] * (1.0 + 0.08 * rng.normal(size=3))[None]).astype(np.float32)
        return Mesh(p, grid_faces(len(xs), len(ys)), mat, tint, nrm.astype(np.float32))


# --------------------------------------------------------------------------------- textures
def _noise(rng: np.random.Generator, s: int, power: float, *, aniso: float = 1.0) -> np.ndarray:
    """Tileable power-law noise (spectrum ~ 1/f^power), zero mean, unit std, s x s."""
    fy = np.fft.fftfreq(s)[:, None]
    fx = np.fft.rfftfreq(s)[None, :]
    f = np.sqrt((fx * aniso) ** 2 + fy ** 2)
    f[0, 0] = 1.0
    spec = np.fft.rfft2(rng.normal(size=(s, s))) / f ** power
    spec[0, 0] = 0
    n = np.fft.irfft2(spec, s=(s, s))
    return (n - n.mean()) / (n.std() + 1e-12)


def _colour(base, jitter, rng) -> np.ndarray:
    return np.clip(np.asarray(base) * (1 + jitter * rng.normal(size=3)), 0.02, 1.0)


def procedural_textures(rng: np.random.Generator, size: int = TEX_SIZE) -> np.ndarray:
    """Tileable linear-RGB albedo textures (len(MATERIALS), size, size, 3) for sand, rock, weed,
    encrusting life and a second rock (used when no in-air crop is given)."""
    s = size
    out = np.empty((len(MATERIALS), s, s, 3), np.float32)
    yy, xx = np.mgrid[0:s, 0:s] / s
    # sand: pale, fine grain, ripples along a random direction
    a = rng.uniform(0, 2 * np.pi)
    k = int(rng.integers(3, 9))
    ripple = np.sin(2 * np.pi * (k * (np.round(np.cos(a) * 2) * xx + np.round(np.sin(a) * 2 + 1) * yy))
                    + 1.5 * _noise(rng, s, 2.0))
    v = 1 + 0.12 * _noise(rng, s, 1.0) + 0.08 * rng.normal(size=(s, s)) + rng.uniform(0, 0.12) * ripple
    out[0] = v[..., None] * _colour((0.55, 0.48, 0.36), 0.12, rng)
    # rock: rough multi-scale grey-brown with dark cracks and lighter mineral speckle
    n = _noise(rng, s, 1.3)
    cracks = np.clip(1 - np.abs(_noise(rng, s, 1.6)) * 4, 0, 1) ** 3
    v = np.clip(1 + 0.3 * n - 0.5 * cracks + 0.05 * rng.normal(size=(s, s)), 0.2, 2)
    c1, c2 = _colour((0.30, 0.27, 0.23), 0.2, rng), _colour((0.45, 0.40, 0.33), 0.2, rng)
    m = np.clip(_noise(rng, s, 2.0) * 0.5 + 0.5, 0, 1)[..., None]
    out[1] = v[..., None] * (c1 * (1 - m) + c2 * m)
    # weed: streaky green-brown blades
    n = _noise(rng, s, 1.2, aniso=4.0)
    v = np.clip(1 + 0.45 * n + 0.1 * rng.normal(size=(s, s)), 0.2, 2)
    c1, c2 = _colour((0.10, 0.16, 0.05), 0.25, rng), _colour((0.25, 0.30, 0.10), 0.25, rng)
    m = np.clip(n * 0.5 + 0.5, 0, 1)[..., None]
    out[2] = v[..., None] * (c1 * (1 - m) + c2 * m)
    # encrusting life: blobs of two or three vivid colours
    # mostly muted encrusting algae and sponges (olive, brown, ochre), sometimes a vivid one
    palette = np.array([(0.35, 0.30, 0.15), (0.40, 0.28, 0.18), (0.55, 0.42, 0.20), (0.30, 0.32, 0.22),
                        (0.60, 0.30, 0.32), (0.45, 0.28, 0.45), (0.70, 0.62, 0.48)])
    palette = palette[np.concatenate([rng.permutation(4)[:2], rng.permutation(3)[:1] + 4])]
    n1, n2 = _noise(rng, s, 1.8), _noise(rng, s, 1.8)
    idx = (n1 > 0).astype(int) + (n2 > 0.5).astype(int)
    v = np.clip(1 + 0.25 * _noise(rng, s, 0.8), 0.3, 2)
    out[3] = v[..., None] * palette[idx]
    # second rock: darker, bluish-grey basalt
    n = _noise(rng, s, 1.1)
    v = np.clip(1 + 0.35 * n + 0.08 * rng.normal(size=(s, s)), 0.2, 2)
    out[4] = v[..., None] * _colour((0.18, 0.18, 0.19), 0.15, rng)
    return np.clip(out, 0.0, 1.0)


_BANK: dict = {}
BANK_SEED = 20261212  # fixed: the texture bank is part of the generator, not of a sample
BANK_VARIANTS = 16


def texture_bank(size: int = TEX_SIZE) -> tuple[np.ndarray, tuple]:
    """A fixed bank of :data:`BANK_VARIANTS` procedural texture sets, built once per process
    from :data:`BANK_SEED`: (textures (V, M, S, S, 3), [mip atlas of each set])."""
    if size not in _BANK:
        rng = np.random.default_rng(BANK_SEED)
        sets = np.stack([procedural_textures(rng, size) for _ in range(BANK_VARIANTS)])
        _BANK[size] = (sets, [mip_atlas(t) for t in sets])
    return _BANK[size]


def texture_set(rng: np.random.Generator, *, crops: list | None = None,
                size: int = TEX_SIZE) -> tuple[np.ndarray, tuple]:
    """Textures for one scene: per material a random bank variant with a random colour
    multiplier (+-15 % per channel), and the "crop" material from an in-air image if given.
    Returns (textures (M, S, S, 3), a view of level 0 of the atlas; mip atlas)."""
    sets, atlases = texture_bank(size)
    pick = rng.integers(len(sets), size=len(MATERIALS))
    gain = np.clip(1 + 0.15 * rng.normal(size=(len(MATERIALS), 3)), 0.6, 1.4).astype(np.float32)
    atlas = np.empty(atlases[0][0].shape, np.float32)
    for m, v in enumerate(pick):
        np.multiply(atlases[v][0][m], gain[m], out=atlas[m])
    offs, nlev = atlases[0][1], atlases[0][2]
    if crops:
        crop = crop_texture(rng, crops[int(rng.integers(len(crops)))], size)
        atlas[4] = mip_atlas(crop[None])[0][0]
    return atlas[:, :size, :size], (atlas, offs, nlev)  # level 0 is the atlas's top-left block


def crop_texture(rng: np.random.Generator, image: np.ndarray, size: int = TEX_SIZE) -> np.ndarray:
    """A tileable texture from a random square crop of an in-air sRGB image (HxWx3 in [0, 1]):
    the crop is resized to size/2, mirrored into a size x size tile and decoded to linear."""
    import cv2

    h, w = image.shape[:2]
    c = int(min(h, w) * rng.uniform(0.3, 0.8))
    i, j = int(rng.integers(0, h - c + 1)), int(rng.integers(0, w - c + 1))
    half = cv2.resize(np.ascontiguousarray(image[i:i + c, j:j + c], np.float32), (size // 2, size // 2),
                      interpolation=cv2.INTER_AREA)
    tile = np.concatenate([np.concatenate([half, half[:, ::-1]], 1),
                           np.concatenate([half[::-1], half[::-1, ::-1]], 1)], 0)
    return srgb_to_linear(tile)


# ------------------------------------------------------------------------------------ scene
@dataclass
class Scene:
    """A procedural scene: one mesh, its vertex normals, textures and how it was made.

    ``obstacles`` lists (x, y, z, radius) bounding spheres of the objects standing on the
    terrain and ``walls`` (origin, heading, width, height, lean), both for information: cameras
    are kept clear with :meth:`ground`, which z-buffers the mesh itself.
    """

    kind: str
    terrain: Terrain
    mesh: Mesh
    normals: np.ndarray
    textures: np.ndarray
    tile_m: np.ndarray
    obstacles: list = field(default_factory=list)
    walls: list = field(default_factory=list)
    params: dict = field(default_factory=dict)
    _atlas: tuple | None = None

    @property
    def atlas(self) -> tuple:
        if self._atlas is None:
            self._atlas = mip_atlas(self.textures)
        return self._atlas

    def ground(self, x: float, y: float, *, radius: float = 0.3) -> float:
        """Highest point of the scene within ``radius`` (m) of (x, y), seen from above: the
        mesh is z-buffered by a narrow 7x7-pixel camera looking straight down, so rocks, walls
        and overhangs count exactly. Falls back to the terrain height where nothing is hit."""
        from .camera import Camera, pose
        from .raycast import rasterize, to_camera

        z_terrain = float(self.terrain.height(np.array([x]), np.array([y]))[0])
        # z-buffer only faces with a vertex within 1 m + 2 radius (cells near the focus are
        # < 0.2 m; a large far-away terrain cell missed here falls back to the terrain height)
        v = self.mesh.vertices
        reach = 1.0 + 2 * radius
        near_v = (np.abs(v[:, 0] - x) < reach) & (np.abs(v[:, 1] - y) < reach)
        near = np.flatnonzero(near_v[self.mesh.faces].any(axis=1))
        faces = self.mesh.faces[near]
        top = float(self.mesh.vertices[faces.ravel(), 2].max()) + 1.0 if near.size else z_terrain + 1.0
        h = max(top - z_terrain, 1.0)
        cam = Camera.from_fov((7, 7), float(np.degrees(2 * np.arctan(radius / h))))
        T = pose((x, y, top), 0.0, 90.0)
        depth, _, _ = rasterize(to_camera(self.mesh.vertices, T), faces, cam)
        hit = depth > 0
        return float(top - depth[hit].min()) if hit.any() else z_terrain


def make_scene(rng: np.random.Generator, *, kind: str | None = None, focus=((-3, -3), (3, 3)),
               heading_deg: float = 0.0, crops: list | None = None) -> Scene:
    """Build a random scene of ``kind`` (one of :data:`SCENE_KINDS`, or None = random).

    Parameters
    ----------
    focus : ((x0, y0), (x1, y1))
        Box (m) where the camera(s) will be; the terrain is finest there and objects gather
        around and ahead of it.
    heading_deg : float
        Main viewing direction (degrees about z, 0 = +x): walls are placed across it and canyons
        along it.
    crops : list of ndarray, optional
        In-air sRGB images; a random crop of one becomes the "crop" texture.
    """
    if kind is None:
        kind = SCENE_KINDS[int(rng.choice(len(SCENE_KINDS), p=np.array(SCENE_WEIGHTS) / sum(SCENE_WEIGHTS)))]
    if kind not in SCENE_KINDS:
        raise InputError(f"unknown scene kind {kind!r}; choose from {', '.join(SCENE_KINDS)}")
    lo, hi = np.asarray(focus[0], float), np.asarray(focus[1], float)
    centre = (lo + hi) / 2
    head = np.radians(heading_deg)
    fwd = np.array([np.cos(head), np.sin(head)])
    side = np.array([-fwd[1], fwd[0]])
    seed = int(rng.integers(1 << 16))
    amp = {"flat": 0.3, "reef": 0.6}.get(kind, 1.0) * rng.uniform(0.2, 1.5)
    terrain = Terrain(seed=seed, amp=amp, base_m=rng.uniform(6, 20), slope=tuple(rng.normal(0, 0.05, 2)),
                      detail_box=((float(lo[0]) - 2, float(lo[1]) - 2), (float(hi[0]) + 2, float(hi[1]) + 2)))
    if kind == "canyon":  # the canyon floor runs through the focus centre, along the heading
        terrain.canyon = {"angle": head + rng.normal(0, 0.3), "width": rng.uniform(3, 14),
                          "edge": rng.uniform(0.3, 2.0), "height": rng.uniform(3, 12),
                          "meander": rng.uniform(0, 3), "centre": (float(centre[0]), float(centre[1]))}
    if kind in ("canyon", "wall") and rng.random() < 0.5 or kind == "rocks" and rng.random() < 0.2:
        terrain.terraces = {"step": rng.uniform(0.3, 1.2), "scale": rng.uniform(8, 20),
                            "levels": int(rng.integers(2, 6))}
    meshes = [terrain.mesh(rng, lo - 2.0, hi + 2.0)]
    obstacles, walls = [], []

    def place_rocks(count, size_lo, size_hi, spread, level):
        """``count`` rocks ahead of and around the focus centre (heavy-tailed sizes, m)."""
        if count == 0:
            return
        r = rng.uniform(size_lo, size_hi, count) * np.minimum(rng.pareto(3.0, count) * 0.5 + 1, 2.5)
        xy = (centre[None] + fwd[None] * rng.uniform(-spread * 0.3, spread, (count, 1))
              + side[None] * rng.normal(0, spread * 0.5, (count, 1)))
        mesh, obs = rock_field(rng, xy, r, terrain, level=level)
        meshes.append(mesh)
        obstacles.extend(obs)

    if kind == "rocks":
        place_rocks(int(rng.integers(40, 140)), 0.05, 0.35, 12.0, 2)
    elif kind == "boulders":
        place_rocks(int(rng.integers(4, 14)), 0.6, 2.5, 15.0, 3)
        place_rocks(int(rng.integers(10, 50)), 0.05, 0.3, 10.0, 2)
    elif kind == "reef":
        place_rocks(int(rng.integers(20, 60)), 0.3, 1.2, 12.0, 3)
        for m in meshes[1:]:  # reef rocks are mostly covered with life and weed
            m.materials[:] = m.materials * 0.3 + np.array([0, 0.1, 0.25, 0.65, 0])[None] * 0.7
    elif kind == "canyon":
        place_rocks(int(rng.integers(5, 40)), 0.1, 0.8, 12.0, 2)
    elif kind == "wall":
        dist = rng.uniform(1.5, 10.0)
        width = rng.uniform(20, 40)
        height = rng.uniform(3, 12)
        wall_head = head + np.pi / 2 + rng.normal(0, 0.35)  # roughly across the view
        t = np.array([np.cos(wall_head), np.sin(wall_head)])
        base_xy = centre + fwd * (dist + (hi - lo).max() / 2) - t * width / 2
        z0 = float(terrain.height(np.array([base_xy[0] + t[0] * width / 2]),
                                  np.array([base_xy[1] + t[1] * width / 2]))[0])
        # half the walls overhang; never so far that the lip reaches the camera
        lean = float(min(rng.choice([0.0, rng.uniform(0.5, 3.0)], p=[0.5, 0.5]), 0.8 * dist))
        # the wall's normal (heading + 90 deg) must face the camera: flip the run direction if not
        nrm = np.array([-t[1], t[0]])
        if nrm @ fwd > 0:
            wall_head += np.pi
            base_xy = base_xy + t * width
        meshes.append(wall_mesh(rng, (base_xy[0], base_xy[1], z0 - 1.0), wall_head, width, height + 1.0,
                                lean=lean, rough=rng.uniform(0.3, 1.0)))
        walls.append((base_xy.tolist(), float(wall_head), float(width), float(height), float(lean)))
        place_rocks(int(rng.integers(5, 30)), 0.1, 0.8, 8.0, 2)
    elif kind == "pilings":
        # rows of piles along the heading on one or both sides of the focus (a pier seen from
        # below): cameras and paths run between them, never into them
        gap = rng.uniform(1.5, 4.0)
        n = int(rng.integers(3, 9))
        half = (hi - lo).max() / 2
        for sgn in ([-1, 1] if rng.random() < 0.6 else [rng.choice([-1, 1])]):
            lateral = sgn * (half + rng.uniform(1.0, 3.0))
            start = centre + side * lateral - fwd * rng.uniform(0, 2 * gap)
            for k in range(n):
                xy = start + fwd * gap * k + rng.normal(0, 0.15, 2)
                zb = float(terrain.height(np.array([xy[0]]), np.array([xy[1]]))[0]) - 0.5
                rad = rng.uniform(0.12, 0.4)
                top = zb + rng.uniform(4, 10)
                meshes.append(cylinder_mesh(xy, zb, top, rad))
                obstacles.append((xy[0], xy[1], (zb + top) / 2, float(np.hypot(rad, (top - zb) / 2))))
        place_rocks(int(rng.integers(5, 30)), 0.05, 0.4, 10.0, 2)
    elif kind == "wreck":
        length, beam = rng.uniform(8, 30), rng.uniform(2.5, 7)
        xy = centre + fwd * rng.uniform(3, 10) + side * rng.normal(0, 2)
        z = float(terrain.height(np.array([xy[0]]), np.array([xy[1]]))[0])
        meshes.append(wreck_mesh(rng, (xy[0], xy[1], z), length, beam, heading=head + rng.uniform(0, np.pi)))
        place_rocks(int(rng.integers(5, 30)), 0.05, 0.5, 10.0, 2)
    else:  # flat
        place_rocks(int(rng.integers(0, 20)), 0.05, 0.25, 10.0, 2)
    mesh = Mesh.concat(meshes)
    textures, atlas = texture_set(rng, crops=crops)
    if crops:
        moved = mesh.materials[:, 1] * rng.uniform(0.0, 0.7)  # part of the rock shows the crop
        mesh.materials[:, 4] += moved
        mesh.materials[:, 1] -= moved
    tile_m = np.array([rng.uniform(0.8, 2.5), rng.uniform(1.0, 4.0), rng.uniform(0.5, 2.0),
                       rng.uniform(0.5, 2.0), rng.uniform(0.8, 3.0)])
    return Scene(kind=kind, terrain=terrain, mesh=mesh, normals=mesh.normals,
                 textures=textures, tile_m=tile_m, obstacles=obstacles, walls=walls,
                 params={"seed": seed, "terrain_amp_m": amp, "n_faces": int(len(mesh.faces))},
                 _atlas=atlas)
