"""Tests for uwdepth.refine.infer: sparse metric scale, back-projection, PLY files."""

import numpy as np
import pytest

from uwprior.errors import InputError
from uwdepth.refine.infer import parse_intrinsics, point_cloud, save_ply


def test_predictor_affine_recovers_scale_and_shift():
    """``--sparse-method affine`` (the old --sparse): one scale + shift of the relative map."""
    from uwprior.completion import complete

    rel = np.linspace(0.1, 1.0, 40 * 50, dtype=np.float32).reshape(40, 50)
    true = 4.0 * rel + 0.5
    rows, cols = np.mgrid[0:40:5, 0:50:7]
    pts = np.stack([rows.ravel(), cols.ravel(), true[rows, cols].ravel()], 1).astype(np.float64)
    res = complete(pts, relative=rel, method="affine")
    fit = res.info["affine"]
    assert fit["scale"] == pytest.approx(4.0, rel=1e-3) and fit["shift"] == pytest.approx(0.5, abs=1e-2)
    np.testing.assert_allclose(res.depth, true, rtol=1e-3, atol=1e-3)
    inv = pts.copy()
    inv[:, 2] = 10.0 - inv[:, 2]   # points that contradict the map's order: a warning, median range
    with pytest.warns(UserWarning, match="contradict"):
        res = complete(inv, relative=rel, method="affine")
    assert res.info["affine"]["unusable"] and np.ptp(res.depth) == 0


def test_point_cloud_plane_and_ply(tmp_path):
    depth = np.full((4, 6), 2.0, np.float32)
    depth[0, 0] = 0.0  # invalid pixels are dropped
    rgb = np.zeros((4, 6, 3), np.float32)
    xyz, col = point_cloud(depth, rgb, (100.0, 100.0, 3.0, 2.0))
    assert len(xyz) == 23 and np.allclose(xyz[:, 2], 2.0)
    # pixel (row 2, col 3) is the principal point: x = y = 0
    k = np.argmin(np.abs(xyz[:, 0]) + np.abs(xyz[:, 1]))
    assert np.allclose(xyz[k], [0.0, 0.0, 2.0])
    p = save_ply(tmp_path / "c.ply", xyz, col, kind="metric")
    data = p.read_bytes()
    head, _, body = data.partition(b"end_header\n")
    assert b"element vertex 23" in head and len(body) == 23 * 15
    lines = head.decode("ascii").splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    comments = [ln[len("comment "):] for ln in lines if ln.startswith("comment ")]
    assert comments[:2] == ["uwdepth point cloud, metric depth", "units: metres (metric depth)"]
    assert "axes: camera frame, x right, y down, z forward (depth along the optical axis, not range)" in comments
    assert any("(u, v) = (j, i)" in c for c in comments)
    # a standard reader (comments skipped) gets the points back
    vertices = _read_ply(p)
    np.testing.assert_array_equal(np.stack([vertices["x"], vertices["y"], vertices["z"]], 1), xyz)
    np.testing.assert_array_equal(np.stack([vertices["red"], vertices["green"], vertices["blue"]], 1), col)
    rel = _read_ply_header(save_ply(tmp_path / "r.ply", xyz, col, kind="relative"))
    assert "comment uwdepth point cloud, relative depth" in rel
    assert "comment units: relative depth units, those of the npy (not metres; larger z = farther)" in rel
    with pytest.raises(ValueError, match="kind"):
        save_ply(tmp_path / "bad.ply", xyz, col, kind="disparity")
    assert not (tmp_path / "bad.ply").exists()


def _read_ply_header(path) -> list[str]:
    return path.read_bytes().partition(b"end_header\n")[0].decode("ascii").splitlines()


def _read_ply(path) -> np.ndarray:
    """A minimal reader of the PLY standard (binary little-endian, one vertex element of scalar
    properties): ``comment`` and ``obj_info`` lines are skipped, as every reader does."""
    types = {"float": "<f4", "float32": "<f4", "double": "<f8", "uchar": "u1", "uint8": "u1", "int": "<i4"}
    head, _, body = path.read_bytes().partition(b"end_header\n")
    lines = head.decode("ascii").splitlines()
    assert lines[0] == "ply" and lines[1] == "format binary_little_endian 1.0"
    n, fields = None, []
    for ln in lines[2:]:
        word, *rest = ln.split()
        if word in ("comment", "obj_info"):
            continue
        if word == "element":
            assert rest[0] == "vertex" and n is None, ln
            n = int(rest[1])
        elif word == "property":
            fields.append((rest[1], types[rest[0]]))
        else:
            raise AssertionError(f"not a PLY header line: {ln!r}")
    return np.frombuffer(body, dtype=np.dtype(fields), count=n)


def test_parse_intrinsics():
    assert parse_intrinsics("500,500,320,240") == (500.0, 500.0, 320.0, 240.0)
    for bad in ("1,2,3", "a,b,c,d", "0,1,2,3"):
        with pytest.raises(InputError):
            parse_intrinsics(bad)


class _Payload:
    """A pickle that would create a file if it were ever unpickled."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_predictor_never_unpickles_code(tmp_path):
    import torch

    from uwdepth.refine.infer import Predictor
    from uwdepth.refine.runs import read_checkpoint

    marker = tmp_path / "ran"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "uwdepth-refine", "version": 1, "kind": "ssl-depthnet", "x": _Payload(marker)}, evil)
    with pytest.raises(InputError, match="not a readable checkpoint"):
        Predictor(evil)
    with pytest.raises(InputError, match="not a readable checkpoint"):
        read_checkpoint(evil)
    assert not marker.exists()


def test_checkpoint_header_and_legacy_files(tmp_path):
    import torch

    from uwdepth.refine.model import WEIGHTS_DIR
    from uwdepth.refine.runs import checkpoint_kind, header, read_checkpoint

    assert header("ssl-depthnet") == {"format": "uwdepth-refine", "version": 1, "kind": "ssl-depthnet"}
    # the shipped weights predate the kind field: still a refine-depthnet checkpoint
    assert read_checkpoint(WEIGHTS_DIR / "rgb.pt")["kind"] == "refine-depthnet"
    assert checkpoint_kind({"kind": "ssl-depthnet", "version": 1}) == "ssl-depthnet"  # early SSL runs
    assert checkpoint_kind({"kind": "other"}) is None
    with pytest.raises(InputError, match="expected ssl-depthnet"):
        read_checkpoint(WEIGHTS_DIR / "rgb.pt", kinds=("ssl-depthnet",))
    torch.save({**header("refine-depthnet"), "version": 7}, tmp_path / "v7.pt")
    with pytest.raises(InputError, match="version 7"):
        read_checkpoint(tmp_path / "v7.pt")
