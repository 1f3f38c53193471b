"""Edge cases of uwprior.io: set writes that fail mid-way, gray+alpha PNGs, odd TIFFs, duplicate
stems, EXIF orientation, BOM CSVs."""

import errno
import os

import cv2
import numpy as np
import pytest
import tifffile
from PIL import Image

import uwprior.io as uio
from uwprior.errors import InputError
from uwprior.io import atomic_write_set, json_writer, open_dataset, read_rgb, read_sparse


# ------------------------------------------------------------------ 1. atomic_write_set
def test_atomic_write_set_refuses_a_folder_target_up_front(tmp_path):
    (tmp_path / "rgb8.ply").mkdir()
    with pytest.raises(InputError) as err:
        atomic_write_set([(tmp_path / "a.json", json_writer({})),
                          (tmp_path / "rgb8.ply", json_writer({}))], overwrite=True)
    assert str(err.value) == f"{tmp_path / 'rgb8.ply'} is a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rgb8.ply"]  # nothing written


def _fail_on_call(monkeypatch, n):
    """Make the n-th os.replace (1-based) fail with EACCES."""
    real, calls = os.replace, []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == n:
            raise PermissionError(errno.EACCES, "Permission denied", src)
        return real(src, dst)
    monkeypatch.setattr(uio.os, "replace", replace)


def test_atomic_write_set_rename_failure_leaves_no_half_set(tmp_path, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text("old a")
    b.write_text("old b")
    _fail_on_call(monkeypatch, 2)  # a is renamed into place, b fails
    with pytest.raises(InputError) as err:
        atomic_write_set([(a, json_writer({"new": 1})), (b, json_writer({"new": 2}))], overwrite=True)
    assert str(err.value) == f"{b}: cannot write (Permission denied)"  # the target, not the tmp file
    assert list(tmp_path.iterdir()) == []  # neither the new a nor the stale old b stays


def test_atomic_write_set_first_rename_failure_keeps_old_files(tmp_path, monkeypatch):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text("old a")
    b.write_text("old b")
    _fail_on_call(monkeypatch, 1)  # nothing of the new set placed: the old set is still whole
    with pytest.raises(InputError, match="a.json: cannot write"):
        atomic_write_set([(a, json_writer({})), (b, json_writer({}))], overwrite=True)
    assert (a.read_text(), b.read_text()) == ("old a", "old b")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]


# ------------------------------------------------------------------ 2. gray + alpha PNG
def test_gray_alpha_png_is_gray(tmp_path):
    la = np.zeros((20, 24, 2), np.uint8)
    la[..., 0] = np.arange(24, dtype=np.uint8) * 10
    la[..., 1] = 128
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    with pytest.raises(InputError, match="la.png: gray image"):
        read_rgb(tmp_path / "la.png")
    out = read_rgb(tmp_path / "la.png", gray="replicate")
    np.testing.assert_allclose(out, np.repeat(la[..., :1] / 255.0, 3, axis=2), atol=1e-6)


def test_rgba_png_is_still_colour(tmp_path):
    rgba = np.zeros((20, 24, 4), np.uint8)
    rgba[..., 0] = 200  # red
    rgba[..., 3] = 128
    Image.fromarray(rgba, "RGBA").save(tmp_path / "c.png")
    out = read_rgb(tmp_path / "c.png")
    np.testing.assert_allclose(out[0, 0], [200 / 255.0, 0, 0], atol=1e-6)


# ------------------------------------------------------------------ 3. TIFFs
def test_float16_tiff_reads_without_opencv_log(tmp_path, capfd):
    rgb = np.random.default_rng(0).random((20, 24, 3)).astype(np.float16)
    tifffile.imwrite(tmp_path / "f16.tif", rgb, photometric="rgb")
    level = cv2.utils.logging.getLogLevel()
    out = read_rgb(tmp_path / "f16.tif")
    np.testing.assert_allclose(out, rgb.astype(np.float32), atol=1e-6)
    assert capfd.readouterr().err == ""  # no "[ERROR:0@...] grfmt_tiff.cpp" dump
    assert cv2.utils.logging.getLogLevel() == level  # OpenCV's log level restored


@pytest.mark.parametrize("dtype", [np.float16, np.uint8, np.uint16, np.float32])
def test_planar_rgb_tiff_is_transposed(tmp_path, dtype):
    """Planar (PlanarConfiguration 2) TIFFs: OpenCV refuses float16 but decodes 16-bit and float32
    ones wrongly without a word; every one is read right."""
    planar = np.random.default_rng(1).random((3, 120, 170))
    scale = {np.uint8: 255, np.uint16: 65535}.get(dtype, 1)
    planar = (planar * scale).astype(dtype) if scale > 1 else planar.astype(dtype)
    tifffile.imwrite(tmp_path / "p.tif", planar, photometric="rgb", planarconfig="separate")
    out = read_rgb(tmp_path / "p.tif")
    assert out.shape == (120, 170, 3)
    np.testing.assert_allclose(out, planar.transpose(1, 2, 0).astype(np.float32) / scale, atol=1e-6)


