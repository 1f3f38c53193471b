"""Property-based fuzzing (Hypothesis) of the readers and the command-line argument validators
(issue 14, item 11): random bytes, truncated and bit-flipped files, odd dtypes and shapes give a
valid result or :class:`InputError`, never another exception.

Example counts are modest (the whole file runs in a few seconds); for a deeper search set
``UWDEPTH_FUZZ_EXAMPLES=2000``. Hypothesis keeps failing examples in ``.hypothesis/`` and replays
them first.
"""

import argparse
import io
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from uwdepth.cli import _args  # noqa: E402
from uwdepth.cli.main import build_parser  # noqa: E402
from uwprior.errors import InputError  # noqa: E402
from uwprior.io import IMAGE_EXTS, as_float_rgb, open_dataset, read_depth, read_rgb, read_sparse  # noqa: E402

FUZZ = settings(max_examples=int(os.environ.get("UWDEPTH_FUZZ_EXAMPLES", "40")), deadline=None, suppress_health_check=[HealthCheck.too_slow])

DTYPES = st.sampled_from([np.uint8, np.uint16, np.int8, np.int16, np.int32, np.int64, np.float16,
                          np.float32, np.float64, np.bool_, np.complex64])
SHAPES = st.one_of(hnp.array_shapes(min_dims=0, max_dims=4, min_side=0, max_side=6),
                   st.tuples(st.integers(1, 12), st.integers(1, 12), st.sampled_from([1, 2, 3, 4, 5])))
ARRAYS = st.builds(lambda dt, shape, seed: _random_array(dt, shape, seed), DTYPES, SHAPES,
                   st.integers(0, 2**16))


def _random_array(dtype, shape, seed):
    rng = np.random.default_rng(seed)
    if np.issubdtype(dtype, np.floating):
        a = rng.normal(0.5, 1.0, shape)
        a.ravel()[: a.size // 7] = rng.choice([np.nan, np.inf, -1.0, 0.0, 1.0])
        return a.astype(dtype)
    if dtype is np.bool_:
        return rng.random(shape) > 0.5
    if dtype is np.complex64:
        return (rng.random(shape) + 1j).astype(dtype)
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, shape, dtype=dtype, endpoint=True)


def _valid_rgb(x):
    assert x.dtype == np.float32 and x.ndim == 3 and x.shape[2] == 3
    assert np.isfinite(x).all() and x.min() >= 0 and x.max() <= 1


def _valid_depth(d):
    assert d.dtype == np.float32 and d.ndim == 2 and d.size > 0
    assert np.isfinite(d).all() and (d >= 0).all()


def _encoded(arr, ext):
    """Bytes of a real file of ``arr`` in format ``ext`` (to truncate or corrupt)."""
    if ext in (".tif", ".tiff"):
        buf = io.BytesIO()
        tifffile.imwrite(buf, arr)
        return buf.getvalue()
    ok, buf = cv2.imencode(ext, arr)
    assert ok
    return buf.tobytes()


def _try(fn, check):
    try:
        result = fn()
    except InputError:
        return
    check(result)


def _read_both(data: bytes, ext: str) -> None:
    """Write ``data`` as ``x<ext>`` and read it both as an image and as a depth map."""
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"x{ext}"
        p.write_bytes(data)
        _try(lambda: read_rgb(p, gray="replicate"), _valid_rgb)
        _try(lambda: read_depth(p, scale=1000), _valid_depth)


@FUZZ
@given(data=st.binary(max_size=2048), ext=st.sampled_from(IMAGE_EXTS + (".npy",)))
def test_random_bytes(data, ext):
    _read_both(data, ext)


@FUZZ
@given(seed=st.integers(0, 2**16), ext=st.sampled_from([".png", ".jpg", ".tif", ".bmp", ".webp"]),
       cut=st.floats(0.0, 1.0), flips=st.integers(0, 8), depth16=st.booleans())
def test_truncated_and_corrupted_files(seed, ext, cut, flips, depth16):
    rng = np.random.default_rng(seed)
    arr = (rng.integers(0, 65535, (24, 20), dtype=np.uint16) if depth16 and ext in (".png", ".tif")
           else rng.integers(0, 255, (24, 20, 3), dtype=np.uint8))
    data = bytearray(_encoded(arr, ext))
    for i in rng.integers(0, len(data), flips):
        data[i] ^= 0xFF
    _read_both(bytes(data[: max(1, int(len(data) * cut))]), ext)


@pytest.mark.filterwarnings("ignore:.*zero-size array:UserWarning")  # tifffile, writing the input
@FUZZ
@given(arr=ARRAYS, fmt=st.sampled_from([".npy", ".tif"]), scale=st.sampled_from([None, 1000, 0, -1]))
def test_odd_dtypes_and_shapes_in_files(arr, fmt, scale):
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / f"x{fmt}"
        try:
            if fmt == ".npy":
                np.save(p, arr)
            else:
                tifffile.imwrite(p, arr, photometric="minisblack")
        except Exception:  # tifffile cannot write every dtype/shape: nothing to read then
            return
        _try(lambda: read_depth(p, scale=scale), _valid_depth)
        if fmt == ".tif":
            _try(lambda: read_rgb(p, gray="replicate"), _valid_rgb)


