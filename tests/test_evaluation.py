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
