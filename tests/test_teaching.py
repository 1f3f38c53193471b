"""Tests for uwprior.teaching: the lecture figure is written atomically and refuses bad input."""

import numpy as np
import pytest

from uwprior.errors import InputError
from uwprior.io import read_rgb
from uwprior.teaching import extreme_colour, teaching_figure


def test_figure_written(tmp_path):
    rng = np.random.default_rng(0)
    rgb = rng.uniform(0.1, 0.8, (40, 60, 3)).astype(np.float32)
    depth = np.linspace(0.5, 4, 40 * 60, dtype=np.float32).reshape(40, 60)
    out = teaching_figure(rgb, depth, tmp_path / "fig.png", waters=["I", "9C"], distances_m=[1, 5], dpi=40)
    img = read_rgb(out)
    assert img.shape[0] > 100 and img.std() > 0.05
    with pytest.raises(InputError):
        teaching_figure(rgb, depth, tmp_path / "fig.png")  # exists
    with pytest.raises(InputError):
        teaching_figure(rgb, np.zeros((40, 60), np.float32), tmp_path / "b.png")
    with pytest.raises(InputError):
        teaching_figure(rgb, depth[:10], tmp_path / "c.png")
    assert not (tmp_path / "b.png").exists()


def test_extreme_colour():
    J = np.full((30, 30, 3), 0.3, np.float32)
    J[:10] = 0.9
    J[20:] = 0.0
    m = extreme_colour(J, patch=3)
    assert m[:9].all() and m[21:].all() and not m[13:17].any()
