"""uwprior.evaluation: the scoring library behind ``uwdepth evaluate`` and training validation."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.evaluation import Report, evaluate, prior_methods
from uwprior.io import open_dataset
from uwprior.result import DepthResult, PriorResult, as_depth_result

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "underwater"


class Truth:
    """The ground truth itself (metric), or its negation (relative: an inverted method)."""

    def __init__(self, root, kind):
        self.ds, self.kind = open_dataset(root), kind
        self.by_image = {self.ds.load(s).rgb.tobytes(): s for s in self.ds.stems}

    def __call__(self, rgb):
        d = self.ds.load(self.by_image[rgb.tobytes()]).depth
        d = np.where(d > 0, d, 1.0).astype(np.float32)
        return DepthResult(d if self.kind == "metric" else -d, self.kind)


def test_scores_known_predictions_and_writes_every_format(tmp_path):
    methods = {"truth": Truth(SAMPLES, "metric"), "inverted": Truth(SAMPLES, "relative"),
               **prior_methods(["row"])}
    rep = evaluate(SAMPLES, methods, align="lstsq", figure_rows=2)
    assert isinstance(rep, Report) and rep.n_images == 3 and list(rep.methods) == ["truth", "inverted", "row"]
    assert rep.mean("truth")["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert rep.methods["truth"]["kind"] == "metric" and rep.methods["truth"]["align"] == "none"
    assert rep.mean("inverted")["spearman"] < -0.99  # scored before alignment
    assert rep.methods["row"]["source"] == "baseline" and rep.methods["truth"]["source"] == "custom"
    rows = list(csv.DictReader(io.StringIO(rep.to_csv())))
    assert len(rows) == 3 * 4
    doc = json.loads(rep.to_json())
    assert doc["methods"]["row"]["mean"] == rep.mean("row")
    assert "| truth | metric | none |" in rep.to_markdown() and rep.mean_table().startswith("| method |")
    paths = rep.write(tmp_path / "r")
    assert [p.name for p in paths] == ["results.md", "results.csv", "results.json", "figure.png", "summary.png"]
    with pytest.raises(InputError, match="overwrite"):
        rep.write(tmp_path / "r")


def test_max_images_skip_and_errors(tmp_path):
    import shutil

    import tifffile

    data = tmp_path / "d"
    shutil.copytree(SAMPLES, data)
    tifffile.imwrite(data / "depth" / "0000.tif", np.zeros((304, 484), np.float32))
    row = prior_methods(["row"])
    with pytest.raises(InputError, match="no valid depth"):
        evaluate(data, row)
    rep = evaluate(data, row, on_invalid="skip")
    assert [r["image"] for r in rep.methods["row"]["images"]] == ["0002", "0005"]
    assert evaluate(data, row, max_images=2, on_invalid="skip").n_images == 1
    # ground truth that is all beyond max_depth has no pixel to score either: skipped, or one clear error
    tifffile.imwrite(data / "depth" / "0000.tif", np.full((304, 484), 50.0, np.float32))
    rep = evaluate(data, row, max_depth=20.0, on_invalid="skip")
    assert [r["image"] for r in rep.methods["row"]["images"]] == ["0002", "0005"]
    with pytest.raises(InputError, match="every valid depth pixel lies beyond max_depth 20 m"):
        evaluate(data, row, max_depth=20.0)
    # one depth everywhere, or a handful of pixels, would score any aligned prediction as perfect
    flat = np.full((304, 484), 3.0, np.float32)
    few = np.zeros((304, 484), np.float32)
    few[100, 100:105] = [1, 2, 3, 4, 5]
    for gt, needle in ((flat, "one depth everywhere"), (few, "only 5 valid depth pixel")):
        tifffile.imwrite(data / "depth" / "0000.tif", gt)
        with pytest.raises(InputError, match=needle):
            evaluate(data, row)
        assert [r["image"] for r in evaluate(data, row, on_invalid="skip").methods["row"]["images"]] == ["0002", "0005"]
    with pytest.raises(InputError, match="no method"):
        evaluate(data, {})
    with pytest.raises(InputError, match="unknown prior"):
        prior_methods(["bogus"])
    with pytest.warns(DeprecationWarning):
        assert prior_methods(["ulad"], refine="fast")["ulad"].options == {"smooth": "fast"}


def test_result_types():
    d = np.ones((2, 3), np.float32)
    assert as_depth_result(PriorResult("ulad", d)).kind == "relative"
    with pytest.raises(ValueError, match="kind"):
        DepthResult(d, "disparity")
    with pytest.raises(TypeError, match="DepthResult"):
        as_depth_result((d, "relative"))


def test_training_validation_is_the_evaluation_library():
    from uwdepth.refine.config import config_for
    from uwdepth.refine.model import create_model
    from uwdepth.refine.train import VAL_METRICS, validate

    model, _ = create_model(config_for("rgb", input_size=(64, 96)))
    model.eval()
    got = validate(model, str(SAMPLES), max_images=2)
    want = evaluate(SAMPLES, {"m": model.infer}, align="lstsq", max_images=2).mean("m")
    assert got == {k: want[k] for k in VAL_METRICS} | {"n": 2}


def test_skipped_images_are_listed_with_why_and_left_out_of_the_means(tmp_path):
    import shutil

    import tifffile

    data = tmp_path / "d"
    shutil.copytree(SAMPLES, data)
    tifffile.imwrite(data / "depth" / "0000.tif", np.zeros((304, 484), np.float32))
    tifffile.imwrite(data / "depth" / "0002.tif", np.full((304, 484), 50.0, np.float32))
    row = prior_methods(["row"])
    rep = evaluate(data, row, max_depth=20.0, on_invalid="skip")
    assert rep.skipped == [{"image": "0000", "reason": "no valid depth pixel up to max_depth 20 m, all 0, NaN or inf"},
                           {"image": "0002", "reason": "every valid depth pixel lies beyond max_depth 20 m"}]
    # the means and the counts are over the one image scored
    alone = evaluate(SAMPLES, row, max_depth=20.0)
    assert rep.n_images == 1 and rep.methods["row"]["n_images"] == 1
    assert rep.mean("row") == {k: alone.methods["row"]["images"][2][k] for k in rep.mean("row")}
    doc = json.loads(rep.to_json())
    assert doc["skipped"] == rep.skipped and doc["n_images"] == 1 and doc["settings"]["on_invalid"] == "skip"
    md = rep.to_markdown()
    assert ("(1 image scored, 2 skipped)" in md and "- 2 images skipped: 0000 (no valid depth pixel up to max_depth "
            "20 m, all 0, NaN or inf), 0002 (every valid depth pixel lies beyond max_depth 20 m); not scored, so "
            "every mean is over the 1 image scored" in md)
    assert [r["image"] for r in csv.DictReader(io.StringIO(rep.to_csv()))] == ["mean", "0005"]  # format unchanged
    # nothing skipped: an empty list, and the count of scored images stated
    assert json.loads(alone.to_json())["skipped"] == [] and "(3 images scored)" in alone.to_markdown()
    assert "skipped" not in alone.to_markdown()
    # the sparse robustness protocol skips (and names) the same images
    from uwprior.evaluation import CompletionMethod, sparse_robustness

    rob = sparse_robustness(data, {"interp": CompletionMethod("interp")}, counts=(10,), draws=1, max_depth=20.0,
                            on_invalid="skip")
    assert rob["skipped"] == rep.skipped and rob["n_images"] == 1
    assert "1 image scored; 2 images skipped: 0000 (" in rob["markdown"]
    # the error names the way to skip; every image skipped is one line naming them
    with pytest.raises(InputError, match="--skip-invalid"):
        evaluate(data, row, max_depth=20.0)
    tifffile.imwrite(data / "depth" / "0005.tif", np.full((304, 484), 3.0, np.float32))
    with pytest.raises(InputError, match=r"no image with valid depth to score; skipped 0000 \(.*\), 0002 \(.*\), "
                                         r"0005 \(the valid ground truth is one depth everywhere, 3 m"):
        evaluate(data, row, max_depth=20.0, on_invalid="skip")


def test_per_image_tables_carry_units_and_direction():
    methods = {"truth": Truth(SAMPLES, "metric"), **prior_methods(["row"])}
    md = evaluate(SAMPLES, methods, align="lstsq").to_markdown()
    heads = ("abs_rel ↓ | sq_rel (m) ↓ | rmse (m) ↓ | rmse_log ↓ | log10 ↓ | silog ↓ | a1 ↑ | a2 ↑ | "
             "a3 ↑ | pearson ↑ | si_mse ↓ | spearman ↑ |")
    assert md.count("| method | kind | align | " + heads) == 1
    assert md.count("| image | n_valid | scale | shift | " + heads) == 2  # the same headers as the summary
    # --align none leaves a relative prediction in its own units: its errors are not metres
    md = evaluate(SAMPLES, methods, align="none").to_markdown()
    truth, row = md.split("### truth")[1].split("### row")
    assert "| rmse (m) ↓ |" in truth and "| rmse (pred. units) ↓ |" in row and "| sq_rel (pred. units) ↓ |" in row
    assert "| rmse (m / pred. units) ↓ |" in md.split("## Per image")[0]
    assert "prediction's own units for row" in md


def test_results_json_states_the_unit_of_every_number():
    from uwprior.metrics import METRIC_NAMES

    methods = {"truth": Truth(SAMPLES, "metric"), **prior_methods(["row"])}
    rep = evaluate(SAMPLES, methods, align="lstsq")
    units = json.loads(rep.to_json())["settings"]["units"]
    assert set(METRIC_NAMES) | {"n_valid", "scale", "shift", "depth"} <= set(units)
    assert units["rmse"].startswith("m:") and units["sq_rel"].startswith("m:")
    assert units["abs_rel"].startswith("fraction") and all(units[a].startswith("fraction") for a in ("a1", "a2", "a3"))
    assert all(units[k].startswith("unitless") for k in ("rmse_log", "log10", "silog", "si_mse", "pearson", "spearman"))
    # scale and shift: what the fit maps; a metric method is not fitted under the default --align-metric none
    assert units["scale"].startswith("1 (not fitted) for truth; m per prediction unit for row")
    assert units["shift"] == "0 (not fitted) for truth; m for row"
    # --align none: a relative method's errors are in its own units (as the md headers say)
    files = units["files"]
    units = evaluate(SAMPLES, methods, align="none").units()
    assert units["rmse"].startswith("m for truth; prediction units for row")
    assert units["scale"] == "1 (not fitted)" and units["shift"] == "0 (not fitted)"
    assert evaluate(SAMPLES, methods, align="lstsq-disp").units()["shift"] == "0 (not fitted) for truth; 1/m for row"
    # the csv keeps its header (readers key on the names); md and json say where its units are
    assert next(csv.reader(io.StringIO(rep.to_csv())))[7:10] == ["abs_rel", "sq_rel", "rmse"]
    md = rep.to_markdown()
    assert "`settings.units` in results.json" in md and "results.csv" in files
    assert "per-image scale: 1 (not fitted) for truth; m per prediction unit for row" in md


def test_an_alignment_with_a_negative_scale_is_flagged_not_changed():
    from uwprior.metrics import evaluate_depth

    # gdcp's lstsq fit on 0000 and 0002 of the samples comes out with a negative scale (-1.478, -0.738)
    rep = evaluate(SAMPLES, prior_methods(["gdcp", "row"]), align="lstsq")
    gdcp = rep.methods["gdcp"]
    assert [r["inverted"] for r in gdcp["images"]] == [r["scale"] < 0 for r in gdcp["images"]] == [True, True, False]
    assert gdcp["n_inverted"] == 2 and rep.methods["row"]["n_inverted"] == 0
    assert not any(r["inverted"] for r in rep.methods["row"]["images"])
    # the metrics are those of the (inverted) lstsq fit, unchanged
    import uwprior

    s = open_dataset(SAMPLES).load("0000")
    want = evaluate_depth(uwprior.estimate(s.rgb, "gdcp").depth, s.depth, align="lstsq")
    assert gdcp["images"][0]["abs_rel"] == want["abs_rel"] and gdcp["images"][0]["scale"] == want["scale"] < 0
    doc = json.loads(rep.to_json())
    assert doc["methods"]["gdcp"]["images"][0]["inverted"] is True
    assert "negative scale" in doc["settings"]["inverted_meaning"]
    assert rep.inverted_text() == ["gdcp: aligned with a negative scale on 2 of 3 images (0000, 0002; its depth order "
                                   "inverted, so those images' error metrics score the reversed prediction)"]
    md = rep.to_markdown()
    g, row = md.split("### gdcp")[1].split("### row")
    assert "| 0000 | 123093 | -1.478 † |" in g and "| 0005 | 94362 | 2.857 |" in g
    assert "\n† negative scale: " in g and "†" not in row
    assert f"- † {rep.inverted_text()[0]}" in md.split("## Per image")[0]
    assert "†" not in rep.mean_table()  # the console prints the count lines below the table itself
    # an inverted relative method (the ground truth negated) is flagged on every image
    inv = evaluate(SAMPLES, {"inverted": Truth(SAMPLES, "relative")}, align="lstsq").methods["inverted"]
    assert inv["n_inverted"] == 3
