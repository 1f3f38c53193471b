"""Tests for uwprior.synth.seabed and procedural views: every scene kind renders plausible,
reproducible frames with exact depth; open water is marked invalid."""

import numpy as np
import pytest

from uwprior.colour import linear_to_srgb, srgb_to_linear
from uwprior.errors import InputError
from uwprior.synth import render_procedural
from uwprior.synth.meshes import MATERIALS, icosphere, vertex_normals
from uwprior.synth.seabed import SCENE_KINDS, make_scene
from uwprior.synth.textures import crop_texture, procedural_textures

SIZE = (36, 48)


@pytest.mark.parametrize("kind", SCENE_KINDS)
def test_each_kind_renders(kind):
    s = render_procedural(7, SIZE, kind=kind, water="I", effects="none")
    d, rgb = s["depth"], s["rgb"]
    assert d.shape == SIZE and d.dtype == np.float32 and rgb.shape == SIZE + (3,)
    valid = d > 0
    assert valid.mean() > 0.2
    assert 0.05 < d[valid].min() and d[valid].max() < 400
    assert np.isfinite(rgb).all() and rgb.min() >= 0 and rgb.max() <= 1
    # open water shows pure B_inf and has no depth
    if (~valid).any():
        np.testing.assert_allclose(rgb[~valid], np.broadcast_to(s["water"].B_inf, rgb[~valid].shape), atol=1e-6)
        assert np.all(s["transmission"][~valid] == 0)
    # camera height within the stated AUV range above whatever is under it
    assert 0.5 - 1e-6 <= s["meta"]["view"]["altitude_m"] <= 5.0 + 1e-6


def test_reproducible_from_seed():
    a = render_procedural(11, SIZE)
    b = render_procedural(11, SIZE)
    c = render_procedural(12, SIZE)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    np.testing.assert_array_equal(a["depth"], b["depth"])
    assert a["meta"] == b["meta"]
    assert not np.array_equal(a["depth"], c["depth"])


def test_down_looking_altitude_matches_depth():
    # looking straight down over flat-ish ground: the central depth is about the altitude
    s = render_procedural(3, (32, 32), kind="flat", mode="down", effects="none", water="I")
    alt, tilt = s["meta"]["view"]["altitude_m"], s["meta"]["view"]["tilt_deg"]
    centre = s["depth"][14:18, 14:18].mean()
    assert 70 <= tilt <= 90
    assert 0.5 * alt < centre < 2.5 * alt


def _drawn_tilts(kind: str, mode: str, n: int, seed: int) -> np.ndarray:
    """Tilts of ``n`` cameras drawn in ``mode`` over a ``kind`` scene; checks on the way that each
    is 0.5-4 m up and that its forward axis really points as the drawn tilt says."""
    from uwprior.synth.procedural import SURVEY_ALTITUDE_M, sample_view
    from uwprior.synth.seabed import make_scene

    rng = np.random.default_rng(seed)
    scene = make_scene(rng, kind=kind)
    tilts = []
    for _ in range(n):
        _, T, view = sample_view(rng, scene, (24, 32), mode=mode)
        assert view["mode"] == mode
        assert SURVEY_ALTITUDE_M[0] <= view["altitude_m"] <= SURVEY_ALTITUDE_M[1]
        forward = T[:3, 2]  # camera z axis in the world (z up)
        np.testing.assert_allclose(-np.degrees(np.arcsin(forward[2])), view["tilt_deg"], atol=1e-6)
        tilts.append(view["tilt_deg"])
    return np.array(tilts)


def test_survey_mode_draws_its_layout():
    # the survey layout (issue 11): pitch -10..90, 0.5-4 m up, some looking up and some down
    tilts = _drawn_tilts("flat", "survey", 200, seed=0)
    assert tilts.min() >= -10 and tilts.max() <= 90
    assert 0.02 < (tilts < 0).mean() < 0.2 and 0.05 < (tilts >= 70).mean() < 0.25
    assert (tilts > 40).any()  # beyond the classic forward range


