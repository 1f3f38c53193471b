"""uwprior.completion: metric depth from sparse ranges, on renderings with known depth."""

import warnings

import numpy as np
import pytest
from scipy.interpolate import griddata

from conftest import procedural_sparse_scene
import uwprior
from uwprior import completion as C
from uwprior.errors import InputError
from uwprior.synth.sparse import simulate_sparse



@pytest.fixture(scope="module")
def scene():
    """A bundled procedural rendering (120x160) with its exact depth and keypoint ranges."""
    return procedural_sparse_scene(150)


def _abs_rel(pred, gt):
    m = gt > 0
    return float(np.mean(np.abs(pred[m] - gt[m]) / gt[m]))


def test_simulated_points_sit_on_valid_depth_and_keypoints(scene):
    rgb, depth, pts = scene
    assert 100 <= len(pts) <= 150
    r, c = pts[:, 0].astype(int), pts[:, 1].astype(int)
    assert np.all(depth[r, c] > 0)
    np.testing.assert_allclose(pts[:, 2], depth[r, c], rtol=1e-6)
    noisy = simulate_sparse(rgb, depth, np.random.default_rng(1), n=200, noise=0.05, outliers=0.0)
    rel = noisy[:, 2] / depth[noisy[:, 0].astype(int), noisy[:, 1].astype(int)] - 1
    assert 0.03 < rel.std() < 0.07


def test_local_with_a_perfect_relative_map_returns_the_truth(scene):
    _, depth, pts = scene
    relative = 0.02 * depth + 0.3       # any positive scale and shift: what a perfect prior gives
    res = C.complete(pts, relative=relative, method="local")
    assert res.info["weight"] == 1.0
    m = depth > 0
    np.testing.assert_allclose(res.depth[m], depth[m], rtol=1e-3)


def test_local_with_a_constant_map_reduces_to_the_points_alone(scene):
    _, depth, pts = scene
    flat = np.full(depth.shape, 0.5)
    lin = C.complete(pts, relative=flat, method="local", base="linear")
    ref = C.complete(pts, depth.shape, method="interp")
    np.testing.assert_allclose(lin.depth, ref.depth, rtol=1e-5)
    spl = C.complete(pts, relative=flat, method="local")
    np.testing.assert_allclose(spl.depth, C.complete(pts, depth.shape, method="spline").depth, rtol=1e-5)


def test_local_ignores_a_relative_map_that_predicts_nothing(scene):
    _, depth, pts = scene
    noise = np.random.default_rng(3).random(depth.shape)
    res = C.complete(pts, relative=noise, method="local")
    spline = C.complete(pts, depth.shape, method="spline").depth
    # either the weight goes to 0 or the fitted scale is ~0: the noise cannot do harm
    assert _abs_rel(res.depth, depth) < _abs_rel(spline, depth) + 0.005


def test_interp_is_the_delaunay_baseline(scene):
    _, depth, pts = scene
    h, w = depth.shape
    rr, cc = np.mgrid[0:h, 0:w]
    lin = griddata(pts[:, :2], pts[:, 2], (rr, cc), method="linear")
    near = griddata(pts[:, :2], pts[:, 2], (rr, cc), method="nearest")
    ref = np.where(np.isfinite(lin), lin, near)
    np.testing.assert_allclose(C.complete(pts, depth.shape, method="interp").depth, ref, rtol=1e-6)


def test_spline_beats_interp_and_affine_is_global(scene):
    _, depth, pts = scene
    spline = C.complete(pts, depth.shape, method="spline").depth
    interp = C.complete(pts, depth.shape, method="interp").depth
    assert _abs_rel(spline, depth) < _abs_rel(interp, depth)
    aff = C.complete(pts, relative=depth * 2.0 + 1.0, method="affine")
    np.testing.assert_allclose(aff.info["affine"]["scale"], 0.5, rtol=1e-4)
    np.testing.assert_allclose(aff.info["affine"]["shift"], -0.5, atol=1e-3)