def test_two_channel_tiff_gives_its_real_shape(tmp_path):
    two = np.full((20, 24, 2), 100, np.uint8)
    tifffile.imwrite(tmp_path / "two.tif", two, photometric="minisblack", planarconfig="contig")
    with pytest.raises(InputError) as err:
        read_rgb(tmp_path / "two.tif")
    assert "(20, 24, 2)" in str(err.value) and "gray" not in str(err.value)


# ------------------------------------------------------------------ 4. duplicate stems
@pytest.mark.parametrize("folder,names", [("rgb", ("a.jpg", "a.png")), ("depth", ("a.npy", "a.tif"))])
def test_two_files_of_one_stem_are_refused(tmp_path, folder, names):
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    img = np.random.default_rng(2).integers(0, 255, (20, 20, 3), dtype=np.uint8)
    assert cv2.imwrite(str(tmp_path / "rgb" / "a.png"), img)
    np.save(tmp_path / "depth" / "a.npy", np.ones((20, 20), np.float32))
    if folder == "rgb":
        assert cv2.imwrite(str(tmp_path / "rgb" / "a.jpg"), img)
    else:
        tifffile.imwrite(tmp_path / "depth" / "a.tif", np.ones((20, 20), np.float32))
    with pytest.raises(InputError) as err:
        open_dataset(tmp_path)
    msg = str(err.value)
    assert "\n" not in msg
    assert all(str(tmp_path / folder / n) in msg for n in names)


# ------------------------------------------------------------------ 5. EXIF orientation
def test_jpeg_exif_orientation_is_applied(tmp_path):
    raw = np.zeros((20, 40, 3), np.uint8)
    raw[:, :20] = 255  # left half white, as the sensor stored it
    exif = Image.Exif()
    exif[0x0112] = 6  # "rotate 90 degrees clockwise to display"
    Image.fromarray(raw).save(tmp_path / "rot.jpg", exif=exif.tobytes(), quality=95)
    out = read_rgb(tmp_path / "rot.jpg")
    assert out.shape == (40, 20, 3)  # upright: the left half is now the top half
    assert out[:18].mean() > 0.9 and out[22:].mean() < 0.1


def test_exif_turned_jpeg_beside_sensor_oriented_depth_is_explained(tmp_path):
    from uwprior.io import open_dataset, save_tiff

    raw = (np.random.default_rng(0).random((20, 40, 3)) * 255).astype(np.uint8)
    exif = Image.Exif()
    exif[0x0112] = 6
    (tmp_path / "ds" / "rgb").mkdir(parents=True)
    Image.fromarray(raw).save(tmp_path / "ds" / "rgb" / "a.jpg", exif=exif.tobytes(), quality=95)
    save_tiff(tmp_path / "ds" / "depth" / "a.tif", np.ones((20, 40), np.float32))
    with pytest.raises(InputError, match="EXIF orientation"):
        open_dataset(tmp_path / "ds").load("a")


def test_gray_jpeg_is_still_gray(tmp_path):
    Image.fromarray(np.tile(np.arange(24, dtype=np.uint8) * 10, (20, 1)), "L").save(tmp_path / "g.jpg")
    with pytest.raises(InputError, match="g.jpg: gray image"):
        read_rgb(tmp_path / "g.jpg")


# ------------------------------------------------------------------ 6. BOM CSV
def test_sparse_csv_with_utf8_bom(tmp_path):
    (tmp_path / "s.csv").write_bytes("\ufeffrow,col,depth_m\r\n1,2,3.5\r\n".encode("utf-8"))
    np.testing.assert_array_equal(read_sparse(tmp_path / "s.csv"), [[1, 2, 3.5]])


def test_big_endian_arrays_are_read_as_their_values():
    """A big-endian uint16 array (raw and FITS readers give them) holds the same values: it was
    refused as an 'unsupported dtype'."""
    from uwprior.io import as_float_rgb

    native = np.random.default_rng(3).integers(0, 65535, (8, 9, 3), dtype=np.uint16)
    np.testing.assert_array_equal(as_float_rgb(native.astype(">u2")), as_float_rgb(native))
    f = native.astype(np.float32) / 65535
    np.testing.assert_array_equal(as_float_rgb(f.astype(">f4")), as_float_rgb(f))


def test_corrupt_tiff_is_one_error_without_tifffile_log_lines(tmp_path, capfd, caplog):
    """A TIFF header with no readable page: tifffile logged two lines and returned an empty array,
    which became "depth must be a single-channel HxW map, got shape (0,)"."""
    import logging

    from uwprior.io import read_depth

    bad = tmp_path / "x.tif"
    bad.write_bytes(b"II*\x00garbage")
    with caplog.at_level(logging.WARNING), pytest.raises(InputError, match=r"x.tif: cannot read TIFF \(corrupt"):
        read_depth(bad)
    assert not [r for r in caplog.records if r.name.startswith("tifffile")]
    out, err = capfd.readouterr()
    assert "invalid offset" not in out + err
    import logging as lg

    assert not lg.getLogger("tifffile").disabled  # put back as it was
