"""The priors and background-light estimators in other water, with far towards a side of the frame.

Every other prior test renders one water colour (``prior_scenes.B_WATER``) with far at the top, so
an estimator that returned that colour, or took depth from the image row, could pass them. Here the
same scenes are rendered (I = J t + B (1 - t), t_c = exp(-beta_c d)) in a green coastal and a dim
blue water, with depth increasing across the columns: the image row says nothing about depth
(Spearman 0) and the first rows are a mix of near and far. Only the estimators whose assumption holds
in such water are held to it; MIP, ULAP and DCP, whose assumptions fail here, are not.
"""

from __future__ import annotations

import numpy as np
import pytest
from prior_scenes import B_WATER, SHAPE, depth_map, radiance, spearman

from uwprior import background as bg
from uwprior.attenuation import far_pixels
from uwprior.formation import render
from uwprior.priors import dark, gdcp, ibla, ulad

#: (beta in 1/m, B), red attenuated most in both
WATERS = {"green": ((0.8, 0.35, 0.6), (0.10, 0.55, 0.35)),
          "dim_blue": ((1.0, 0.5, 0.3), (0.03, 0.25, 0.50))}


def side_scene(kind: str, water: str, seed: int = 0):
    beta, B = WATERS[water]
    d = np.ascontiguousarray(np.rot90(depth_map(SHAPE[::-1], seed), 1))  # far towards one side
    img = render(radiance(kind, SHAPE, seed + 1, B), d, beta, B)
    noise = 0.002 * np.random.default_rng(seed + 2).standard_normal(img.shape)
    return np.clip(img + noise, 0.0, 1.0).astype(np.float32), d, np.asarray(B, np.float32)


def _b_close(est, B, atol=0.02):
    np.testing.assert_allclose(est, B, atol=atol)


@pytest.mark.parametrize("water", list(WATERS))
def test_the_shortcuts_fail_on_these_scenes(water):
    img, d, B = side_scene("dark", water)
    rows = np.mgrid[0:SHAPE[0], 0:SHAPE[1]][0]
    assert abs(spearman(-rows.astype(float), d)) < 0.1
    assert np.abs(img[:3].reshape(-1, 3).mean(0) - B).max() > 0.025   # "B = the top rows"
    assert np.abs(np.asarray(B_WATER) - B).max() > 0.2                  # "B = the usual water"


@pytest.mark.parametrize("water", list(WATERS))
@pytest.mark.parametrize("kind", ["dark", "grey"])
def test_gdcp_ibla_ulad_rank_depth_in_other_water(water, kind):
    img, d, B = side_scene(kind, water)
    g = gdcp.gdcp(img)
    assert spearman(g.depth, d) >= 0.95
    _b_close(g.background, B)
    assert spearman(ibla.ibla(img).depth, d) >= 0.95
    assert spearman(ulad.ulad(img).depth, d) >= 0.8
    _b_close(bg.quadtree(img), B)
    _b_close(far_pixels(img, d), B)


@pytest.mark.parametrize("water", list(WATERS))
def test_udcp_and_dark_pixels_find_other_water(water):
    img, d, B = side_scene("dark", water)
    u = dark.udcp(img)
    assert spearman(u.depth, d) >= 0.95
    _b_close(u.background, B)
    _b_close(ibla.ibla(img).background, B)
    _b_close(bg.dark_channel_top(img, channels=(1, 2)), B)
