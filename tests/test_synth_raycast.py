"""Tests for uwprior.synth.raycast: each Numba kernel against its NumPy reference, and the
z-buffer against analytic geometry (plane, sphere)."""

import numpy as np
import pytest

from uwprior.synth import noise
from uwprior.synth import raycast as rc
from uwprior.synth import reference as sref
from uwprior.synth.camera import Camera, pose
from uwprior.synth.meshes import grid_faces, icosphere


def _agree(a, b, cam, frac=0.995):
    d1, f1, b1 = a
    d2, f2, b2 = b
    same = f1 == f2
    # pixels whose centre lies exactly on a shared edge may pick either triangle
    assert same.mean() >= frac
    hit = same & (f1 >= 0)
    np.testing.assert_allclose(d1[hit], d2[hit], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b1[hit], b2[hit], atol=1e-4)


def test_rasterize_matches_ray_casting_random_triangles():
    rng = np.random.default_rng(0)
    cam = Camera.from_fov((30, 40), 70)
    v = rng.uniform([-2, -2, 0.5], [2, 2, 5], (90, 3))
    f = rng.integers(0, 90, (60, 3))
    _agree(rc.rasterize(v, f, cam), sref.rasterize_reference(v, f, cam), cam)


def test_rasterize_near_plane_clipping_matches_reference():
    # triangles that cross the near plane and reach behind the camera (a seabed under the camera)
    cam = Camera.from_fov((24, 32), 80)
    x, y = np.meshgrid(np.linspace(-3, 3, 7), np.linspace(-1, 6, 8), indexing="ij")
    world = np.stack([y.ravel(), -x.ravel(), np.zeros(x.size) + 0.1 * np.sin(x.ravel() * 3)], 1)
    T = pose((0.0, 0.0, 0.6), 0.0, 30.0)
    vc = rc.to_camera(world, T)
    assert (vc[:, 2] < rc.NEAR_M).any() and (vc[:, 2] > 1).any()
    f = grid_faces(7, 8)
    a = rc.rasterize(vc, f, cam)
    _agree(a, sref.rasterize_reference(vc, f, cam), cam, frac=0.98)
    assert (a[0] > 0).mean() > 0.5


def test_rasterize_plane_depth_exact():
    # plane z = 2 in front of the camera, two big triangles
    cam = Camera.from_fov((20, 30), 60)
    v = np.array([[-10, -10, 2.0], [10, -10, 2.0], [-10, 10, 2.0], [10, 10, 2.0]])
    f = np.array([[0, 1, 2], [1, 3, 2]])
    d, face, _ = rc.rasterize(v, f, cam)
    assert np.all(face >= 0)
    np.testing.assert_allclose(d, 2.0, rtol=1e-6)
    # tilted plane z = 2 + 0.5 x: depth from the ray equation z = 2 / (1 - 0.5 x/z)
    v2 = v.copy()
    v2[:, 2] = 2.0 + 0.5 * v2[:, 0]
    v2 = v2[[0, 1, 2, 3]]
    v2[[0, 2], 0] = -2.0
    v2[[0, 2], 2] = 1.0
    d2, face2, _ = rc.rasterize(v2, f, cam)
    xr = cam.rays()[..., 0]
    expect = 2.0 / (1.0 - 0.5 * xr)
    hit = face2 >= 0
    assert hit.mean() > 0.9
    np.testing.assert_allclose(d2[hit], expect[hit], rtol=1e-5)


def test_rasterize_sphere_close_to_analytic():
    cam = Camera.from_fov((40, 40), 50)
    v, f = icosphere(4)
    centre = np.array([0.1, -0.05, 4.0])
    d, face, _ = rc.rasterize(v + centre, f, cam)
    r = cam.rays().reshape(-1, 3).astype(np.float64)
    # ray p = s r, |s r - c| = 1 -> nearest s; z-depth = s (r_z = 1)
    a = (r * r).sum(1)
    b = -2 * r @ centre
    c = centre @ centre - 1.0
    disc = b * b - 4 * a * c
    s = (-b - np.sqrt(np.clip(disc, 0, None))) / (2 * a)
    inside = (disc > 0.05).reshape(d.shape)
    assert np.all(face[inside] >= 0)
    # a level-4 icosphere deviates from the sphere by < 1 - cos(edge/2) ~ 0.2 %
    np.testing.assert_allclose(d[inside], s.reshape(d.shape)[inside], rtol=5e-3)
    assert np.all(d[disc.reshape(d.shape) < -0.05] == 0)


def test_to_camera_matches_reference():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(50, 3))
    T = pose((1.0, 2.0, 3.0), 33.0, 21.0, 4.0)
    np.testing.assert_allclose(rc.to_camera(p, T), sref.to_camera_reference(p, T), atol=1e-12)
    # the camera centre maps to the origin and a point ahead to +z
    np.testing.assert_allclose(rc.to_camera(T[None, :3, 3], T), 0, atol=1e-12)
    ahead = T[:3, 3] + 2.0 * T[:3, 2]
    np.testing.assert_allclose(rc.to_camera(ahead[None], T)[0], [0, 0, 2.0], atol=1e-12)


