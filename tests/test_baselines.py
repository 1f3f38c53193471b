"""Row and constant baselines: values, result type, and the row cue on a rendered seabed."""

from __future__ import annotations

import numpy as np
import pytest

from uwprior import PriorResult
from uwprior.baselines import BASELINES, constant, estimate_baseline, image_row
from uwprior.errors import InputError
from uwprior.metrics import evaluate_depth


def test_image_row_values():
    res = image_row(np.zeros((5, 7, 3), np.float32))
    assert isinstance(res, PriorResult) and res.method == "row"
    assert res.depth.dtype == np.float32 and res.depth.shape == (5, 7)
    np.testing.assert_array_equal(res.depth[:, 3], [4, 3, 2, 1, 0])  # top row farthest
    assert (res.depth == res.depth[:, :1]).all()


def test_constant_values():
    res = constant(np.zeros((4, 6, 3), np.uint8), value=2.5)
    assert res.method == "constant" and res.depth.dtype == np.float32
    assert (res.depth == 2.5).all() and res.depth.shape == (4, 6)


def test_row_baseline_ranks_a_rendered_seabed(ocean_scene):
    image, depth, _ = ocean_scene  # conftest: far at the top, like a seabed
    res = evaluate_depth(image_row(image).depth, depth, align="lstsq")
    assert res["spearman"] > 0.9
    flat = evaluate_depth(constant(image).depth, depth, align="lstsq")
    assert flat["spearman"] == 0.0 and flat["abs_rel"] > res["abs_rel"]


def test_registry_and_errors():
    assert set(BASELINES) == {"row", "constant"}
    img = np.zeros((3, 3, 3), np.float32)
    assert estimate_baseline(img, "row").method == "row"
    with pytest.raises(InputError, match="unknown baseline"):
        estimate_baseline(img, "nope")
    with pytest.raises(InputError):
        image_row(np.zeros((3, 3), np.float32))  # gray refused like every prior


def test_row_agreement():
    from uwprior.baselines import row_agreement

    h, w = 30, 20
    up = np.broadcast_to(np.arange(h, 0, -1, dtype=float)[:, None], (h, w))  # farther higher up
    assert row_agreement(up) == pytest.approx(1.0)
    assert row_agreement(up[::-1]) == pytest.approx(-1.0)
    assert row_agreement(np.ones((h, w))) == 0.0  # constant: no agreement, not NaN
    cols = np.broadcast_to(np.arange(w, dtype=float)[None, :], (h, w))
    assert abs(row_agreement(cols)) < 1e-9  # depth along the columns only: unrelated to the row
    # valid pixels only: a map that follows the row in its upper half and is 0 (invalid) below
    d = up.copy()
    d[h // 2:] = 0.0
    assert row_agreement(d, valid=d > 0) == pytest.approx(1.0)
    assert row_agreement(up, max_pixels=50) == pytest.approx(1.0)
    with pytest.raises(InputError):
        row_agreement(np.zeros(5))
