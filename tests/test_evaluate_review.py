"""Review of the scoring (uwprior.metrics, uwprior.evaluation, ``uwdepth evaluate``): a constant map
read through interpolation, the geometry of sequence folders, stated depth units, --min-depth."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwdepth.cli.main import main
from uwprior.errors import InputError
from uwprior.evaluation import evaluate, prior_methods
from uwprior.metrics import align_sparse, lstsq_fit

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"
UNDERWATER = SAMPLES / "underwater"
SEQUENCE = SAMPLES / "synthetic" / "sequence"


def _one_line_error(capsys, rc) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def _copy(src: Path, dst: Path, **meta) -> Path:
    shutil.copytree(src, dst)
    doc = json.loads((dst / "dataset.json").read_text())
    doc.update(meta)
    (dst / "dataset.json").write_text(json.dumps(doc))
    return dst


# ------------------------------------------------------------------ a constant map, interpolated
def test_a_constant_map_read_bilinearly_has_no_slope():
    rng = np.random.default_rng(3)
    const = np.ones((30, 40), np.float32)
    pts = np.stack([rng.uniform(0, 29, 200), rng.uniform(0, 39, 200), rng.uniform(1, 5, 200)], 1)
    s, t, _ = align_sparse(const, pts)
    assert s == 0.0 and 1 < t < 5   # was a scale of +-1e15, of either sign
    assert lstsq_fit(np.full(5, 0.1) + np.array([0, 1e-17, 0, 1e-17, 0]), np.arange(5.0)) == (0.0, 2.0)
    assert lstsq_fit(np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 6.0])) == pytest.approx((2.0, 0.0))
    assert lstsq_fit(np.array([1e-9, 2e-9]), np.array([1.0, 2.0]))[0] == pytest.approx(1e9)


def test_the_constant_baseline_is_never_inverted_by_sparse_alignment():
    rep = evaluate(UNDERWATER, prior_methods(["constant"]), align="sparse")
    r = rep.methods["constant"]
    assert r["n_inverted"] == 0 and rep.inverted_text() == []
    assert all(row["scale"] == 0.0 for row in r["images"])


# ---------------------------------------------------------------------------- sequence geometry
def test_sequence_intrinsics_stated_for_another_size_are_rescaled(tmp_path):
    intr = json.loads((SEQUENCE / "dataset.json").read_text())["intrinsics"]
    # the same camera stated for frames twice the size (a folder downscaled after the fact)
    big = {"fx": 2 * intr["fx"], "fy": 2 * intr["fy"], "cx": 2 * intr["cx"] + 0.5, "cy": 2 * intr["cy"] + 0.5,
           "width": 2 * intr["width"], "height": 2 * intr["height"]}
    seq = _copy(SEQUENCE, tmp_path / "seq", intrinsics=big)
    methods = prior_methods(["row"])
    ref = evaluate(SEQUENCE, methods).temporal
    got = evaluate(seq, methods).temporal
    assert got["methods"]["row"]["flicker"] == pytest.approx(ref["methods"]["row"]["flicker"], rel=1e-6)
    assert got["ground_truth"] == pytest.approx(ref["ground_truth"], rel=1e-6)


def _bad_poses(root: Path, line: str) -> None:
    rows = (root / "poses.txt").read_text().splitlines()
    rows[1] = line
    (root / "poses.txt").write_text("\n".join(rows) + "\n")


@pytest.mark.parametrize("case, needle", [
    ("garbage", "cannot read the poses"),
    ("nan", "pose 2 of 5"),
    ("zero_quaternion", "pose 2 of 5"),
    ("missing_cx", "intrinsics must hold fx, fy, cx, cy"),
    ("text_fx", "intrinsics must hold fx, fy, cx, cy"),
    ("zero_fx", "intrinsics must hold fx, fy, cx, cy"),
])
def test_sequence_poses_and_intrinsics_that_cannot_be_used_are_one_line(tmp_path, capsys, case, needle):
    intr = json.loads((SEQUENCE / "dataset.json").read_text())["intrinsics"]
    change = {"missing_cx": {k: v for k, v in intr.items() if k != "cx"}, "text_fx": {**intr, "fx": "a"},
              "zero_fx": {**intr, "fx": 0.0}}
    seq = _copy(SEQUENCE, tmp_path / "seq", **({"intrinsics": change[case]} if case in change else {}))
    if case == "garbage":
        (seq / "poses.txt").write_text("a b c\n")
    elif case == "nan":
        _bad_poses(seq, " ".join(["nan"] * 7))
    elif case == "zero_quaternion":
        _bad_poses(seq, "0 0 0 0 0 0 0")
    out = tmp_path / "out"
    rc = main(["evaluate", "--data", str(seq), "--methods", "row", "--out", str(out)])
    assert needle in _one_line_error(capsys, rc)
    assert not out.exists()
    with pytest.raises(InputError, match=needle.split(" (")[0]):
        evaluate(seq, prior_methods(["row"]))


# ---------------------------------------------------------------------------- stated depth units
@pytest.mark.parametrize("meta, needle", [
    ({"depth_units": "mm"}, "no depth_scale"),
    ({"depth_units": "cm"}, "no depth_scale"),
    ({"depth_units": "furlongs"}, "no depth_scale"),
    ({"depth_units": "mm", "depth_scale": 1}, "disagree"),
    ({"depth_kind": "disparity"}, "z-depth"),
    ({"depth_kind": "range"}, "z-depth"),
])
def test_ground_truth_stated_in_other_units_or_kinds_is_refused(tmp_path, capsys, meta, needle):
    data = _copy(UNDERWATER, tmp_path / "uw", **meta)
    out = tmp_path / "out"
    rc = main(["evaluate", "--data", str(data), "--methods", "row", "--out", str(out)])
    assert needle in _one_line_error(capsys, rc)
    assert not out.exists()
    with pytest.raises(InputError, match=needle):
        evaluate(data, prior_methods(["row"]))


@pytest.mark.parametrize("meta", [{"depth_units": "m"}, {"depth_units": "metres", "depth_kind": "z"},
                                  {"depth_units": "mm", "depth_scale": 1000},
                                  {"depth_units": "1/5000 m", "depth_scale": 5000}])
def test_ground_truth_in_metres_or_with_its_scale_is_scored(tmp_path, meta):
    data = _copy(UNDERWATER, tmp_path / "uw", **meta)
    assert evaluate(data, prior_methods(["constant"]), max_images=1).n_images == 1


# --------------------------------------------------------------------------------- --min-depth
def test_an_infinite_min_depth_is_refused(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["evaluate", "--data", str(UNDERWATER), "--methods", "row", "--min-depth", "inf", "--out", str(out)])
    assert "--min-depth" in _one_line_error(capsys, rc)
    assert not out.exists()
    with pytest.raises(InputError, match="min_depth"):
        evaluate(UNDERWATER, prior_methods(["row"]), min_depth=np.inf)


# ------------------------------------------------------------------- flicker under lstsq-disp
class _Oracle:
    """A method of one's own that knows each frame's ground truth: ``depth`` (3 z + 1) or
    ``disparity`` (2 / z + 0.1, larger = nearer)."""

    def __init__(self, root: Path, disparity: bool):
        from uwprior.io import open_dataset

        ds = open_dataset(root)
        self.disparity = disparity
        self.table = {ds.load(s).rgb.tobytes(): ds.load(s).depth for s in ds.stems}

    def __call__(self, rgb):
        from uwprior.result import DepthResult

        g = self.table[rgb.tobytes()].astype(np.float64)
        d = np.where(g > 0, 2.0 / np.maximum(g, 1e-6) + 0.1, 0.0) if self.disparity else 3.0 * g + 1.0
        return DepthResult(d.astype(np.float32), "relative", {})


def test_a_perfect_disparity_scores_the_flicker_of_a_perfect_depth_under_lstsq_disp():
    depth = evaluate(SEQUENCE, {"m": _Oracle(SEQUENCE, False)}, align="lstsq", max_depth=20)
    disp = evaluate(SEQUENCE, {"m": _Oracle(SEQUENCE, True)}, align="lstsq-disp", max_depth=20)
    assert disp.methods["m"]["mean"]["abs_rel"] < 1e-5 and depth.methods["m"]["mean"]["abs_rel"] < 1e-5
    floor = depth.temporal["ground_truth"]
    # the one sequence fit is in inverse depth, as the per-image one (was a fit in depth: 0.029, 35x the floor)
    assert disp.temporal["methods"]["m"]["flicker"] == pytest.approx(depth.temporal["methods"]["m"]["flicker"],
                                                                    abs=1e-5)
    assert disp.temporal["methods"]["m"]["flicker"] < 1.5 * floor
    assert disp.temporal["methods"]["m"]["scale"] == pytest.approx(0.5, rel=1e-4)  # 1/z = 0.5 d - 0.05
    assert "inverse depth" in disp.temporal["note"] and "inverse depth" not in depth.temporal["note"]


def _strict(text):
    def refuse(token):
        raise ValueError(f"non-standard JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def test_results_json_is_standard_json_with_an_uncapped_max_depth(tmp_path, capsys):
    """``--max-depth inf`` (no cap) was written as ``Infinity``, which strict JSON readers refuse:
    non-finite numbers are null."""
    out = tmp_path / "out"
    assert main(["evaluate", "--data", str(SAMPLES / "underwater"), "--methods", "row",
                 "--max-depth", "inf", "--out", str(out)]) == 0
    capsys.readouterr()
    doc = _strict((out / "underwater" / "results.json").read_text())
    assert doc["settings"]["max_depth"] is None


def test_report_json_writes_nan_as_null():
    from uwprior.io import json_text

    doc = _strict(json_text({"a": float("nan"), "b": [np.float32(np.inf), 1.5], "c": {"d": np.float64(2.0)}}))
    assert doc == {"a": None, "b": [None, 1.5], "c": {"d": 2.0}}
