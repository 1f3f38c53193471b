"""End-to-end tests of `uwdepth prior` and `uwdepth inspect`, in-process."""

import json
import cv2
import numpy as np
import pytest

from conftest import SAMPLES
from uwdepth.cli.main import main

UW = SAMPLES / "underwater"


def run_cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_line_error(rc, err, needle):
    assert rc == 2
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], err


def test_prior_writes_npy_and_png(tmp_path, capsys):
    rc, out, err = run_cli(capsys, "prior", UW / "rgb" / "0000.png", "--method", "ulad,ais", "--out", tmp_path)
    assert rc == 0, err
    assert out.startswith("wrote 6 files for 1 image(s) x 2 method(s)")
    assert "(relative depth, larger = farther; not metric)" in out  # what the maps are, as their JSONs say
    d = np.load(tmp_path / "0000_ulad.npy")
    assert d.dtype == np.float32 and d.shape == (304, 484) and np.isfinite(d).all()
    png = cv2.imread(str(tmp_path / "0000_ulad.png"))
    assert png.shape[0] == 304 and png.shape[1] > 484  # colour bar appended
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0000_ais.json", "0000_ais.npy", "0000_ais.png",
                                                         "0000_ulad.json", "0000_ulad.npy", "0000_ulad.png",
                                                         "manifest.jsonl"]
    meta = json.loads((tmp_path / "0000_ulad.json").read_text())
    assert meta["method"] == "ulad" and "larger = farther" in meta["npy"] and meta["params"]["patch"] == 15
    lo, hi = meta["png_range"]
    assert lo == pytest.approx(float(np.percentile(d, 2)), rel=1e-5) and hi > lo
    udcp = json.loads(main_json(tmp_path, capsys))
    assert len(udcp["background_light_rgb"]) == 3 and all(0 <= v <= 1 for v in udcp["background_light_rgb"])
    # no overwrite without --overwrite, and nothing touched
    before = (tmp_path / "0000_ulad.npy").stat().st_mtime_ns
    rc, _, err = run_cli(capsys, "prior", UW / "rgb" / "0000.png", "--method", "ulad", "--out", tmp_path)
    assert_one_line_error(rc, err, "--overwrite")
    assert (tmp_path / "0000_ulad.npy").stat().st_mtime_ns == before
    rc, _, err = run_cli(capsys, "prior", UW / "rgb" / "0000.png", "--method", "ulad", "--out", tmp_path, "--overwrite")
    assert rc == 0


def test_prior_folder_with_workers(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "prior", UW / "rgb", "--method", "ulad", "--out", tmp_path, "--workers", "2")
    assert rc == 0, err
    assert len(list(tmp_path.glob("*_ulad.npy"))) == 3


def test_prior_folder_frames_in_threads_write_the_same_bytes(tmp_path, capsys):
    files = {}
    for t in (1, 2):
        out = tmp_path / f"t{t}"
        rc, _, err = run_cli(capsys, "prior", UW / "rgb", "--method", "ulad,mip,ulap", "--out", out,
                             "--threads", t)
        assert rc == 0, err
        files[t] = {f.name: f.read_bytes() for f in sorted(out.glob("*_*.*"))}
    assert len(files[1]) == 3 * 3 * 3 and files[1] == files[2]


def _img(path, arr):
    assert cv2.imwrite(str(path), arr)
    return path


@pytest.mark.parametrize("case,needle", [
    ("missing", "no such file"),
    ("empty_dir", "no images"),
    ("corrupt", "not a readable image"),
    ("text", "a list of image paths"),
    ("gray", "gray image"),
    ("small", "smaller than"),
    ("black", "constant"),
    ("saturated", "constant"),
    ("method", "unknown method"),
])
def test_prior_bad_input(tmp_path, capsys, case, needle):
    src = tmp_path / "in"
    src.mkdir()
    out = tmp_path / "out"
    method = "ulad"
    if case == "missing":
        target = src / "nope.png"
    elif case == "empty_dir":
        target = src
    elif case == "corrupt":
        target = src / "bad.png"
        target.write_bytes(b"\x89PNG\r\n\x1a\ntruncated")
    elif case == "text":
        target = src / "notes.txt"
        target.write_text("hello")
    elif case == "gray":
        target = _img(src / "g.png", np.full((40, 40), 100, np.uint8))
    elif case == "small":
        target = _img(src / "s.png", np.random.default_rng(0).integers(0, 255, (8, 8, 3), dtype=np.uint8))
    elif case == "black":
        target = _img(src / "k.png", np.zeros((40, 40, 3), np.uint8))
    elif case == "saturated":
        target = _img(src / "w.png", np.full((40, 40, 3), 255, np.uint8))
    else:
        target, method = UW / "rgb" / "0000.png", "nope"
    rc, _, err = run_cli(capsys, "prior", target, "--method", method, "--out", out)
    assert_one_line_error(rc, err, needle)
    assert not out.exists() or not any(out.iterdir())  # no partial output


