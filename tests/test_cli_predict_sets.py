"""``uwdepth predict``: an image's set of outputs across reruns with other options, collisions
between inputs, sparse CSV folders with ``--recursive``, hidden files."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwdepth.cli.main import main

from conftest import SAMPLES

IMAGE = SAMPLES / "underwater" / "rgb" / "0000.png"
SPARSE = SAMPLES / "underwater" / "sparse" / "0000.csv"
INTR = "400,400,160,120"


def _run(*args):
    return main(["predict", *map(str, args), "--no-progress"])


def test_overwrite_replaces_the_whole_set_and_skip_existing_checks_the_kind(tmp_path, capsys):
    out = tmp_path / "o"
    assert _run(IMAGE, "--sparse", SPARSE, "--intrinsics", INTR, "--out", out) == 0
    meta = json.loads((out / "0000_depth.json").read_text())
    assert meta["kind"] == "metric" and meta["sparse_csv"] == str(SPARSE)
    assert "millimetres" in meta["mm_png"] and meta["ply"]["intrinsics_px"]["fx"] == 400
    assert (out / "0000_depth_mm.png").is_file() and (out / "0000.ply").is_file()
    # relative depth over it: the metric-only files go, nothing contradicts the new JSON
    assert _run(IMAGE, "--out", out, "--overwrite") == 0
    assert json.loads((out / "0000_depth.json").read_text())["kind"] == "relative"
    assert not (out / "0000_depth_mm.png").exists() and not (out / "0000.ply").exists()
    # metric outputs left beside relative ones by hand: --skip-existing --sparse must redo them
    shutil.copy(out / "0000_depth.png", out / "0000_depth_mm.png")
    capsys.readouterr()
    assert _run(IMAGE, "--sparse", SPARSE, "--out", out, "--skip-existing") == 0
    assert "other options" in capsys.readouterr().err
    assert json.loads((out / "0000_depth.json").read_text())["kind"] == "metric"
    mm = cv2.imread(str(out / "0000_depth_mm.png"), cv2.IMREAD_UNCHANGED)
    assert mm.dtype == np.uint16
    # the same options again: skipped
    assert _run(IMAGE, "--sparse", SPARSE, "--out", out, "--skip-existing") == 0
    assert "skipped" in capsys.readouterr().err


def test_an_image_and_a_sequence_of_one_name_are_refused_before_any_work(tmp_path, capsys):
    seq = tmp_path / "seq" / "0000"
    seq.mkdir(parents=True)
    for i in range(3):
        shutil.copy(IMAGE, seq / f"{i:04d}.png")
    out = tmp_path / "o"
    capsys.readouterr()
    assert _run(IMAGE, "--sequence", seq, "--out", out, "--temporal-window", 0) == 2
    err = capsys.readouterr().err
    assert "0000_depth.json" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())


def test_sparse_folder_with_recursive_inputs_follows_the_subfolders(tmp_path, capsys):
    par, sp = tmp_path / "par", tmp_path / "sp"
    for sub in ("d1", "d2"):
        (par / sub).mkdir(parents=True)
        shutil.copy(IMAGE, par / sub / "a.png")
    sp.mkdir()
    shutil.copy(SPARSE, sp / "a.csv")
    capsys.readouterr()
    # one a.csv for two images named a: refused, not given to both
    assert _run(par, "--recursive", "--sparse", sp, "--out", tmp_path / "o1") == 2
    assert "d1/a.csv" in capsys.readouterr().err
    (sp / "d1").mkdir()
    shutil.move(sp / "a.csv", sp / "d1" / "a.csv")
    assert _run(par, "--recursive", "--sparse", sp, "--sparse-missing", "relative", "--out", tmp_path / "o2") == 0
    assert json.loads((tmp_path / "o2" / "d1" / "a_depth.json").read_text())["kind"] == "metric"
    assert json.loads((tmp_path / "o2" / "d2" / "a_depth.json").read_text())["kind"] == "relative"


def test_hidden_files_in_a_folder_are_left_out(tmp_path, capsys):
    src = tmp_path / "mac"
    src.mkdir()
    shutil.copy(IMAGE, src / "IMG_1.png")
    (src / "._IMG_1.png").write_bytes(b"\x00\x05\x16\x07 AppleDouble")
    assert main(["prior", str(src), "--out", str(tmp_path / "o")]) == 0
    assert not list((tmp_path / "o").glob("._*"))


def test_out_under_a_file_is_named_as_such(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    capsys.readouterr()
    assert _run(IMAGE, "--out", tmp_path / "afile" / "sub") == 2
    err = capsys.readouterr().err
    assert "is a file" in err and len(err.strip().splitlines()) == 1


def test_gray_replicated_input_is_recorded(tmp_path):
    g = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / "g.png"), g)
    assert _run(tmp_path / "g.png", "--gray", "replicate", "--out", tmp_path / "o") == 0
    assert "no colour" in json.loads((tmp_path / "o" / "g_depth.json").read_text())["input"]
    assert _run(IMAGE, "--gray", "replicate", "--out", tmp_path / "o2") == 0   # a colour image: nothing said
    assert "input" not in json.loads((tmp_path / "o2" / "0000_depth.json").read_text())


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_gray_stored_as_colour_is_warned_about(tmp_path, capsys, ext):
    """A gray image saved as RGB (R = G = B; JPEG chroma noise aside) passes the gray check but
    carries no attenuation cue: predict and prior say so in one warning line, the JSON and the
    manifest; a colour image gets no warning."""
    g = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(tmp_path / f"g{ext}"), cv2.merge([g, g, g]))
    capsys.readouterr()
    assert _run(tmp_path / f"g{ext}", IMAGE, "--out", tmp_path / "o") == 0
    err = capsys.readouterr().err
    assert err.count("R, G and B are equal") == 1 and "g" + ext in err and "Traceback" not in err
    assert "no attenuation cue" in json.loads((tmp_path / "o" / "g_depth.json").read_text())["input"]
    assert "input" not in json.loads((tmp_path / "o" / "0000_depth.json").read_text())
    recs = [json.loads(x) for x in (tmp_path / "o" / "manifest.jsonl").read_text().splitlines()]
    assert [bool(r.get("warnings")) for r in sorted(recs, key=lambda r: r["input"])] == [
        Path(r["input"]).stem == "g" for r in sorted(recs, key=lambda r: r["input"])]
    assert main(["prior", str(tmp_path / f"g{ext}"), "--method", "ulad", "--out", str(tmp_path / "p")]) == 0
    assert "R, G and B are equal" in capsys.readouterr().err
    assert json.loads((tmp_path / "p" / "g_ulad.json").read_text())["warnings"]


def test_intrinsics_that_do_not_fit_the_image_are_warned_about(tmp_path, capsys):
    """--intrinsics with the principal point outside the image (cx and cy swapped: the sample is
    484 wide, 304 high) or a focal length of another resolution: one warning line, the run goes on;
    intrinsics that fit say nothing."""
    capsys.readouterr()
    assert _run(IMAGE, "--intrinsics", "400,400,152,400", "--out", tmp_path / "a") == 0
    err = capsys.readouterr().err
    assert "principal point cx, cy = 152, 400 lies outside" in err and "swapped" in err
    assert _run(IMAGE, "--intrinsics", "20,20,242,152", "--out", tmp_path / "b") == 0
    assert "field of view" in capsys.readouterr().err
    assert _run(IMAGE, "--intrinsics", "400,400,242,152", "--out", tmp_path / "c") == 0
    assert "warning" not in capsys.readouterr().err
