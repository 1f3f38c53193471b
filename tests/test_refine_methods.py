"""Tests for the ``uwdepth evaluate`` hook uwdepth.refine.methods (shipped checkpoints)."""

import numpy as np

from uwprior.io import read_rgb
from uwdepth.refine.methods import evaluation_methods

from conftest import SAMPLES


def test_hook_methods_return_relative_depth():
    methods = evaluation_methods()
    assert {"fused", "hard-fusion", "soft-fusion"} <= set(methods)
    rgb = read_rgb(SAMPLES / "underwater" / "rgb" / "0000.png")[::2, ::2]
    for name, fn in methods.items():
        res = fn(rgb)
        depth = res.depth
        assert res.kind == "relative", name
        assert depth.shape == rgb.shape[:2] and depth.dtype == np.float32, name
        assert np.all(np.isfinite(depth)), name


def test_fusion_method_reports_its_rule():
    from uwdepth.refine.fusion import DEFAULT_CUE
    from uwdepth.refine.methods import FUSION_PRIOR

    methods = evaluation_methods(fuse_prior="udcp")
    assert methods["hard-fusion"].source == "fusion" and methods["fused"].source == "network"
    rgb = read_rgb(SAMPLES / "underwater" / "rgb" / "0000.png")[::4, ::4]
    info = methods["hard-fusion"](rgb).info
    assert info["prior"] == "udcp" and info["cue"] == DEFAULT_CUE and 0.0 <= info["prior_fraction"] <= 1.0
    assert evaluation_methods()["soft-fusion"].prior == FUSION_PRIOR