def test_fbm_matches_reference():
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-100, 100, (2, 500))
    a = noise.fbm(x, y, seed=17, octaves=5, base_m=3.0, gain=0.6)
    np.testing.assert_allclose(a, sref.fbm_reference(x, y, seed=17, octaves=5, base_m=3.0, gain=0.6), atol=1e-12)
    assert a.std() > 0.1 and np.abs(a).max() < 1 / (1 - 0.6)
    # per-point octave limit: the NumPy twin agrees, long wavelengths only changes little
    mw = rng.uniform(0.0, 4.0, 500)
    lod = noise.fbm(x, y, seed=17, octaves=5, base_m=3.0, gain=0.6, min_wavelength_m=mw)
    np.testing.assert_allclose(lod, sref.fbm_reference(x, y, seed=17, octaves=5, base_m=3.0, gain=0.6,
                                                     min_wavelength_m=mw), atol=1e-12)
    full = noise.fbm(x, y, seed=17, octaves=5, base_m=3.0, gain=0.6)
    assert np.array_equal(lod[mw < 3.0 / 16], full[mw < 3.0 / 16])
    assert not np.allclose(lod, full)
    # continuity: nearby points have nearby values
    assert np.abs(noise.fbm(x + 1e-4, y, seed=17) - noise.fbm(x, y, seed=17)).max() < 0.05


def test_mip_atlas_levels_are_box_averages():
    rng = np.random.default_rng(3)
    tex = rng.uniform(0, 1, (2, 16, 16, 3)).astype(np.float32)
    atlas, offs, nlev = rc.mip_atlas(tex)
    assert nlev == 5 and atlas.shape == (2, 16, 24, 3)
    r, c = offs[1]
    np.testing.assert_allclose(atlas[:, r:r + 8, c:c + 8], tex.reshape(2, 8, 2, 8, 2, 3).mean((2, 4)), atol=1e-6)
    r, c = offs[4]
    np.testing.assert_allclose(atlas[:, r, c], tex.mean((1, 2)), atol=1e-6)
    with pytest.raises(ValueError):
        rc.mip_atlas(np.zeros((1, 12, 12, 3)))


def test_shade_matches_reference():
    rng = np.random.default_rng(4)
    cam = Camera.from_fov((24, 32), 70)
    x, y = np.meshgrid(np.linspace(-4, 4, 9), np.linspace(0.2, 12, 10), indexing="ij")
    world = np.stack([y.ravel(), x.ravel(), 0.3 * np.sin(x.ravel()) * np.cos(y.ravel())], 1)
    f = grid_faces(9, 10)
    T = pose((0.0, 0.0, 1.0), 0.0, 25.0)
    d, face, bary = rc.rasterize(rc.to_camera(world, T), f, cam)
    nrm = rng.normal(size=world.shape) * 0.3 + [0, 0, 1]
    tint = rng.uniform(0.7, 1.2, world.shape)
    mats = rng.dirichlet(np.ones(3), len(world))
    tex = rng.uniform(0, 1, (3, 32, 32, 3)).astype(np.float32)
    tile = np.array([0.5, 1.0, 2.0])
    got = rc.shade(face, bary, d, f, world, nrm, tint, mats, tex, tile, cam, T[:3, 3])
    ref = sref.shade_reference(face, bary, d, f, world, nrm, tint, mats, tex, tile, cam, T[:3, 3])
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, atol=2e-5)
    pos, n, alb = got
    hit = face >= 0
    np.testing.assert_allclose(np.linalg.norm(n[hit], axis=1), 1.0, atol=1e-5)
    # the surface point lies on the pixel's ray at the rasterised depth
    pc = rc.to_camera(pos[hit], T)
    np.testing.assert_allclose(pc[:, 2], d[hit], rtol=1e-4)
    assert np.all(alb[~hit] == 0) and alb[hit].min() >= 0


def _crease(cam, depth_plane=3.0):
    """A plane z = const (facing the camera) and a V-shaped crease; returns depth, camera normals."""
    h, w = cam.height, cam.width
    r = cam.rays()
    flat = np.full((h, w), depth_plane, np.float32)
    n_flat = np.zeros((h, w, 3), np.float32)
    n_flat[..., 2] = -1.0
    # groove: two planes Z = 3 - |X| meeting at Z = 3 (its deepest line, running vertically)
    x = r[..., 0]
    z = np.where(x < 0, 3.0 / (1 - x), 3.0 / (1 + x))  # along each ray X = x Z
    z = np.where(np.abs(x) < 1e-6, 3.0, z)
    n = np.zeros((h, w, 3), np.float32)
    s2 = np.float32(np.sqrt(0.5))
    n[..., 0] = np.where(x < 0, s2, -s2)
    n[..., 2] = -s2
    return flat, n_flat, z.astype(np.float32), n


def test_ambient_occlusion_matches_reference_and_geometry():
    cam = Camera.from_fov((40, 60), 60)
    flat, n_flat, crease, n_crease = _crease(cam)
    a = rc.ambient_occlusion(flat, n_flat, cam, radius_m=0.3)
    np.testing.assert_array_equal(a, sref.ambient_occlusion_reference(flat, n_flat, cam, radius_m=0.3))
    assert np.all(a == 1.0)  # nothing above an open plane
    b = rc.ambient_occlusion(crease, n_crease, cam, radius_m=0.5)
    np.testing.assert_array_equal(b, sref.ambient_occlusion_reference(crease, n_crease, cam, radius_m=0.5))
    centre = b[:, 28:32].mean()
    edge = np.concatenate([b[:, :5], b[:, -5:]]).mean()
    assert centre < 0.85 and edge > centre + 0.1  # the groove is occluded, its far slopes less
    # open water never occludes
    flat[:, :30] = 0
    assert np.all(rc.ambient_occlusion(flat, n_flat, cam)[:, :30] == 1.0)
