"""Triangle meshes of the procedural seabed: the :class:`Mesh` type, normals, grids, spheres,
rock fields, walls with overhangs, pilings and wrecks.

World frame: metres, z up (see :mod:`uwprior.synth.camera`). Materials (columns of
:attr:`Mesh.materials`): 0 sand, 1 rock, 2 weed, 3 encrusting life (coral/sponge colours),
4 "crop" (a crop of an in-air frame when one is given, else a second, darker rock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .noise import fbm

if TYPE_CHECKING:  # rock fields sit on a terrain; the terrain module builds on these meshes
    from .terrain import Terrain

MATERIALS = ("sand", "rock", "weed", "life", "crop")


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
