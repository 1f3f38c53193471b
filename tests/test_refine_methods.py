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
        if getattr(fn, "uses_sparse", False):   # completion: metric, from sparse ranges (below)
            continue
        res = fn(rgb)
        depth = res.depth
        assert res.kind == "relative", name
        assert depth.shape == rgb.shape[:2] and depth.dtype == np.float32, name
        assert np.all(np.isfinite(depth)), name


def test_sparse_hook_methods_return_metric_depth():
    from uwprior.io import read_sparse

    from uwdepth.refine.methods import sparse_methods

    methods = sparse_methods()
    assert {"sparse-spline", "sparse-interp", "sparse-local", "sparse-affine"} <= set(methods)
    rgb = read_rgb(SAMPLES / "underwater" / "rgb" / "0000.png")
    pts = read_sparse(SAMPLES / "underwater" / "sparse" / "0000.csv")
    for name, fn in methods.items():
        res = fn(rgb, pts)
        assert res.kind == "metric" and res.depth.shape == rgb.shape[:2], name
        assert np.all(np.isfinite(res.depth)) and res.depth.min() > 0, name


def test_fusion_method_reports_its_rule():
    from uwdepth.refine.fusion import DEFAULT_CUE
    from uwdepth.refine.methods import FUSION_PRIOR

    methods = evaluation_methods(fuse_prior="udcp")
    assert methods["hard-fusion"].source == "fusion" and methods["fused"].source == "network"
    rgb = read_rgb(SAMPLES / "underwater" / "rgb" / "0000.png")[::4, ::4]
    info = methods["hard-fusion"](rgb).info
    assert info["prior"] == "udcp" and info["cue"] == DEFAULT_CUE and 0.0 <= info["prior_fraction"] <= 1.0
    assert evaluation_methods()["soft-fusion"].prior == FUSION_PRIOR
