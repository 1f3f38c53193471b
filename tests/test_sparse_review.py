"""Sparse-range completion: extrapolation, outliers beyond the spline's subsample and the info
counts, on a rendering with known depth (the bundled procedural frame) and ramps of known depth."""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import procedural_sparse_scene
import uwprior
from uwdepth.cli.main import main
from uwprior import completion as C
from uwprior.io import read_sparse

SAMPLES = Path(__file__).resolve().parents[1] / "data_samples"


@pytest.fixture(scope="module")
def scene():
    """The bundled procedural rendering (120x160), its exact depth and 300 exact keypoint ranges."""
    return procedural_sparse_scene(300)


def _corner(pts, shape):
    """The points in the bottom-left corner only (a robot that sees the seabed beside it)."""
    h, w = shape
    return pts[(pts[:, 0] > 0.55 * h) & (pts[:, 1] < 0.45 * w)]


def test_local_with_a_constant_map_is_spline_also_where_it_extrapolates(scene):
    """The documented reduction (a constant relative map gives exactly ``spline``) held only
    where the points surround the pixel: ``local`` extrapolated the points' plane unclamped
    (10 % beyond ``spline`` here, 8.7x on a 240x320 render) where ``spline`` holds it within 1.5x."""
    _, depth, pts = scene
    sel = _corner(pts, depth.shape)
    assert len(sel) >= 10
    spl = C.complete(sel, depth.shape, method="spline").depth
    assert spl.max() <= C.EXTRAPOLATION_FACTOR * sel[:, 2].max() * (1 + 1e-5)
    for rel in (np.full(depth.shape, 0.5), np.random.default_rng(1).random(depth.shape) + 0.1):
        res = C.complete(sel, relative=rel, method="local", weight=0.0)
        np.testing.assert_allclose(res.depth, spl, rtol=1e-5)
    flat = C.complete(sel, relative=np.full(depth.shape, 0.5), method="local")
    np.testing.assert_allclose(flat.depth, spl, rtol=1e-5)


def test_local_with_the_true_map_still_returns_the_truth_from_a_corner(scene):
    """Holding the log-ratio's extrapolation does not hold back a map that predicts the points."""
    _, depth, pts = scene
    sel = _corner(pts, depth.shape)
    res = C.complete(sel, relative=0.02 * depth + 0.3, method="local")
    m = depth > 0
    assert res.info["weight"] == 1.0
    np.testing.assert_allclose(res.depth[m], depth[m], rtol=1e-3)


def test_local_with_points_in_one_pixel_gives_a_map_not_an_error():
    """Three ranges a hundredth of a pixel apart: ``spline`` gives a map, ``local`` raised the
    'no usable depth' guard (its unclamped extrapolation overflowed)."""
    pts = np.array([[10, 10, 1.0], [10.01, 10, 1.2], [10.02, 10.01, 1.1]])
    rel = np.random.default_rng(0).random((40, 60)) + 0.1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = C.complete(pts, relative=rel, method="local")
    assert np.isfinite(res.depth).all() and res.depth.min() > 0
    assert 1.0 <= res.depth[10, 10] <= 1.2


def test_spline_extrapolation_is_held_by_the_inliers_not_by_a_rejected_outlier():
    """The 1.5x hold is of the measured range: a range that was rejected as a gross outlier
    (5x too far) widened it, and the extrapolated plane ran on to 4.5x the farthest inlier."""
    h, w = 120, 160
    grid = [(r, c) for r in range(5, 60, 8) for c in range(5, 60, 8)]
    pts = np.array([(r, c, 2.0 + 0.05 * c) for r, c in grid])
    pts[20, 2] *= 5.0
    res = C.complete(pts, (h, w), method="spline")
    assert res.info["n_outliers"] == 1
    inl = np.delete(pts, 20, axis=0)
    assert res.depth.max() <= C.EXTRAPOLATION_FACTOR * inl[:, 2].max() * (1 + 1e-5)


@pytest.mark.parametrize("method", ["spline", "local"])
def test_outliers_beyond_the_spline_subsample_are_dropped(scene, monkeypatch, method):
    """With more points than the spline solves with, the points left out of its subsample were
    never judged: their gross outliers stayed in ``.points`` (which the learned completion keeps
    exactly) and were not counted."""
    _, depth, _ = scene
    rr, cc = np.nonzero(depth > 0)
    rng = np.random.default_rng(3)
    i = rng.choice(len(rr), 600, replace=False)
    pts = np.column_stack([rr[i], cc[i], depth[rr[i], cc[i]]]).astype(np.float64)
    bad = rng.choice(len(pts), 12, replace=False)
    pts[bad, 2] *= 3.0
    monkeypatch.setattr(C, "SPLINE_MAX_POINTS", 200)
    res = C.complete(pts, depth.shape, relative=0.02 * depth + 0.3, method=method)
    assert res.info["n_spline"] == 200
    kept = [b for b in bad if np.any(np.all(res.points == pts[b], axis=1))]
    assert kept == []
    assert res.info["n_outliers"] >= len(bad)
    assert len(res.points) >= len(pts) - 2 * len(bad)


