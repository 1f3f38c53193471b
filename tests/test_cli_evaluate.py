"""``uwdepth evaluate`` end to end on the bundled samples, in-process, with fast methods."""

from __future__ import annotations

import csv
import json
import shutil
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from uwdepth.cli.main import main

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "underwater"
OUTPUTS = ("results.md", "results.csv", "results.json", "figure.png", "summary.png")


def _one_line_error(capsys, rc):
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_end_to_end_writes_tables_and_figure(tmp_path, capsys):
    out = tmp_path / "ev"
    rc = main(["evaluate", "--data", str(SAMPLES), "--methods", "row,constant", "--out", str(out)])
    assert rc == 0
    folder = out / "underwater"
    for name in OUTPUTS:
        assert (folder / name).stat().st_size > 0
    assert (folder / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    doc = json.loads((folder / "results.json").read_text())
    assert list(doc["methods"]) == ["row", "constant"] and doc["n_images"] == 3
    row = doc["methods"]["row"]
    assert [r["image"] for r in row["images"]] == ["0000", "0002", "0005"]
    # the summary is the mean over images of the per-image values
    assert row["mean"]["abs_rel"] == pytest.approx(np.mean([r["abs_rel"] for r in row["images"]]))
    assert doc["methods"]["constant"]["mean"]["spearman"] == 0.0
    assert row["mean"]["spearman"] > 0.3  # the seabed recedes upward in these frames
    with open(folder / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 4 and {r["image"] for r in rows} == {"mean", "0000", "0002", "0005"}
    assert {r["source"] for r in rows if r["method"] in ("row", "constant")} == {"baseline"}
    md = (folder / "results.md").read_text()
    assert "mean over images" in md and "| row (baseline) |" in md

    # refuses to overwrite, before computing, leaving the files alone
    before = (folder / "results.json").stat().st_mtime_ns
    capsys.readouterr()
    rc = main(["evaluate", "--data", str(SAMPLES), "--methods", "row", "--out", str(out)])
    assert "--overwrite" in _one_line_error(capsys, rc)
    assert (folder / "results.json").stat().st_mtime_ns == before
    assert main(["evaluate", "--data", str(SAMPLES), "--methods", "row", "--out", str(out), "--overwrite"]) == 0
    assert list(json.loads((folder / "results.json").read_text())["methods"]) == ["row"]


def test_sparse_alignment_and_workers_agree(tmp_path):
    args = ["evaluate", "--data", str(SAMPLES), "--methods", "row", "--align", "sparse"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b"), "--workers", "2"]) == 0
    a = json.loads((tmp_path / "a" / "underwater" / "results.json").read_text())["methods"]["row"]
    b = json.loads((tmp_path / "b" / "underwater" / "results.json").read_text())["methods"]["row"]
    assert a["align"] == "sparse" and a["images"] == b["images"]
    assert 0 < a["mean"]["abs_rel"] < 1


def test_missing_folder(tmp_path, capsys):
    rc = main(["evaluate", "--data", str(tmp_path / "nope"), "--methods", "row", "--out", str(tmp_path / "o")])
    assert "no such dataset folder" in _one_line_error(capsys, rc)


def test_empty_folder(tmp_path, capsys):
    (tmp_path / "empty" / "rgb").mkdir(parents=True)
    rc = main(["evaluate", "--data", str(tmp_path / "empty"), "--methods", "row", "--out", str(tmp_path / "o")])
    assert "no images" in _one_line_error(capsys, rc)


def _copy_samples(tmp_path) -> Path:
    data = tmp_path / "data"
    shutil.copytree(SAMPLES, data)
    return data


def test_missing_depth(tmp_path, capsys):
    data = _copy_samples(tmp_path)
    (data / "depth" / "0002.tif").unlink()
    rc = main(["evaluate", "--data", str(data), "--methods", "row", "--out", str(tmp_path / "o")])
    assert "no depth" in _one_line_error(capsys, rc)


def test_nan_depth(tmp_path, capsys):
    import tifffile

    data = _copy_samples(tmp_path)
    tifffile.imwrite(data / "depth" / "0002.tif", np.full((304, 484), np.nan, np.float32))
    rc = main(["evaluate", "--data", str(data), "--methods", "row", "--out", str(tmp_path / "o")])
    err = _one_line_error(capsys, rc)
    assert "0002" in err and "no valid depth" in err
    assert not any((tmp_path / "o").rglob("results.*"))  # no half-written output


def test_corrupt_image(tmp_path, capsys):
    data = _copy_samples(tmp_path)
    (data / "rgb" / "0005.png").write_bytes(b"not a png at all")
    rc = main(["evaluate", "--data", str(data), "--methods", "row", "--out", str(tmp_path / "o")])
    assert "0005" in _one_line_error(capsys, rc)


def test_unknown_method_lists_known_names(tmp_path, capsys):
    rc = main(["evaluate", "--data", str(SAMPLES), "--methods", "row,bogus", "--out", str(tmp_path / "o")])
    err = _one_line_error(capsys, rc)
    assert "bogus" in err and "ulad" in err and "constant" in err and "fused" in err


def test_network_hook(tmp_path, monkeypatch):
    """A network method from the refine hook, returning half-resolution relative depth."""
    from uwprior.result import DepthResult

    def half_row(rgb):
        h, w = rgb.shape[0] // 2, rgb.shape[1] // 2
        return DepthResult(np.repeat(np.arange(h - 1, -1, -1, dtype=np.float32)[:, None], w, 1), "relative")

    hook = types.ModuleType("uwdepth.refine.methods")
    hook.evaluation_methods = lambda **options: {"halfrow": half_row}
    monkeypatch.setitem(sys.modules, "uwdepth.refine.methods", hook)
    out = tmp_path / "o"
    assert main(["evaluate", "--data", str(SAMPLES), "--methods", "halfrow,row", "--out", str(out)]) == 0
    doc = json.loads((out / "underwater" / "results.json").read_text())["methods"]
    assert doc["halfrow"]["source"] == "network" and doc["halfrow"]["kind"] == "relative"
    assert doc["halfrow"]["mean"]["abs_rel"] == pytest.approx(doc["row"]["mean"]["abs_rel"], abs=0.01)


def test_fusion_options(tmp_path, capsys):
    from uwdepth.cli.evaluate import resolve_methods

    methods, sources = resolve_methods("hard-fusion,soft-fusion,rgb", fuse_prior="udcp", fuse_cue="ratio")
    assert methods["hard-fusion"].prior == "udcp" and methods["soft-fusion"].cue == "ratio"
    assert sources == {"hard-fusion": "fusion", "soft-fusion": "fusion", "rgb": "network"}
    rc = main(["evaluate", "--data", str(SAMPLES), "--methods", "hard-fusion", "--fuse-prior", "bogus",
               "--out", str(tmp_path / "o")])
    err = _one_line_error(capsys, rc)
    assert "bogus" in err and "ulap" in err and not (tmp_path / "o").exists()


def test_prior_options_reach_only_priors_that_take_them():
    import uwprior
    from uwprior.evaluation import prior_methods

    rgb = uwprior.read_rgb(SAMPLES / "rgb" / "0000.png")[:64, :96]
    methods = prior_methods(["ulad", "row"], patch=7, smooth="none")
    depth = methods["ulad"](rgb).depth
    np.testing.assert_array_equal(depth, uwprior.estimate(rgb, "ulad", patch=7, smooth="none").depth)
    assert not np.array_equal(depth, uwprior.estimate(rgb, "ulad").depth)
    assert methods["row"](rgb).depth.shape == (64, 96)


def test_all_means_available_priors_and_baselines():
    import uwprior
    from uwdepth.cli.evaluate import resolve_methods

    methods, sources = resolve_methods("all")
    names = list(methods)
    assert names[-2:] == ["row", "constant"] and "ulad" in names
    assert sorted(names[:-2]) == sorted(m for m in uwprior.METHODS if m != "ais")  # ais: the depth of ulad
    assert set(sources.values()) == {"prior", "baseline"}


@pytest.mark.parametrize("extra, needle", [(["--methods", "row", "--sparse-robustness"], "sparse-* methods"),
                                           (["--methods", "sparse", "--sparse-robustness", "--sparse-draws", "0"],
                                            "--sparse-draws")])
def test_sparse_robustness_options_refused_before_scoring(tmp_path, capsys, monkeypatch, extra, needle):
    import uwprior.evaluation

    def never(*a, **k):
        raise AssertionError("scored before the options were checked")

    monkeypatch.setattr(uwprior.evaluation, "evaluate", never)
    rc = main(["evaluate", "--data", str(SAMPLES), "--align", "lstsq", "--out", str(tmp_path / "e"), *extra])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_report_notes_sequences_without_poses_disparity_alignment_and_stale_robustness(tmp_path, capsys):
    seq = tmp_path / "seq"
    assert main(["simulate", "--sequence", "3", "--size", "48x64", "--out", str(seq)]) == 0
    (seq / "poses.txt").unlink()
    out = tmp_path / "o"
    assert main(["evaluate", "--data", str(seq), "--methods", "row", "--out", str(out)]) == 0
    md = (out / "seq" / "results.md").read_text()
    assert "No flicker" in md and "poses.txt" in md
    assert main(["evaluate", "--data", str(SAMPLES), "--methods", "row", "--align", "lstsq-disp",
                 "--out", str(tmp_path / "d")]) == 0
    md = (tmp_path / "d" / "underwater" / "results.md").read_text()
    assert "disparity-like" in md and "deepest ground truth" in md and "inf]" not in md
    # an earlier run's robustness files do not survive a rerun without --sparse-robustness
    (tmp_path / "d" / "underwater" / "robustness.md").write_text("old")
    assert main(["evaluate", "--data", str(SAMPLES), "--methods", "row", "--out", str(tmp_path / "d"),
                 "--overwrite"]) == 0
    assert not (tmp_path / "d" / "underwater" / "robustness.md").exists()


def test_skip_invalid_lists_the_skipped_images_in_every_report(tmp_path, capsys):
    import tifffile

    data = _copy_samples(tmp_path)
    tifffile.imwrite(data / "depth" / "0002.tif", np.full((304, 484), np.nan, np.float32))
    out = tmp_path / "o"
    rc = main(["evaluate", "--data", str(data), "--methods", "row", "--out", str(out)])
    assert "--skip-invalid" in _one_line_error(capsys, rc)  # the error says how to go on
    assert main(["evaluate", "--data", str(data), "--methods", "row", "--skip-invalid", "--out", str(out)]) == 0
    why = "no valid depth pixel, all 0, NaN or inf"
    assert f"data: 2 images scored, 1 skipped: 0002 ({why})" in capsys.readouterr().out
    doc = json.loads((out / "data" / "results.json").read_text())
    assert doc["skipped"] == [{"image": "0002", "reason": why}] and doc["n_images"] == 2
    assert "--skip-invalid" in doc["command"]
    row = doc["methods"]["row"]
    assert [r["image"] for r in row["images"]] == ["0000", "0005"] and row["n_images"] == 2
    assert row["mean"]["abs_rel"] == pytest.approx(np.mean([r["abs_rel"] for r in row["images"]]))
    md = (out / "data" / "results.md").read_text()
    assert "(2 images scored, 1 skipped)" in md and f"- 1 image skipped: 0002 ({why}); not scored" in md
    assert "| image | n_valid | scale | shift | abs_rel ↓ | sq_rel (m) ↓ | rmse (m) ↓ |" in md
    with open(out / "data" / "results.csv") as f:
        assert [r["image"] for r in csv.DictReader(f)] == ["mean", "0000", "0005"]


def test_units_and_negative_scale_alignments_are_stated(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["evaluate", "--data", str(SAMPLES), "--methods", "gdcp,row", "--figure-rows", "1",
                 "--out", str(out)]) == 0
    # gdcp's lstsq fit has a negative scale on 0000 and 0002: counted on the console below the table
    printed = capsys.readouterr().out
    assert ("gdcp: aligned with a negative scale on 2 of 3 images (0000, 0002; its depth order inverted"
            in printed) and "row: aligned" not in printed
    doc = json.loads((out / "underwater" / "results.json").read_text())
    assert [r["inverted"] for r in doc["methods"]["gdcp"]["images"]] == [True, True, False]
    assert doc["methods"]["gdcp"]["n_inverted"] == 2 and doc["methods"]["row"]["n_inverted"] == 0
    units = doc["settings"]["units"]
    assert units["rmse"].startswith("m:") and units["abs_rel"].startswith("fraction")
    assert units["scale"].startswith("m per prediction unit") and units["shift"] == "m"
    md = (out / "underwater" / "results.md").read_text()
    assert "| 0000 | 123093 | -1.478 † |" in md and "\n† negative scale:" in md
    assert "- † gdcp: aligned with a negative scale on 2 of 3 images" in md
    with open(out / "underwater" / "results.csv") as f:  # the csv header is the same, its units in the json
        assert next(csv.reader(f))[:10] == ["method", "image", "kind", "align", "n_valid", "scale", "shift",
                                            "abs_rel", "sq_rel", "rmse"]