def test_outliers_do_not_move_affine_or_spline(scene):
    _, depth, pts = scene
    bad = pts.copy()
    idx = np.random.default_rng(5).choice(len(bad), len(bad) // 10, replace=False)
    bad[idx, 2] *= 3.0
    relative = 0.02 * depth + 0.3
    a0 = C.complete(pts, relative=relative, method="affine").info["affine"]
    a1 = C.complete(bad, relative=relative, method="affine").info["affine"]
    np.testing.assert_allclose(a1["scale"], a0["scale"], rtol=1e-3)
    np.testing.assert_allclose(a1["shift"], a0["shift"], atol=1e-3)
    clean = C.complete(pts, depth.shape, method="spline")
    dirty = C.complete(bad, depth.shape, method="spline")
    assert dirty.info["n_outliers"] >= len(idx) * 0.8
    assert _abs_rel(dirty.depth, depth) < _abs_rel(clean.depth, depth) + 0.01


def test_closed_form_leave_one_out_matches_refitting():
    rng = np.random.default_rng(0)
    xy = rng.random((25, 2))
    v = np.sin(3 * xy[:, :1]) + xy[:, 1:] ** 2 + 0.01 * rng.standard_normal((25, 1))
    for smoothing in (0.0, 1e-3, 1e-1):
        sp = C._fit_spline(xy, v, smoothing)
        for i in (0, 7, 24):
            keep = np.arange(25) != i
            pred = C._fit_spline(xy[keep], v[keep], smoothing)(xy[i:i + 1])
            np.testing.assert_allclose(sp.loo[i], v[i] - pred[0], rtol=1e-6, atol=1e-9)


def test_outlier_refit_by_downdate_equals_a_fresh_fit():
    rng = np.random.default_rng(2)
    xy = rng.random((40, 2))
    v = np.column_stack([np.cos(2 * xy[:, 0]) + xy[:, 1], xy[:, 0] * xy[:, 1]])
    v[[3, 17], 0] += 3.0                       # two gross outliers
    sp, keep = C._robust_fit(xy, v, 1e-3)
    assert not keep[3] and not keep[17] and keep.sum() >= 30
    ref = C._fit_spline(xy[keep], v[keep], 1e-3)
    np.testing.assert_allclose(sp.weights, ref.weights, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(sp.poly, ref.poly, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(sp.loo, ref.loo, rtol=1e-5, atol=1e-8)


def test_spline_without_smoothing_interpolates_the_points(scene):
    _, depth, pts = scene
    res = C.complete(pts, depth.shape, method="spline", smoothing=0.0, step=1)
    r, c = pts[:, 0].astype(int), pts[:, 1].astype(int)
    np.testing.assert_allclose(res.depth[r, c], pts[:, 2], rtol=1e-4)


def test_other_resolution_relative_map_and_output_shape(scene):
    _, depth, pts = scene
    small = (0.02 * depth + 0.3)[::2, ::2]
    res = C.complete(pts, depth.shape, relative=small, method="local")
    assert res.depth.shape == depth.shape and res.depth.dtype == np.float32
    assert np.all(res.depth > 0)


@pytest.mark.parametrize("points, msg", [
    (np.zeros((4, 2)), "expected (N, 3)"),
    (np.array([[1, 1, 1.0], [2, 2, np.nan], [3, 3, 1.0], [4, 4, 1.0]]), "NaN, inf or depth <= 0"),
    (np.array([[1, 1, 1.0], [2, 2, -1.0], [3, 3, 1.0], [4, 4, 1.0]]), "NaN, inf or depth <= 0"),
    (np.array([[1, 1, 1.0], [2, 2, np.inf], [3, 3, 1.0], [4, 4, 1.0]]), "NaN, inf or depth <= 0"),
    (np.array([[500, 1, 1.0], [600, 2, 1.0], [700, 3, 1.0]]), "outside the 20x30 image"),
    (np.array([[1, 1, 1.0], [1, 1, 2.0], [3, 3, 1.0], [4, 4, 1.0]]), "different depths"),
    (np.array([[1, 1, 1.0], [2, 2, 1.0]]), "needs >= 3"),
    (np.zeros((0, 3)), "no points"),
])
def test_bad_points_are_refused_with_one_line(points, msg):
    with pytest.raises(InputError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        C.prepare_points(points, (20, 30))


def test_points_outside_warn_and_duplicates_merge():
    pts = np.array([[1, 1, 1.0], [1, 1, 1.0], [5, 5, 2.0], [9, 9, 3.0], [99, 1, 4.0]])
    with pytest.warns(UserWarning, match="1 of 5 points lie outside"):
        kept, info = C.prepare_points(pts, (20, 30))
    assert len(kept) == 3 and info["n_duplicates"] == 1 and info["n_outside"] == 1


def test_methods_needing_a_relative_map_say_so(scene):
    _, depth, pts = scene
    with pytest.raises(InputError, match="needs a relative depth map"):
        C.complete(pts, depth.shape, method="local")
    with pytest.raises(InputError, match="unknown completion method"):
        C.complete(pts, depth.shape, method="magic")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        C.complete(pts, depth.shape, method="spline")


def test_local_keeps_a_near_object_the_map_shows_and_drops_a_wrong_range():
    # a wall 5-6 m away with a box 1 m in front of it; one range on the box, a grid on the wall
    h, w = 120, 160
    rr, cc = np.mgrid[0:h, 0:w]
    depth = 5.0 + cc / w
    depth[50:70, 70:90] = 1.0
    grid = [(r, c) for r in range(5, h, 15) for c in range(5, w, 15)]
    pts = np.array([(r, c, depth[r, c]) for r, c in grid] + [(60.0, 80.0, 1.0)])
    relative = 0.3 * depth + 2.0                 # the map shows the box exactly
    res = C.complete(pts, relative=relative, method="local")
    # judged on raw log depth (the points alone) the box's range stood out and was dropped
    assert res.info["n_outliers"] == 0 and len(res.points) == len(pts)
    assert abs(res.depth[60, 80] - 1.0) < 0.02
    bad = pts.copy()
    bad[10, 2] *= 3.0                            # a wrong range on the wall is still dropped
    res = C.complete(bad, relative=relative, method="local")
    assert res.info["n_outliers"] == 1
    assert not np.any(np.all(res.points == bad[10], axis=1))
    assert any(np.all(res.points == bad[-1], axis=1))


def test_an_outliers_neighbours_are_taken_back():
    # one range 3x too far at a corner of a grid on a wall: its neighbours' leave-one-out
    # residuals are spoiled by it, but once it is gone they fit, and they are kept
    h, w = 120, 160
    grid = [(r, c) for r in range(5, h, 15) for c in range(5, w, 15)]
    pts = np.array([(r, c, 5.0 + c / w) for r, c in grid])
    pts[10, 2] *= 3.0
    for kw in (dict(method="spline"), dict(method="local", relative=np.tile(np.arange(w, dtype=float), (h, 1)))):
        res = C.complete(pts, (h, w), **kw)
        assert res.info["n_outliers"] == 1, kw["method"]
        assert len(res.points) == len(pts) - 1 and not np.any(np.all(res.points == pts[10], axis=1))


@pytest.mark.parametrize("layout", ["row", "column", "diagonal", "three"])
def test_collinear_points_give_a_sane_map(layout):
    """Points on one line (a laser line, dots side by side) do not determine a plane: the
    bordered spline system is singular, and scipy's inverse only warns and returns garbage (the
    map sat at the extrapolation clamp, 'local' gave inf and 0). Along the line the fit follows
    the ranges, across it it stays level; 'local' with the true map returns the truth."""
    h, w = 60, 80
    rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
    k = np.arange(8)
    if layout == "row":
        r, c = np.full(8, 30.0), 5.0 + 10 * k
    elif layout == "column":
        r, c = 4.0 + 7 * k, np.full(8, 40.0)
    elif layout == "diagonal":
        r, c = 5.0 + 7 * k, 6.0 + 9 * k
    else:  # the fewest points completion takes, in a row
        r, c = np.full(3, 50.0), np.array([10.0, 20.0, 70.0])
    # true depth varies along the line only (level across it)
    u = np.array([r[-1] - r[0], c[-1] - c[0]])
    u /= np.linalg.norm(u)
    truth = 2.0 + 0.02 * ((rr - r[0]) * u[0] + (cc - c[0]) * u[1])
    pts = np.column_stack([r, c, truth[r.astype(int), c.astype(int)]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=Warning)  # no ill-conditioned-matrix warning either
        for method in ("spline", "local"):
            out = C.complete(pts, (h, w), relative=truth, method=method).depth
            assert np.isfinite(out).all() and out.min() > 0, method
            err = np.abs(out / truth - 1)
            assert err.max() < 0.03, (layout, method, float(err.max()))