@pytest.mark.parametrize("method", ["spline", "local", "interp", "affine"])
def test_info_counts_add_up_to_the_points_given(scene, method):
    """``n_used`` is the number of points the result rests on (``len(.points)``): it counted the
    rejected outliers too, so given != outside + duplicates + outliers + used."""
    _, depth, pts = scene
    p = pts.copy()
    p[[3, 40, 90], 2] *= 4.0
    p = np.vstack([p, p[:5], [[999.0, 5.0, 2.0]]])
    with pytest.warns(UserWarning, match="outside"):
        res = C.complete(p, depth.shape, relative=0.02 * depth + 0.3, method=method)
    info = res.info
    assert info["n_used"] == len(res.points)
    assert info["n_given"] == len(p) and info["n_outside"] == 1 and info["n_duplicates"] == 5
    assert info["n_given"] == (info["n_outside"] + info["n_duplicates"] + info.get("n_outliers", 0)
                               + info["n_used"])
    if method in ("spline", "local"):
        assert info["n_outliers"] == 3


def test_predict_json_counts_the_points_used(tmp_path):
    """``uwdepth predict --sparse``: the JSON's ``n_used`` leaves out the rejected outliers."""
    image = SAMPLES / "underwater" / "rgb" / "0000.png"
    pts = read_sparse(SAMPLES / "underwater" / "sparse" / "0000.csv")
    pts = np.unique(pts, axis=0)
    pts[[10, 100, 200], 2] *= 5.0
    csv = tmp_path / "p.csv"
    np.savetxt(csv, pts, delimiter=",", header="row,col,depth_m", comments="", fmt="%.6f")
    out = tmp_path / "o"
    assert main(["predict", str(image), "--sparse", str(csv), "--out", str(out), "--no-progress"]) == 0
    meta = json.loads((out / "0000_depth.json").read_text())
    assert meta["n_outliers"] >= 3
    assert meta["n_used"] == meta["n_given"] - meta["n_outside"] - meta["n_duplicates"] - meta["n_outliers"]


def _bad_csv(tmp_path, rows):
    csv = tmp_path / "bad.csv"
    csv.write_text("row,col,depth_m\n" + "".join(f"{r}\n" for r in rows))
    return csv


@pytest.mark.parametrize("depth", ["1e300", "1e-300"])
def test_predict_absurd_sparse_depth_refused_by_value(tmp_path, capsys, depth):
    """A finite but absurd depth (an export or unit error) passed the check and failed later as
    'too few or degenerate points'; it is refused up front, naming the CSV, value and range."""
    csv = _bad_csv(tmp_path, ["10,10,1.5", "20,20,2", f"30,30,{depth}", "40,40,2.5"])
    out = tmp_path / "o"
    assert main(["predict", str(SAMPLES / "underwater" / "rgb" / "0000.png"), "--sparse", str(csv),
                 "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(csv) in err and "line 4" in err and f"{float(depth):g}" in err, err
    assert "[1e-06, 100000]" in err and "degenerate" not in err, err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("row, cols", [("20,nan,2", "col"), ("inf,20,2", "row"), ("nan,inf,2", "row and col")])
def test_predict_non_finite_sparse_coordinate_named_not_depth(tmp_path, capsys, row, cols):
    """A NaN or inf row/col was reported as 'depth_m must be metres > 0' (the wrong column)."""
    csv = _bad_csv(tmp_path, ["10,10,1.5", row, "30,30,2", "40,40,2.5"])
    out = tmp_path / "o"
    assert main(["predict", str(SAMPLES / "underwater" / "rgb" / "0000.png"), "--sparse", str(csv),
                 "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(csv) in err and "line 3" in err and f"{cols} not finite" in err, err
    assert "depth_m must" not in err and "depth <= 0" not in err, err
    assert not out.exists() or not any(out.iterdir())


def test_restore_sparse_error_names_the_csv(tmp_path, capsys):
    """``restore --sparse CSV``: a CSV that reads but cannot be completed (2 points) was reported
    as 'sparse points: ...', not by its path as ``predict --sparse`` does."""
    csv = _bad_csv(tmp_path, ["10,10,1.5", "20,20,2"])
    out = tmp_path / "o"
    u = SAMPLES / "underwater"
    assert main(["restore", str(u / "rgb" / "0000.png"), "--depth", str(u / "depth" / "0000.tif"),
                 "--sparse", str(csv), "--out", str(out), "--no-progress", "--no-figure"]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "needs >= 3" in err, err
    assert str(csv) in err and "sparse points" not in err, err
    assert not out.exists() or not list(out.glob("0000_restored*"))
