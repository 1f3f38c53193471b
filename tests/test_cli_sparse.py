"""``uwdepth predict --sparse`` completion methods and ``uwdepth evaluate``'s sparse protocol."""

import json

import numpy as np
import pytest

from uwdepth.cli.main import main
from uwdepth.refine.infer import DEFAULT_SPARSE_METHOD
from uwprior.io import read_sparse

from conftest import SAMPLES

IMAGE = SAMPLES / "underwater" / "rgb" / "0000.png"
SPARSE = SAMPLES / "underwater" / "sparse" / "0000.csv"


@pytest.mark.parametrize("method", [None, "local", "affine", "interp"])
def test_predict_sparse_methods_write_metric_depth(tmp_path, method):
    out = tmp_path / "o"
    argv = ["predict", str(IMAGE), "--sparse", str(SPARSE), "--out", str(out), "--no-progress"]
    assert main(argv + (["--sparse-method", method] if method else [])) == 0
    meta = json.loads((out / "0000_depth.json").read_text())
    assert meta["kind"] == "metric" and meta["unit"] == "m"
    assert meta["completion"] == (method or DEFAULT_SPARSE_METHOD)
    d = np.load(out / "0000_depth.npy")
    pts = np.unique(read_sparse(SPARSE), axis=0)
    at = d[np.rint(pts[:, 0]).astype(int), np.rint(pts[:, 1]).astype(int)]
    err = np.median(np.abs(at - pts[:, 2]) / pts[:, 2])
    # the completion methods follow the points; one global affine fit of the network's relative
    # depth cannot (median error 0.41 with the fused model with coordinate inputs, below 0.35
    # with the ones before)
    assert err < (0.45 if method == "affine" else 0.05)
    assert (out / "0000_depth_mm.png").is_file()


@pytest.mark.parametrize("text, msg", [
    ("1,2,3\n4,5,6\n7,8,9\n", "header row,col,depth_m"),
    ("row,col\n1,2\n3,4\n", "header"),
    ("row,col,depth_m\n10,10,1\n20,20,nan\n30,30,2\n", "NaN, inf or depth <= 0"),
    ("row,col,depth_m\n10,10,1\n20,20,-2\n30,30,2\n", "NaN, inf or depth <= 0"),
    ("row,col,depth_m\n10,10,1\n20,20,2\n", "needs >= 3"),
    ("row,col,depth_m\n5000,10,1\n6000,20,2\n7000,30,2\n", "outside the"),
    ("row,col,depth_m\n10,10,1\n10,10,3\n30,30,2\n40,40,2\n", "different depths"),
])
def test_predict_bad_sparse_csv_one_line_exit_2_nothing_written(tmp_path, capsys, text, msg):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    out = tmp_path / "o"
    assert main(["predict", str(IMAGE), "--sparse", str(csv), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


def test_predict_sparse_points_partly_outside_warn(tmp_path, capsys):
    pts = read_sparse(SPARSE)
    csv = tmp_path / "p.csv"
    rows = ["row,col,depth_m"] + [f"{r},{c},{d}" for r, c, d in pts] + ["99999,1,2.0"]
    csv.write_text("\n".join(rows) + "\n")
    assert main(["predict", str(IMAGE), "--sparse", str(csv), "--out", str(tmp_path / "o"), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "1 of" in err and "outside" in err


def test_predict_sparse_method_options_are_checked(tmp_path, capsys):
    out = str(tmp_path / "o")
    assert main(["predict", str(IMAGE), "--sparse", str(SPARSE), "--sparse-method", "magic", "--out", out]) == 2
    assert "--sparse-method" in capsys.readouterr().err
    assert main(["predict", str(IMAGE), "--sparse-method", "spline", "--out", out]) == 2
    assert "needs --sparse" in capsys.readouterr().err


def test_evaluate_sparse_protocol_and_robustness(tmp_path):
    out = tmp_path / "e"
    assert main(["evaluate", "--data", str(SAMPLES / "underwater"), "--methods", "sparse-spline,sparse-interp",
                 "--max-depth", "10", "--out", str(out), "--sparse-robustness", "--sparse-draws", "1"]) == 0
    res = json.loads((out / "underwater" / "results.json").read_text())
    for m in ("sparse-spline", "sparse-interp"):
        entry = res["methods"][m]
        assert entry["kind"] == "metric" and entry["align"] == "none"
        assert entry["mean"]["abs_rel"] < 0.15
    rob = json.loads((out / "underwater" / "robustness.json").read_text())
    assert {r["points"] for r in rob} == {300, 100, 30, 10, "all"}
    assert (out / "underwater" / "robustness.md").is_file()


def test_evaluate_sparse_methods_need_sparse_csvs_before_any_work(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["evaluate", "--data", str(SAMPLES / "inair"), "--methods", "sparse-spline",
                 "--out", str(out)]) == 2
    assert "needs sparse/<stem>.csv" in capsys.readouterr().err and not out.exists()