@FUZZ
@given(arr=ARRAYS, gray=st.sampled_from(["error", "replicate"]))
def test_as_float_rgb_odd_arrays(arr, gray):
    _try(lambda: as_float_rgb(arr, gray=gray), _valid_rgb)


def _valid_sparse(a):
    assert a.dtype == np.float64 and a.ndim == 2 and a.shape[1] == 3 and len(a) > 0
    assert np.isfinite(a).all() and (a[:, 2] > 0).all()


CSV_CELLS = st.sampled_from(["1", "2.5", "-3", "nan", "inf", "", "x", "1e400", " 4 ", "0"])


@FUZZ
@given(rows=st.lists(st.lists(CSV_CELLS, min_size=0, max_size=5), max_size=6),
       header=st.booleans(), junk=st.binary(max_size=64))
def test_sparse_csv(rows, header, junk):
    text = ("row,col,depth_m\n" if header else "") + "\n".join(",".join(r) for r in rows)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "s.csv"
        p.write_text(text)
        _try(lambda: read_sparse(p), _valid_sparse)
        p.write_bytes(text.encode() + junk)
        _try(lambda: read_sparse(p), _valid_sparse)


META = st.one_of(st.binary(max_size=40),
                 st.builds(lambda v: ('{"depth_scale": %s}' % v).encode(),
                           st.sampled_from(["1000", "0", "-5", '"mm"', "null", "[1]", "1e999", "true"])),
                 st.sampled_from([b"[]", b"3", b'"x"', b"{}", b"\xff\xfe"]))


@FUZZ
@given(meta=META, rgb=st.binary(max_size=200), depth=ARRAYS, with_sparse=st.booleans(),
       valid_rgb=st.booleans())
def test_dataset_folder(meta, rgb, depth, with_sparse, valid_rgb):
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        (root / "rgb").mkdir()
        (root / "depth").mkdir()
        (root / "dataset.json").write_bytes(meta)
        if valid_rgb:
            cv2.imwrite(str(root / "rgb" / "a.png"), np.full((5, 6, 3), 90, np.uint8))
        else:
            (root / "rgb" / "a.png").write_bytes(rgb)
        np.save(root / "depth" / "a.npy", depth)
        if with_sparse:
            (root / "sparse").mkdir()
            (root / "sparse" / "a.csv").write_bytes(rgb)
        try:
            ds = open_dataset(root)
            for s in ds:
                _valid_rgb(s.rgb)
                _valid_depth(s.depth)
                assert s.depth.shape == s.rgb.shape[:2]
        except InputError:
            pass


VALIDATORS = [_args.positive_int, _args.nonneg_int, _args.positive_float, _args.nonneg_float,
              _args.finite_float]


@FUZZ
@given(text=st.one_of(st.text(max_size=12), st.from_regex(r"-?[0-9]{0,4}(\.[0-9]*)?(e-?[0-9]{1,3})?",
                                                         fullmatch=True),
                      st.sampled_from(["nan", "inf", "-inf", "0", "-0", "1e999", "0x10", "1_000"])))
def test_argument_validators(text):
    for fn in VALIDATORS:
        try:
            v = fn(text)
        except argparse.ArgumentTypeError:
            continue
        assert np.isfinite(v)
        if fn in (_args.positive_int, _args.positive_float):
            assert v > 0
        if fn in (_args.nonneg_int, _args.nonneg_float):
            assert v >= 0


OPTIONS = {"train": ["--lr", "--weight-decay", "--workers", "--epochs", "--batch", "--steps-per-epoch",
                     "--threads", "--warmup", "--val-max"],
           "predict": ["--threads", "--vmin", "--vmax", "--ply-stride"],
           "prior": ["--workers", "--patch"],
           "train-ssl": ["--save-every", "--steps", "--batch-size", "--lr", "--stride", "--threads"]}
REQUIRED = {"train": ["--data", "d", "--out", "o"], "predict": ["x.png"], "prior": ["x.png", "--out", "o"],
            "train-ssl": ["--frames", "f", "--out", "o"]}


@FUZZ
@given(cmd=st.sampled_from(sorted(OPTIONS)), data=st.data(),
       value=st.one_of(st.text(max_size=8), st.integers(-5, 5).map(str), st.sampled_from(["nan", "-1e-9"])))
def test_parser_refuses_with_exit_2(cmd, data, value):
    opt = data.draw(st.sampled_from(OPTIONS[cmd]))
    if value.startswith("-") and not value[1:2].isdigit():
        value = " " + value  # argparse would read it as another option
    try:
        build_parser().parse_args([cmd, *REQUIRED[cmd], f"{opt}={value}"])
    except SystemExit as exc:
        assert exc.code == 2


def test_every_prior_clips_values_just_outside_the_unit_range_as_estimate_does():
    """Float images up to 1e-3 outside [0, 1] (rounding) are accepted; each prior called directly
    gives the map of the clipped image, as uwprior.estimate (through as_float_rgb) does."""
    import uwprior
    from uwprior import get_method

    rng = np.random.default_rng(5)
    img = rng.uniform(0.0, 1.0, (40, 48, 3)).astype(np.float32)
    img[0, 0] = [1.0009, -0.0009, 0.5]
    clipped = np.clip(img, 0.0, 1.0)
    for m in uwprior.METHODS:
        a = get_method(m)(img).depth
        b = get_method(m)(clipped).depth
        np.testing.assert_array_equal(a, b, err_msg=m)
