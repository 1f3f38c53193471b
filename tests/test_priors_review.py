"""Review of the physics priors and of ``uwdepth prior`` / ``uwdepth inspect``: each test failed on
the code before its fix.

* ``--patch`` even: accepted by argparse, then refused once per image (N error lines for a
  folder of N images); now refused by argparse, one line, before any work.
* ``prior --gray replicate``: the JSON did not say that the replicated gray image carries no
  attenuation cue (``predict`` does, and the README says the output's JSON says so).
* ``beta_ratio_maps`` (ULAD-Depth Eq. 8) and ULAP's ``nearest_point`` read outside their arrays
  (Numba kernels without bounds checks) for an out-of-range pixel index or a background light of
  fewer than 3 values, returning finite garbage; now :class:`InputError`.
* a NaN, inf or None patch raised ValueError / OverflowError / TypeError instead of the priors'
  :class:`InputError`.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from prior_scenes import B_WATER, scene

import uwprior
from uwdepth.cli.main import main
from uwprior.attenuation import beta_ratio_maps
from uwprior.errors import InputError
from uwprior.priors.ulap import nearest_point


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line(rc, err, needle):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert rc == 2 and "Traceback" not in err
    assert len(lines) == 1 and needle in lines[0], err


def _write_scene(path, kind="dark"):
    img, _, _ = scene(kind)
    cv2.imwrite(str(path), (img[..., ::-1] * 255).round().astype(np.uint8))
    return img


@pytest.mark.parametrize("value", ["4", "16", "0", "-3", "abc"])
def test_prior_refuses_an_even_or_non_positive_patch_once_before_any_work(tmp_path, capsys, value):
    src = tmp_path / "in"
    src.mkdir()
    for name in ("a.png", "b.png", "c.png"):
        _write_scene(src / name)
    out = tmp_path / "out"
    rc, _, err = _cli(capsys, "prior", src, "--method", "udcp", "--patch", value, "--out", out)
    _one_line(rc, err, "--patch")
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("value", ["4", "0"])
def test_inspect_names_the_patch_option_for_an_even_or_zero_patch(tmp_path, capsys, value):
    _write_scene(tmp_path / "a.png")
    rc, _, err = _cli(capsys, "inspect", tmp_path / "a.png", "--patch", value, "--out", tmp_path / "f.png")
    _one_line(rc, err, "--patch")
    assert not (tmp_path / "f.png").exists()


def test_prior_json_says_a_replicated_gray_image_has_no_attenuation_cue(tmp_path, capsys):
    img = _write_scene(tmp_path / "c.png")
    cv2.imwrite(str(tmp_path / "g.png"), (img[..., 1] * 255).round().astype(np.uint8))
    rc, _, err = _cli(capsys, "prior", tmp_path / "g.png", "--gray", "replicate", "--method", "ulad",
                      "--out", tmp_path / "o")
    assert rc == 0, err
    meta = json.loads((tmp_path / "o" / "g_ulad.json").read_text())
    assert meta["input"] == str((tmp_path / "g.png").absolute())  # the path is kept
    assert "no attenuation cue" in meta["input_note"]
    assert "near = yellow, far = dark blue" in meta["png"]
    # a colour image under --gray replicate: no note
    rc, _, err = _cli(capsys, "prior", tmp_path / "c.png", "--gray", "replicate", "--method", "ulad",
                      "--out", tmp_path / "o")
    assert rc == 0, err
    assert "input_note" not in json.loads((tmp_path / "o" / "c_ulad.json").read_text())


def test_beta_ratio_maps_refuses_indices_outside_the_image_and_a_short_background():
    img, _, B = scene("dark")
    n = img.shape[0] * img.shape[1]
    with pytest.raises(InputError, match="indices"):
        beta_ratio_maps(img, B, index=np.array([0, n]))
    with pytest.raises(InputError, match="indices"):
        beta_ratio_maps(img, B, index=np.array([-1]))
    with pytest.raises(InputError, match="background"):
        beta_ratio_maps(img, B[:2])
    with pytest.raises(InputError, match="background"):
        beta_ratio_maps(img, [np.nan, 0.7, 0.8])
    # in-range indices, any shape, are the flat pixels they name
    idx = np.array([[3, 5], [7, n - 1]])
    np.testing.assert_array_equal(beta_ratio_maps(img, B, index=idx),
                                  beta_ratio_maps(img, B)[idx.ravel()])


def test_nearest_point_refuses_a_short_background():
    img, _, _ = scene("dark")
    with pytest.raises(InputError):
        nearest_point(img, np.asarray(B_WATER)[:2])
    assert 0.0 <= nearest_point(img, B_WATER) <= 1.0


@pytest.mark.parametrize("patch", [float("nan"), float("inf"), None])
@pytest.mark.parametrize("method", ["dcp", "udcp", "mip", "ulap", "ibla", "gdcp", "ulad", "ais"])
def test_a_patch_that_is_not_a_number_is_an_input_error(method, patch):
    if method == "ulap" and patch is None:
        pytest.skip("ULAP does not use its patch; None means no size check, as for rmi")
    img, _, _ = scene("dark")
    with pytest.raises(InputError, match="patch must be a positive odd integer"):
        uwprior.estimate(img, method, patch=patch)


def test_rmi_records_no_patch_since_it_uses_none():
    """RMI is per pixel: its params said patch 15 (the default it ignores), now None."""
    import uwprior

    img = np.random.default_rng(3).random((20, 24, 3)).astype(np.float32)
    assert uwprior.estimate(img, "rmi").params["patch"] is None
    assert uwprior.estimate(img, "rmi", patch=7).params["patch"] is None


@pytest.mark.parametrize("patch", [float("nan"), float("inf"), None, 3.5, True, 4, 0])
def test_gdcp_transmission_filter_refuses_a_bad_patch_as_input_error(patch):
    """GDCP's median filter cast the patch with int() first: NaN gave ValueError, inf
    OverflowError, None TypeError. It shares the priors' one patch check now."""
    from uwprior.errors import InputError
    from uwprior.priors.gdcp import transmission_filter

    raw = np.random.default_rng(0).random((20, 20)).astype(np.float32)
    with pytest.raises(InputError, match="positive odd integer"):
        transmission_filter(raw, patch)
