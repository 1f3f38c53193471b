import json

import cv2
import numpy as np
import pytest

from conftest import SAMPLES
from uwprior.errors import InputError
from uwprior.io import (as_float_rgb, atomic_write, list_images, open_dataset, read_depth, read_rgb,
                        read_sparse, save_depth_png16, save_npy, valid_mask)


def _write_bgr(path, rgb):
    assert cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1]))


@pytest.mark.parametrize("dtype,scale", [(np.uint8, 255), (np.uint16, 65535)])
@pytest.mark.parametrize("ext", [".png", ".tif"])
def test_read_rgb_int_depths(tmp_path, dtype, scale, ext):
    rgb = np.zeros((5, 7, 3), dtype)
    rgb[..., 0] = scale  # pure red: checks the BGR -> RGB swap
    rgb[1, 2] = (scale // 5, scale // 3, scale // 2)
    _write_bgr(tmp_path / f"a{ext}", rgb)
    out = read_rgb(tmp_path / f"a{ext}")
    assert out.dtype == np.float32 and out.shape == (5, 7, 3)
    np.testing.assert_allclose(out, rgb.astype(np.float64) / scale, atol=1e-6)
    assert out[0, 0, 0] == 1.0 and out[0, 0, 1] == 0.0


def test_read_rgb_jpeg_and_rgba(tmp_path):
    rgb = np.full((8, 8, 3), (200, 50, 10), np.uint8)
    _write_bgr(tmp_path / "a.jpg", rgb)
    assert read_rgb(tmp_path / "a.jpg")[..., 0].mean() > 0.7
    rgba = np.dstack([rgb, np.full((8, 8), 7, np.uint8)])
    assert cv2.imwrite(str(tmp_path / "b.png"), rgba[..., [2, 1, 0, 3]])
    out = read_rgb(tmp_path / "b.png")
    assert out.shape == (8, 8, 3)
    np.testing.assert_allclose(out[0, 0], np.array([200, 50, 10]) / 255, atol=1e-6)


def test_float_tiff(tmp_path):
    import tifffile

    rgb = np.random.default_rng(0).uniform(size=(6, 5, 3)).astype(np.float32)
    tifffile.imwrite(tmp_path / "f.tif", rgb, photometric="rgb")
    np.testing.assert_allclose(read_rgb(tmp_path / "f.tif"), rgb, atol=1e-7)
    tifffile.imwrite(tmp_path / "g.tif", rgb * 4, photometric="rgb")
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        read_rgb(tmp_path / "g.tif")


def test_gray_refused_or_replicated(tmp_path):
    g = np.arange(12, dtype=np.uint8).reshape(3, 4)
    cv2.imwrite(str(tmp_path / "g.png"), g)
    with pytest.raises(InputError, match="gray"):
        read_rgb(tmp_path / "g.png")
    out = read_rgb(tmp_path / "g.png", gray="replicate")
    assert out.shape == (3, 4, 3) and np.all(out[..., 0] == out[..., 2])


@pytest.mark.parametrize("content", [b"", b"not an image at all", b"\x89PNG\r\n\x1a\n garbage"])
def test_corrupt_and_missing(tmp_path, content):
    p = tmp_path / "bad.png"
    p.write_bytes(content)
    with pytest.raises(InputError, match="bad.png"):
        read_rgb(p)
    with pytest.raises(InputError, match="no such file"):
        read_rgb(tmp_path / "missing.png")


def test_as_float_rgb_rejects():
    with pytest.raises(InputError):
        as_float_rgb(np.zeros((4, 4, 2)))
    with pytest.raises(InputError, match="NaN"):
        as_float_rgb(np.full((4, 4, 3), np.nan, np.float32))
    x = np.random.default_rng(1).uniform(size=(3, 3, 3)).astype(np.float32)
    assert as_float_rgb(x) is x or np.shares_memory(as_float_rgb(x), x)


def test_read_depth_scales_and_invalid(tmp_path):
    mm = np.array([[0, 1000], [2500, 65535]], np.uint16)
    cv2.imwrite(str(tmp_path / "d.png"), mm)
    d = read_depth(tmp_path / "d.png", scale=1000)
    np.testing.assert_allclose(d, mm / 1000.0, rtol=1e-6)
    with pytest.raises(InputError, match="depth_scale"):
        read_depth(tmp_path / "d.png")
    f = np.array([[np.nan, 1.5], [np.inf, -2]], np.float32)
    np.save(tmp_path / "d.npy", f)
    d = read_depth(tmp_path / "d.npy")
    np.testing.assert_array_equal(d, [[0, 1.5], [0, 0]])
    assert valid_mask(d).sum() == 1


def test_sample_dataset_reads():
    ds = open_dataset(SAMPLES / "underwater")
    assert len(ds) == 3
    s = ds.load(0)
    assert s.rgb.shape == (304, 484, 3) and s.depth.shape == (304, 484)
    assert 0.3 < valid_mask(s.depth).mean() < 1.0
    assert s.sparse.shape[1] == 3 and (s.sparse[:, 2] > 0).all()
    # water colour: red is the weakest channel in these frames
    assert s.rgb[..., 0].mean() < s.rgb[..., 2].mean()
    air = open_dataset(SAMPLES / "inair")
    d = air.load(0).depth
    assert air.depth_scale == 5000 and 0.3 < np.median(d[d > 0]) < 10


def test_dataset_errors(tmp_path):
    with pytest.raises(InputError, match="no such dataset"):
        open_dataset(tmp_path / "nope")
    (tmp_path / "rgb").mkdir()
    with pytest.raises(InputError, match="no images"):
        open_dataset(tmp_path)
    _write_bgr(tmp_path / "rgb" / "a.png", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(InputError, match="no depth"):
        open_dataset(tmp_path)
    (tmp_path / "dataset.json").write_text("{broken")
    with pytest.raises(InputError, match="JSON"):
        open_dataset(tmp_path, require_depth=False)


def test_sparse_csv(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("row,col,depth_m\n1.5,2.5,3.0\n4,5,6\n")
    np.testing.assert_allclose(read_sparse(p), [[1.5, 2.5, 3.0], [4, 5, 6]])
    p.write_text("row,col,depth_m\n")
    with pytest.raises(InputError):
        read_sparse(p)
    # unreadable ranges are refused, naming the first bad line, never silently dropped
    for bad, line in (("4,5,nan", 3), ("6,7,-1", 3), ("6,7,0", 3), ("inf,7,1", 3)):
        p.write_text(f"row,col,depth_m\n1.5,2.5,3.0\n{bad}\n")
        with pytest.raises(InputError, match=f"line {line}"):
            read_sparse(p)
    p.write_text("1.5,2.5,3.0\n4,5,6\n")
    with pytest.raises(InputError, match="header row,col,depth_m"):
        read_sparse(p)
    p.write_text("row,col\n1,2\n")
    with pytest.raises(InputError, match="header"):
        read_sparse(p)
    # columns are read by name: another order is reordered, other names are refused
    p.write_text("col,depth_m,row\n2.5,3.0,1.5\n")
    np.testing.assert_allclose(read_sparse(p), [[1.5, 2.5, 3.0]])
    for head in ("x,y,depth_m", "u,v,depth", "a,b,c"):
        p.write_text(f"{head}\n1,2,3\n")
        with pytest.raises(InputError, match="name the columns row,col,depth_m"):
            read_sparse(p)


def test_list_images(tmp_path):
    with pytest.raises(InputError, match="no images"):
        list_images([tmp_path])
    (tmp_path / "x.txt").write_text("hi")
    with pytest.raises(InputError, match="not an image"):
        list_images([tmp_path / "x.txt"])
    _write_bgr(tmp_path / "b.png", np.zeros((2, 2, 3), np.uint8))
    _write_bgr(tmp_path / "a.jpg", np.zeros((2, 2, 3), np.uint8))
    assert [p.name for p in list_images([tmp_path])] == ["a.jpg", "b.png"]


def test_atomic_write_no_partial_and_no_overwrite(tmp_path):
    target = tmp_path / "out.npy"

    def failing(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(target, failing)
    assert list(tmp_path.iterdir()) == []
    save_npy(target, np.ones(3, np.float32))
    with pytest.raises(InputError, match="overwrite"):
        save_npy(target, np.zeros(3, np.float32))
    save_npy(target, np.zeros(3, np.float32), overwrite=True)
    assert np.load(target).sum() == 0


def test_depth_png16_mm(tmp_path):
    d = np.array([[0.0, 1.2344], [np.nan, 70.0]], np.float32)
    save_depth_png16(tmp_path / "d.png", d)
    back = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint16
    np.testing.assert_array_equal(back, [[0, 1234], [0, 65535]])  # mm, saturating


def test_check_contrast_is_the_one_constant_image_check():
    from uwprior.io import check_contrast

    img = np.random.default_rng(0).random((6, 7, 3)).astype(np.float32)
    assert check_contrast(img) is img
    flat_first_row = img.copy()
    flat_first_row[0] = flat_first_row[0, 0]  # only the full scan can tell
    assert check_contrast(flat_first_row) is flat_first_row
    for value, needle in ((0.0, "all black"), (1.0, "saturated"), (0.4, "one colour")):
        with pytest.raises(InputError, match=needle):
            check_contrast(np.full((6, 7, 3), value, np.float32), name="x.png")


def test_is_constant_in_the_images_own_units():
    from uwprior.io import is_constant

    assert is_constant(np.zeros((4, 5, 3), np.float32)) and is_constant(np.full((4, 5, 3), 0.5))
    red = np.zeros((4, 5, 3), np.float32)
    red[..., 0] = 1.0
    assert not is_constant(red)  # one colour that is not grey has a spread
    near = np.full((4, 5, 3), 0.3, np.float32)
    near[0, 0, 0] += 1e-3
    assert not is_constant(near)
    # a decoded 8-bit frame in codes, as predict judges video frames: at most 2 codes apart is constant
    frame = np.full((4, 5, 3), 100, np.uint8)
    frame[0, 0, 0] = 102
    assert is_constant(frame, spread=3) and not is_constant(frame.astype(np.uint16) * 2, spread=3)


def test_pinhole_from_meta_scales_with_pixel_centres():
    from uwprior.io import pinhole_from_meta

    k = {"fx": 100.0, "fy": 90.0, "cx": 79.5, "cy": 59.5, "width": 160, "height": 120}
    assert pinhole_from_meta(k) == (100.0, 90.0, 79.5, 59.5)
    assert pinhole_from_meta(k, (120, 160)) == (100.0, 90.0, 79.5, 59.5)
    fx, fy, cx, cy = pinhole_from_meta(k, (60, 80))  # half size: the centre stays the centre
    assert (fx, fy) == (50.0, 45.0) and (cx, cy) == (39.5, 29.5)
    for bad in (None, [], {"fx": 1}, {**k, "fx": -1.0}, {**k, "cy": float("nan")}, {**k, "fy": "x"}):
        assert pinhole_from_meta(bad, (60, 80)) is None


def _png_bytes(tmp_path):
    img = (np.random.default_rng(0).random((40, 50, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "ok.png"), img)
    return bytearray((tmp_path / "ok.png").read_bytes())


@pytest.mark.parametrize("damage", ["idat_bits", "ihdr_crc", "truncated"])
def test_damaged_png_is_one_error_without_libpng_output(tmp_path, capfd, damage):
    """libpng printed its own "libpng error: ..." line to stderr (below OpenCV's log level) before
    the one error line; the PNG's chunks are now checked first and the error says what is wrong."""
    d = _png_bytes(tmp_path)
    if damage == "idat_bits":
        i = d.index(b"IDAT") + 20
        d[i:i + 30] = bytes(b ^ 0x5A for b in d[i:i + 30])
    elif damage == "ihdr_crc":
        d[16] ^= 0xFF
    else:
        d = d[: len(d) // 2]
    p = tmp_path / "bad.png"
    p.write_bytes(bytes(d))
    capfd.readouterr()
    with pytest.raises(InputError, match="bad.png: not a readable image .*(damaged|truncated)"):
        read_rgb(p)
    assert "libpng" not in capfd.readouterr().err


def test_png_with_a_damaged_ancillary_chunk_still_reads(tmp_path):
    """Only critical chunks (IHDR, PLTE, IDAT, IEND) are refused, as libpng does; a bad CRC in an
    ancillary chunk (text, here) is libpng's warning, not an unreadable image."""
    import zlib

    d = _png_bytes(tmp_path)
    body = b"tEXt" + b"Comment\x00hello"
    chunk = len(body[4:]).to_bytes(4, "big") + body + ((zlib.crc32(body) ^ 1) & 0xFFFFFFFF).to_bytes(4, "big")
    i = d.index(b"IDAT") - 4
    p = tmp_path / "anc.png"
    p.write_bytes(bytes(d[:i]) + chunk + bytes(d[i:]))
    assert read_rgb(p).shape == (40, 50, 3)


def test_json_writer_writes_non_finite_numbers_as_null(tmp_path):
    """Every command's JSON goes through ``json_writer``; it wrote ``NaN`` / ``Infinity`` tokens
    (e.g. a NaN statistic), which strict JSON readers refuse."""
    import json

    from uwprior.io import json_writer

    json_writer({"a": float("nan"), "b": [1.0, np.float32(-np.inf)], "c": "x"})(str(tmp_path / "o.json"))

    def refuse(token):
        raise ValueError(token)

    assert json.loads((tmp_path / "o.json").read_text(), parse_constant=refuse) == {"a": None, "b": [1.0, None], "c": "x"}