def test_facing_view_pitch_and_altitude():
    # issue 11: "facing" cameras pitch from 30 deg up to 15 deg down at survey altitudes
    from uwprior.synth.procedural import FACING_TILT_DEG

    tilts = _drawn_tilts("wall", "facing", 100, seed=1)
    assert FACING_TILT_DEG[0] <= tilts.min() and tilts.max() <= FACING_TILT_DEG[1]
    assert (tilts < -15).any() and (tilts > 5).any()


def test_facing_walls_break_the_depth_row_tie():
    # what the mode is for: over a wall scene, depth follows the row far less than in forward
    # views of the same kind (the shortcut the networks learned; issue 11)
    from uwprior.baselines import row_agreement

    rho = {}
    for mode in ("forward", "facing"):
        depths = [render_procedural(100 + i, (48, 64), effects="none", water="I", kind="wall", mode=mode)["depth"]
                  for i in range(6)]
        rho[mode] = np.mean([row_agreement(d, valid=d > 0) for d in depths])
    assert rho["facing"] < rho["forward"] - 0.2, rho


def test_depth_is_z_along_optical_axis():
    s = render_procedural(4, SIZE, effects="none", water="I")
    cam, T = s["camera"], s["pose"]
    hit = s["depth"] > 0
    pc = (s["position"][hit] - T[:3, 3]) @ T[:3, :3]  # world -> camera frame
    np.testing.assert_allclose(pc[:, 2], s["depth"][hit], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(pc, axis=1), s["range"][hit], rtol=1e-4, atol=1e-4)


def test_scene_contents():
    rng = np.random.default_rng(0)
    sc = make_scene(rng, kind="wall")
    m = sc.mesh
    assert len(sc.walls) == 1 and m.materials.shape == (len(m.vertices), len(MATERIALS))
    np.testing.assert_allclose(m.materials.sum(1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(sc.normals, axis=1), 1.0, atol=1e-6)
    assert sc.textures.shape[0] == len(MATERIALS)
    canyon = make_scene(np.random.default_rng(1), kind="canyon")
    c = canyon.terrain.canyon
    # the canyon floor runs through the focus centre: walls rise away from it
    h0 = canyon.terrain.height(np.array([0.0]), np.array([0.0]))[0]
    n = np.array([-np.sin(c["angle"]), np.cos(c["angle"])]) * (c["width"] / 2 + c["edge"] + 8)
    h1 = canyon.terrain.height(np.array([n[0], -n[0]]), np.array([n[1], -n[1]]))
    assert np.all(h1 > h0 + 0.5 * c["height"] - 3 * canyon.terrain.amp)
    with pytest.raises(InputError):
        make_scene(rng, kind="volcano")


def test_ground_sees_rocks():
    sc = make_scene(np.random.default_rng(2), kind="boulders")
    x, y, z, r = max(sc.obstacles, key=lambda o: o[3])
    terrain = sc.terrain.height(np.array([x]), np.array([y]))[0]
    assert sc.ground(x, y) > terrain + 0.1


def test_textures_and_helpers():
    rng = np.random.default_rng(0)
    tex = procedural_textures(rng, 32)
    assert tex.shape == (len(MATERIALS), 32, 32, 3) and tex.min() >= 0 and tex.max() <= 1
    assert tex[0].mean() > tex[4].mean()  # sand paler than basalt
    img = rng.uniform(0, 1, (50, 70, 3)).astype(np.float32)
    t = crop_texture(rng, img, 32)
    np.testing.assert_allclose(t[:, :16], t[:, 16:][:, ::-1])  # mirrored, so it tiles seamlessly
    x = np.linspace(0, 1, 101, dtype=np.float32)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-5)
    v, f = icosphere(2)
    n = vertex_normals(v, f)
    np.testing.assert_allclose((n * v).sum(1), 1.0, atol=0.02)  # outward on a unit sphere