def test_prior_16bit_and_rgba_accepted(tmp_path, capsys):
    rgb = cv2.imread(str(UW / "rgb" / "0002.png"))
    _img(tmp_path / "a16.png", rgb.astype(np.uint16) * 257)
    _img(tmp_path / "b4.png", np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]))
    rc, _, err = run_cli(capsys, "prior", tmp_path / "a16.png", tmp_path / "b4.png", "--method", "ulad",
                         "--out", tmp_path / "o")
    assert rc == 0, err
    np.testing.assert_allclose(np.load(tmp_path / "o" / "a16_ulad.npy"), np.load(tmp_path / "o" / "b4_ulad.npy"),
                               atol=1e-6)


def test_inspect_figure(tmp_path, capsys):
    out = tmp_path / "fig.png"
    rc, stdout, err = run_cli(capsys, "inspect", UW / "rgb" / "0000.png", "--depth", UW / "depth" / "0000.tif",
                              "--methods", "ulad,ais", "--out", out)
    assert rc == 0, err
    assert "violation fraction" in stdout and "warning" not in err
    fig = cv2.imread(str(out))
    assert fig is not None and fig.shape[0] > 300
    rc, _, err = run_cli(capsys, "inspect", UW / "rgb" / "0000.png", "--methods", "ulad", "--out", out)
    assert_one_line_error(rc, err, "--overwrite")
    rc, _, err = run_cli(capsys, "inspect", UW / "rgb" / "0000.png", "--depth", UW / "depth" / "0002.tif",
                         "--methods", "ulad", "--out", tmp_path / "f2.png")
    assert rc == 0  # same size frames: allowed (a mismatched depth is the user's choice) ...
    assert "warning: most dark pixels break" in err  # ... but the user is told it disagrees
    rc, _, err = run_cli(capsys, "inspect", tmp_path / "nope.png", "--out", tmp_path / "f3.png")
    assert_one_line_error(rc, err, "no such file")
    assert not (tmp_path / "f3.png").exists()


def main_json(tmp_path, capsys):
    """The JSON of a udcp run on the first sample (its background light)."""
    rc, _, err = run_cli(capsys, "prior", UW / "rgb" / "0000.png", "--method", "udcp", "--out", tmp_path / "u")
    assert rc == 0, err
    return (tmp_path / "u" / "0000_udcp.json").read_text()


def test_inspect_a_long_strip_keeps_the_patch_inside(tmp_path, capsys):
    """inspect shrinks big images to its panel size; a 30x2000 strip used to shrink to 10 rows,
    below the 15-pixel patch, and was refused with a size the user never gave. Now its short side
    stays at the patch; a strip below the patch is refused with its own size, width x height."""
    img = cv2.imread(str(UW / "rgb" / "0000.png"))
    strip = cv2.resize(img, (2000, 30), interpolation=cv2.INTER_AREA)
    cv2.imwrite(str(tmp_path / "strip.png"), strip)
    rc, out, err = run_cli(capsys, "inspect", tmp_path / "strip.png", "--out", tmp_path / "s.png")
    assert rc == 0 and (tmp_path / "s.png").stat().st_size > 0, err
    cv2.imwrite(str(tmp_path / "thin.png"), cv2.resize(img, (400, 18), interpolation=cv2.INTER_AREA))
    rc, out, err = run_cli(capsys, "inspect", tmp_path / "thin.png", "--patch", "21", "--out", tmp_path / "t.png")
    assert_one_line_error(rc, err, "400x18 (width x height) is smaller than the 21x21 patch")
