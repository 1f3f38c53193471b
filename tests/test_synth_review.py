"""Review of the synthetic-water renderer and ``uwdepth simulate``: bad input is one line and exit 2
with nothing written, ``--overwrite`` never deletes the run's own input, the tool's own outputs
can be replaced, RGB-D intrinsics are read as everywhere else, and the formation model refuses
maps of another size."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uwdepth.cli.main import main
from uwprior.errors import InputError
from uwprior.formation import render, render_revised
from uwprior.synth import write_dataset
from uwprior.synth.rgbd import camera_for

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"
SIZE = (16, 16)


def _one_line_error(capsys, msg):
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_negative_seed_is_one_line(tmp_path, capsys):
    """numpy's SeedSequence refuses negative seeds: a traceback before, one line now."""
    out = tmp_path / "p"
    assert main(["simulate", "--procedural", "1", "--size", "16x16", "--seed=-1", "--out", str(out)]) == 2
    _one_line_error(capsys, "--seed")
    with pytest.raises(InputError, match="seed"):
        write_dataset(out, n=1, seed=-1, size=SIZE)
    assert list(tmp_path.iterdir()) == []


def test_overwrite_never_deletes_the_source(tmp_path):
    """``--out`` = the ``--rgbd`` (or ``--crops``) folder, or a folder holding it, with
    ``--overwrite``: refused, the in-air frames stay (before: replaced by the rendering)."""
    src = tmp_path / "inair"
    shutil.copytree(SAMPLES / "inair", src)
    files = sorted(p.relative_to(src) for p in src.rglob("*"))
    with pytest.raises(InputError, match="source folder"):
        write_dataset(src, kind="rgbd", n=1, rgbd_dir=src, size=SIZE, overwrite=True)
    (tmp_path / "dataset.json").write_text(json.dumps({"name": "holds the source"}))
    with pytest.raises(InputError, match="source folder"):
        write_dataset(tmp_path, kind="procedural", n=1, crops_dir=src, size=SIZE, overwrite=True)
    assert sorted(p.relative_to(src) for p in src.rglob("*")) == files
    assert json.loads((src / "dataset.json").read_text())["medium"] == "air"


def test_overwrite_replaces_a_multi_sequence_output(tmp_path):
    """``--sequences 2`` writes sequences.json, not dataset.json; ``--overwrite`` refused to replace
    it ("not a dataset folder") before."""
    out = tmp_path / "ms"
    write_dataset(out, kind="sequence", n=2, sequences=2, seed=1, size=SIZE, effects="none")
    write_dataset(out, kind="sequence", n=2, sequences=2, seed=2, size=SIZE, effects="none", overwrite=True)
    assert json.loads((out / "sequences.json").read_text())["seed"] == 2
    assert not list(tmp_path.glob(".ms.*"))


def test_rgbd_intrinsics_read_as_elsewhere(tmp_path, capsys):
    """The source's intrinsics as :func:`uwprior.io.pinhole_from_meta` reads them (``width`` /
    ``height`` rescale them to the frame); a malformed entry is one line, not a KeyError."""
    cam, assumed = camera_for({"fx": 200.0, "fy": 200.0, "cx": 159.5, "cy": 119.5,
                               "width": 320, "height": 240}, (120, 160))
    assert not assumed
    np.testing.assert_allclose([cam.fx, cam.fy, cam.cx, cam.cy], [100.0, 100.0, 79.5, 59.5])
    cam, _ = camera_for({"fx": 100.0, "fy": 90.0, "cx": 80.0, "cy": 60.0}, (120, 160))  # no size: as given
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (100.0, 90.0, 80.0, 60.0)
    src = tmp_path / "inair"
    shutil.copytree(SAMPLES / "inair", src)
    meta = json.loads((src / "dataset.json").read_text())
    for bad in ({"fx": 500.0}, {"fx": "a", "fy": 1, "cx": 1, "cy": 1}, {"fx": -500, "fy": 500, "cx": 1, "cy": 1}):
        (src / "dataset.json").write_text(json.dumps(dict(meta, intrinsics=bad)))
        out = tmp_path / "r"
        assert main(["simulate", "--rgbd", str(src), "--size", "16x16", "--out", str(out)]) == 2
        _one_line_error(capsys, "intrinsics")
        assert not out.exists()


def test_render_revised_refuses_another_size():
    """As :func:`render` does: before, (4, 4) raised numpy's broadcasting ValueError and an HxW1
    depth was broadcast silently."""
    J = np.full((8, 8, 3), 0.5, np.float32)
    for depth in (np.ones((4, 4), np.float32), np.ones((8, 1), np.float32)):
        with pytest.raises(InputError, match="differ in size"):
            render(J, depth, 0.2, 0.3)
        with pytest.raises(InputError, match="differ in size"):
            render_revised(J, depth, 0.2, 0.1, 0.3)


def test_overwrite_never_replaces_a_dataset_simulate_did_not_write(tmp_path):
    """A real dataset folder (its dataset.json from elsewhere, e.g. the bundled FLSea frames) was
    replaced by ``--overwrite`` like any rendering; only renderings are replaced now."""
    real = tmp_path / "real"
    shutil.copytree(SAMPLES / "underwater", real)
    files = sorted(p.relative_to(real) for p in real.rglob("*"))
    with pytest.raises(InputError, match="did not write"):
        write_dataset(real, kind="procedural", n=1, size=SIZE, overwrite=True)
    assert sorted(p.relative_to(real) for p in real.rglob("*")) == files
    write_dataset(tmp_path / "sim", kind="procedural", n=1, size=SIZE)
    write_dataset(tmp_path / "sim", kind="procedural", n=1, size=SIZE, overwrite=True, seed=3)
