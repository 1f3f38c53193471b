"""uwprior.figures: the evaluation grid stays readable (<= MAX_WIDTH_PX, methods grouped), the
summary chart is written, and ``inspect`` states each prior's Spearman against the ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwprior.evaluation import evaluate, prior_methods
from uwprior.figures import MAX_COLUMNS, MAX_WIDTH_PX, _layout, method_groups
from uwprior.result import DepthResult

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples" / "underwater"


class Rows:
    """Relative depth = image row from the bottom, plus a per-method tilt (cheap, distinct)."""

    def __init__(self, k: float, source: str):
        self.k, self.source = k, source

    def __call__(self, rgb):
        h, w = rgb.shape[:2]
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        return DepthResult((h - yy) + self.k * xx, "relative")


def _many_methods():
    methods = {f"p{i}": Rows(0.1 * i, "prior") for i in range(9)}
    methods.update(prior_methods(["row", "constant"]))
    methods.update({n: Rows(-0.2 * i, "network") for i, n in enumerate(("fused", "rgb", "prior"))})
    methods.update({n: Rows(0.3 * i, "fusion") for i, n in enumerate(("hard-fusion", "soft-fusion"))})
    return methods


def test_layout_groups_and_wraps():
    summary = {m: {"source": fn.source} for m, fn in _many_methods().items()}
    groups = method_groups(summary)
    assert [g for g, _ in groups] == ["priors", "baselines", "networks", "fusion"]
    rows = _layout(groups, MAX_COLUMNS)
    assert all(len(r) <= MAX_COLUMNS for r in rows)
    flat = [item for r in rows for item in r]
    assert flat[:2] == [("input", "RGB"), ("input", "ground truth")]
    assert sorted(n for _, n in flat[2:]) == sorted(summary)
    # each group is contiguous
    labels = [g for g, _ in flat]
    assert all(labels.index(g) + labels.count(g) - 1 == len(labels) - 1 - labels[::-1].index(g) for g in set(labels))
    # a group longer than a row wraps instead of widening the figure
    assert all(len(r) <= 3 for r in _layout([("priors", [f"p{i}" for i in range(7)])], 3))


def test_evaluation_figures_are_readable_size(tmp_path):
    import matplotlib.image as mpimg

    rep = evaluate(SAMPLES, _many_methods(), figure_rows=2, max_images=2)
    paths = rep.write(tmp_path / "r")
    assert [p.name for p in paths][-2:] == ["figure.png", "summary.png"]
    grid = mpimg.imread(tmp_path / "r" / "figure.png")
    summary = mpimg.imread(tmp_path / "r" / "summary.png")
    assert grid.shape[1] <= MAX_WIDTH_PX and summary.shape[1] <= MAX_WIDTH_PX
    # 2 images x 2 panel rows (a 2:1 frame in one row of 17 panels would be ~0.07 as tall as wide)
    assert grid.shape[0] > 0.3 * grid.shape[1]
    assert summary.shape[0] > 200


def test_inspect_states_spearman_per_prior(tmp_path, monkeypatch):
    import matplotlib.axes

    import uwprior
    from uwprior.figures import inspection_figure
    from uwprior.io import read_depth, read_rgb, valid_mask
    from uwprior.metrics import spearman

    rgb = read_rgb(SAMPLES / "rgb" / "0000.png")[::4, ::4]
    gt = read_depth(SAMPLES / "depth" / "0000.tif")[::4, ::4]
    valid = valid_mask(gt)
    results = {m: uwprior.estimate(rgb, m) for m in ("ulad", "udcp")}
    titles = []
    orig = matplotlib.axes.Axes.set_title
    monkeypatch.setattr(matplotlib.axes.Axes, "set_title",
                        lambda self, label, *a, **k: (titles.append(label), orig(self, label, *a, **k))[1])
    inspection_figure(rgb, results, tmp_path / "i.png", gt=gt, valid=valid)
    for m, r in results.items():
        rho = spearman(r.depth[valid], gt[valid])
        assert any(t.startswith(f"{m}:") and f"{rho:+.2f}" in t for t in titles), (m, titles)
    assert (tmp_path / "i.png").stat().st_size > 0


def test_inspect_ad_panel_uses_the_depth_colours_and_says_which_way_is_far(tmp_path, monkeypatch):
    import uwprior
    import uwprior.figures as figures
    from uwprior.figures import inspection_figure
    from uwprior.io import read_depth, read_rgb, valid_mask

    rgb = read_rgb(SAMPLES / "rgb" / "0000.png")[::4, ::4]
    gt = read_depth(SAMPLES / "depth" / "0000.tif")[::4, ::4]
    results = {"ulad": uwprior.estimate(rgb, "ulad")}
    panels = {}
    orig = figures._save

    def grab(fig, *a, **k):
        for ax in fig.axes:
            if ax.get_images() and ax.get_images()[0].colorbar is not None:
                im = ax.get_images()[0]
                panels[ax.get_title()] = (im.get_cmap().name, im.colorbar.ax.get_ylabel())
        return orig(fig, *a, **k)

    monkeypatch.setattr(figures, "_save", grab)
    inspection_figure(rgb, results, tmp_path / "i.png", gt=gt, valid=valid_mask(gt))
    ad = [t for t in panels if t.startswith("AIS: AD")]
    assert len(ad) == 1
    cmap, label = panels[ad[0]]
    # AD is ULAD's relative depth (larger = farther): near = yellow, far = dark blue, like every depth panel
    assert cmap == "viridis_r" and "larger = farther" in label
    depth_like = [t for t in panels if "relative depth" in t or t.startswith("ground truth")]
    assert len(depth_like) == 3 and {panels[t][0] for t in depth_like} == {"viridis_r"}
    # the panels that are not depth say what larger means instead
    others = [t for t in panels if t.startswith("AIS:") and t not in ad]
    assert len(others) == 2 and all("larger =" in panels[t][1] for t in others)


def test_inspect_beta_check_without_ulad_uses_the_figures_patch(monkeypatch, tmp_path):
    """Without --depth and without ulad among the methods, the beta check's ULAD depth was computed
    at patch 15 whatever --patch said (the AIS panel beside it used --patch)."""
    import uwprior
    import uwprior.figures as figures
    from uwprior.io import read_rgb

    rgb = read_rgb(SAMPLES / "rgb" / "0000.png")[::4, ::4]
    seen = []
    orig = uwprior.estimate
    monkeypatch.setattr(uwprior, "estimate", lambda img, m, **kw: (seen.append((m, kw.get("patch"))), orig(img, m, **kw))[1])
    figures.inspection_figure(rgb, {"udcp": orig(rgb, "udcp", patch=7)}, tmp_path / "i.png", patch=7)
    assert ("ulad", 7) in seen, seen
