"""Procedural seabed scenes: fractal terrain, rock fields, boulders, canyons, walls with overhangs,
pilings, wrecks and fish, as one triangle mesh with per-vertex materials, plus tileable textures.

World frame: metres, z up (see :mod:`uwprior.synth.camera`). Everything is drawn from a
``numpy.random.Generator``, so a scene is reproducible from its seed.

Materials (columns of :attr:`Scene.materials`): 0 sand, 1 rock, 2 weed, 3 encrusting life
(coral/sponge colours), 4 "crop" (a crop of an in-air frame when one is given, else a second,
darker rock). Textures are linear RGB albedo in [0, 1].

This module assembles a :class:`Scene`; its parts live in :mod:`~uwprior.synth.meshes`,
:mod:`~uwprior.synth.terrain` and :mod:`~uwprior.synth.textures`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .meshes import Mesh, cylinder_mesh, rock_field, wall_mesh, wreck_mesh
from .raycast import mip_atlas
from .terrain import Terrain
from .textures import texture_set

SCENE_KINDS = ("rocks", "boulders", "canyon", "wall", "reef", "pilings", "wreck", "flat")
# How often each kind is drawn: canyons and walls are frequent because the real dev set
# (FLSea) is full of them (FEASIBILITY.md).
SCENE_WEIGHTS = (0.2, 0.14, 0.2, 0.18, 0.1, 0.05, 0.05, 0.08)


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
