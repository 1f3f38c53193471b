"""Tests for ``uwdepth simulate``: each source writes a readable folder; bad input is one line
and exit 2 with nothing written."""

from pathlib import Path

import pytest

from uwdepth.cli.main import main
from uwprior.io import open_dataset

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"


def test_procedural_and_sequence(tmp_path, capsys):
    assert main(["simulate", "--procedural", "2", "--size", "24x32", "--out", str(tmp_path / "p")]) == 0
    assert len(open_dataset(tmp_path / "p")) == 2
    assert main(["simulate", "--sequence", "3", "--size", "24x32", "--water", "3C", "--fish",
                 "--effects", "none", "--out", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "poses.txt").read_text().count("\n") == 3
    assert "wrote 3 frame(s)" in capsys.readouterr().out


def test_rgbd_custom_water_and_model(tmp_path):
    assert main(["simulate", "--rgbd", str(SAMPLES / "inair"), "--size", "24x32", "--beta", "0.5,0.1,0.08",
                 "--binf", "0.05,0.3,0.4", "--effects", "default", "--model", "revised",
                 "--out", str(tmp_path / "r")]) == 0
    ds = open_dataset(tmp_path / "r")
    assert len(ds) == 1 and ds.meta["water"]["name"] == "custom"


def test_teach(tmp_path):
    out = tmp_path / "fig.png"
    assert main(["simulate", "--teach", str(SAMPLES / "inair" / "rgb" / "1.png"), "--depth",
                 str(SAMPLES / "inair" / "depth" / "1.png"), "--water", "I,7C", "--distances", "2,8",
                 "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000


def test_teach_restore_panel_in_the_first_water_asked_for(tmp_path, capsys, monkeypatch):
    # clear water renders above 1 near the camera (revised model); the panel clips as a camera would
    import uwprior.teaching as teaching

    seen = {}
    real = teaching.restoration_panel
    monkeypatch.setattr(teaching, "restoration_panel", lambda *a, **kw: seen.update(kw) or real(*a, **kw))
    out = tmp_path / "fig.png"
    assert main(["simulate", "--teach", str(SAMPLES / "inair" / "rgb" / "1.png"), "--depth",
                 str(SAMPLES / "inair" / "depth" / "1.png"), "--water", "I", "--distances", "3",
                 "--out", str(out), "--restore-panel"]) == 0, capsys.readouterr().err
    assert seen["water"] == "I" and (tmp_path / "fig_restore.png").stat().st_size > 10_000


@pytest.mark.parametrize("args, msg", [
    (["--procedural", "2", "--water", "IV"], "unknown water type"),
    (["--procedural", "2", "--size", "big"], "--size"),
    (["--procedural", "1", "--size", "12x12"], "between 16 and 4096"),  # below what every command reads
    (["--procedural", "0"], "--procedural: must be >= 1"),
    (["--procedural", "1", "--beta", "0.1,0.2,0.3"], "--beta and --binf"),
    (["--procedural", "1", "--kind", "volcano"], "--kind"),
    (["--procedural", "1", "--model", "revised"], "--model"),
    (["--rgbd", "/nonexistent/folder"], "no such dataset folder"),
    (["--procedural", "1", "--mode", "lateral"], "--sequence only"),
    (["--sequence", "3", "--mode", "survey"], "--procedural only"),
    (["--sequence", "3", "--mode", "facing"], "--procedural only"),
    (["--teach", "x.png"], "--depth"),
    (["--teach", "TEACH", "--depth", "DEPTH", "--distances", "nan"], "finite"),
    (["--teach", "TEACH", "--depth", "DEPTH", "--distances", "1,inf"], "finite"),
    (["--teach", "TEACH", "--depth", "DEPTH", "--distances", ","], "no distance"),
    (["--teach", "TEACH", "--depth", "DEPTH", "--beta", "1,1,1", "--binf", "0.1,0.1,0.1"], "--beta/--binf"),
    (["--teach", "TEACH", "--depth", "DEPTH", "--water", "I,random"], "'random' cannot be mixed"),
])
def test_bad_input_one_line_exit_2(tmp_path, capsys, args, msg):
    out = tmp_path / ("o.png" if "--teach" in args else "o")
    where = {"TEACH": str(SAMPLES / "inair" / "rgb" / "1.png"), "DEPTH": str(SAMPLES / "inair" / "depth" / "1.png")}
    args = [where.get(a, a) for a in args]
    assert main(["simulate", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_refuses_overwrite(tmp_path, capsys):
    (tmp_path / "o").mkdir()
    assert main(["simulate", "--procedural", "1", "--size", "16x16", "--out", str(tmp_path / "o")]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["simulate", "--procedural", "1", "--size", "16x16", "--out", str(tmp_path / "o"),
                 "--overwrite"]) == 0


def test_rgbd_bad_frame_one_line_before_rendering(tmp_path, capsys):
    """--rgbd frames are checked before the render's progress bar starts: 16-bit depth without
    depth_scale, or an all-NaN depth map, is one line naming the file (not glued to the bar's line,
    not the nameless 'depth map has no valid pixel'), exit 2, nothing written."""
    import json
    import shutil

    import numpy as np

    from uwprior.io import read_rgb

    src = tmp_path / "inair"
    shutil.copytree(SAMPLES / "inair", src)
    out = tmp_path / "o"
    meta = json.loads((src / "dataset.json").read_text())
    (src / "dataset.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "depth_scale"}))

    def refused(expect):
        assert main(["simulate", "--rgbd", str(src), "--size", "24x32", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith("uwdepth simulate: error:"), err
        assert expect in err and not out.exists()
    refused("1.png: integer depth needs a depth_scale")
    (src / "dataset.json").write_text(json.dumps(meta))
    h, w = read_rgb(src / "rgb" / "1.png").shape[:2]
    (src / "depth" / "1.png").unlink()
    np.save(src / "depth" / "1.npy", np.full((h, w), np.nan, np.float32))
    refused("1.npy: no valid depth pixel")


def test_error_mid_render_is_a_line_of_its_own(tmp_path, capsys, monkeypatch):
    """An error raised while frames render (here the second) was glued onto the progress bar's line."""
    from uwprior.errors import InputError
    from uwprior.synth import procedural

    real, calls = procedural.render_procedural, []

    def second_fails(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise InputError("frame 1: cannot render")
        return real(*a, **k)
    monkeypatch.setattr(procedural, "render_procedural", second_fails)
    out = tmp_path / "o"
    assert main(["simulate", "--procedural", "3", "--size", "24x32", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    last = err.rstrip("\n").split("\n")[-1].split("\r")[-1]
    assert last == "uwdepth simulate: error: frame 1: cannot render", repr(err[-200:])
    assert not out.exists()
