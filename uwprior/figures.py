"""Figures for people looking at results: the evaluation grid and the one-image inspection figure.

(The teaching figures of the formation model, :func:`uwprior.teaching.teaching_figure` and
:func:`uwprior.teaching.restoration_panel`, are in the module beside this one.)
Colour convention everywhere: near = yellow, far = dark blue (``viridis_r``), invalid = black.
matplotlib is imported inside each function (Agg backend), so importing this module is cheap.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Colour range of an evaluation-grid row: these percentiles of the row's valid ground truth.
FIGURE_PERCENTILES = (2.0, 98.0)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return matplotlib, plt


def _save(fig, path, plt, *, dpi: int, overwrite: bool) -> Path:
    from .io import atomic_write

    try:
        return atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi), overwrite=overwrite)
    finally:
        plt.close(fig)


#: Widest figure in pixels (readable at 100 % on a laptop screen).
MAX_WIDTH_PX = 2400
#: Most panels in one row of the evaluation grid (groups wrap beyond it).
MAX_COLUMNS = 9
#: Method groups of the figures, in this order, by the method's ``source``; labels as shown.
GROUPS = (("prior", "priors"), ("baseline", "baselines"), ("network", "networks"), ("fusion", "fusion"),
          ("completion", "sparse completion"))
_DPI = 100
_PANEL_IN = 2.45    # panel width in inches at _DPI: MAX_COLUMNS panels + colour bar < MAX_WIDTH_PX
_GROUP_COLOURS = {"prior": "tab:blue", "baseline": "tab:gray", "network": "tab:green", "fusion": "tab:red",
                  "completion": "tab:purple"}


def method_groups(methods: dict) -> list:
    """``[(label, [method, ...]), ...]``: the report's methods grouped by source (:data:`GROUPS`,
    then anything else as "other"), each group in the report's order; empty groups left out."""
    known = dict(GROUPS)
    out = [(label, [m for m, r in methods.items() if r.get("source") == src]) for src, label in GROUPS]
    out.append(("other", [m for m, r in methods.items() if r.get("source") not in known]))
    return [(label, ms) for label, ms in out if ms]


def _layout(groups: list, ncol: int) -> list:
    """Panel rows for one image: ``[[(group label, name), ...], ...]``. The first row holds RGB and
    ground truth; groups follow, the small ones first (networks, fusion, baselines, then priors);
    each group goes on the current row if it fits there, else starts a new one; a group longer
    than ``ncol`` wraps."""
    order = {"networks": 0, "fusion": 1, "sparse completion": 2, "baselines": 3, "priors": 4}
    rows = [[("input", "RGB"), ("input", "ground truth")]]
    for label, names in sorted(groups, key=lambda g: order.get(g[0], 4)):
        items = [(label, n) for n in names]
        if len(rows[-1]) + len(items) > ncol:
            rows.append([])
        while items:
            room = ncol - len(rows[-1])
            rows[-1] += items[:room]
            items = items[room:]
            if items:
                rows.append([])
    return rows


def evaluation_figure(report, path, *, overwrite: bool = False) -> Path:
    """One block per figure image: RGB, ground truth and each method's aligned depth (metres).

    Methods are grouped (priors / baselines / networks / fusion, :func:`method_groups`), each
    panel titled with the method and its abs_rel on that image, wrapped to at most
    :data:`MAX_COLUMNS` panels (the figure is <= :data:`MAX_WIDTH_PX` pixels wide). One colour
    range per image: the ground truth's 2-98th percentile. ``report``: a
    :class:`uwprior.evaluation.Report` with ``figure_rows``.
    """
    matplotlib, plt = _pyplot()
    rows, summary = report.figure_rows, report.methods
    groups = method_groups(summary)
    layout = _layout(groups, MAX_COLUMNS)
    ncol = max(len(r) for r in layout)
    h0, w0 = rows[0]["figure"]["gt"].shape
    panel_h = _PANEL_IN * h0 / w0 + 0.45  # + title
    nrow = len(rows) * len(layout)
    fig_w = min(_PANEL_IN * ncol + 1.2, MAX_WIDTH_PX / _DPI)
    fig = plt.figure(figsize=(fig_w, panel_h * nrow + 0.7), constrained_layout=True)
    subfigs = np.atleast_1d(fig.subfigures(len(rows), 1, hspace=0.02))
    cmap = matplotlib.colormaps["viridis_r"].with_extremes(bad="black")
    for sf, r in zip(subfigs, rows):
        fig_data = r["figure"]
        gt = fig_data["gt"].astype(np.float64)
        valid = np.isfinite(gt) & (gt > 0)
        vmin, vmax = np.percentile(gt[valid], FIGURE_PERCENTILES)
        vmax = max(vmax, vmin + 1e-6)
        axes = sf.subplots(len(layout), ncol, squeeze=False)
        im = None
        for i, prow in enumerate(layout):
            for j in range(ncol):
                ax = axes[i, j]
                ax.set_xticks([])
                ax.set_yticks([])
                if j >= len(prow):
                    ax.axis("off")
                    continue
                group, name = prow[j]
                if name == "RGB":
                    ax.imshow(fig_data["rgb"])
                    ax.set_title(f"{r['stem']}: RGB", fontsize=11)
                elif name == "ground truth":
                    im = ax.imshow(np.ma.masked_where(~valid, gt), cmap=cmap, vmin=vmin, vmax=vmax)
                    ax.set_title("ground truth (m)", fontsize=11)
                else:
                    src = summary[name].get("source")
                    ax.imshow(fig_data["methods"][name], cmap=cmap, vmin=vmin, vmax=vmax)
                    ax.set_title(f"{name}  {r['methods'][name]['abs_rel']:.3f}", fontsize=11,
                                 color=_GROUP_COLOURS.get(src, "black"))
                if j == 0 or prow[j - 1][0] != group:
                    ax.set_ylabel(group, fontsize=11, color=_GROUP_COLOURS.get(
                        next((s for s, lab in GROUPS if lab == group), ""), "black"))
        sf.colorbar(im, ax=axes[:, -1], fraction=0.6, aspect=25, pad=0.02).set_label("depth (m)", fontsize=10)
    fig.suptitle(f"{report.dataset}: aligned depth ({', '.join(sorted({r['align'] for r in summary.values()}))}); "
                 "panel title = method and its abs_rel on this image; colour range per image = ground truth "
                 f"{FIGURE_PERCENTILES[0]:g}-{FIGURE_PERCENTILES[1]:g}th percentile; invalid ground truth black",
                 fontsize=11)
    return _save(fig, path, plt, dpi=_DPI, overwrite=overwrite)


def summary_figure(report, path, *, overwrite: bool = False) -> Path:
    """Per method: mean abs_rel and mean Spearman as horizontal bars with every image's value as a
    dot and the per-image range as a line, sorted by mean abs_rel (best at the top); colour = group
    (:data:`GROUPS`), baselines hatched, the best baseline's value a dashed line.

    ``report``: a :class:`uwprior.evaluation.Report`.
    """
    _, plt = _pyplot()
    summary = report.methods
    names = sorted(summary, key=lambda m: summary[m]["mean"]["abs_rel"])
    n = len(names)
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 1.2 + 0.36 * n), sharey=True, constrained_layout=True)
    y = np.arange(n)
    for ax, metric, label in ((axes[0], "abs_rel", "abs_rel (lower is better)"),
                              (axes[1], "spearman", "Spearman ρ vs ground truth (higher is better)")):
        for k, m in enumerate(names):
            r = summary[m]
            src = r.get("source")
            per = np.array([row[metric] for row in r["images"]], np.float64)
            ax.barh(k, r["mean"][metric], color=_GROUP_COLOURS.get(src, "tab:purple"), alpha=0.55,
                    hatch="//" if src == "baseline" else None, edgecolor="black", linewidth=0.5)
            fin = per[np.isfinite(per)]
            if fin.size:
                ax.plot([fin.min(), fin.max()], [k, k], color="black", linewidth=1)
                ax.plot(fin, np.full(fin.size, k), "o", color="black", markersize=3)
            right = max(r["mean"][metric], float(fin.max()) if fin.size else -np.inf, 0.0)
            ax.text(right, k, f"  {r['mean'][metric]:.3f}", va="center", ha="left", fontsize=9)
        base = [summary[m]["mean"][metric] for m in names if summary[m].get("source") == "baseline"]
        if base:
            best = min(base) if metric == "abs_rel" else max(base)
            ax.axvline(best, color="black", linestyle="--", linewidth=1)
        lo, hi = ax.get_xlim()
        ax.set_xlim(lo, hi + 0.12 * (hi - lo))  # room for the value labels
        ax.set_xlabel(label, fontsize=11)
        ax.grid(axis="x", alpha=0.3)
        if metric == "spearman":
            ax.axvline(0.0, color="black", linewidth=0.8)
    axes[0].set_yticks(y, [f"{m} (baseline)" if summary[m].get("source") == "baseline" else m for m in names],
                       fontsize=10)
    axes[0].invert_yaxis()
    shown = [(s, lab) for s, lab in GROUPS if any(r.get("source") == s for r in report.methods.values())]
    handles = [plt.Rectangle((0, 0), 1, 1, facecolor=_GROUP_COLOURS[s], alpha=0.55, edgecolor="black",
                             linewidth=0.5, hatch="//" if s == "baseline" else None) for s, _ in shown]
    fig.legend(handles, [lab for _, lab in shown], loc="outside upper right", ncol=len(shown), fontsize=9)
    aligns = sorted({str(r.get("align")) for r in summary.values()})
    fig.suptitle(f"{report.dataset}, {report.n_images} images, alignment {' / '.join(aligns)}: bar = mean over "
                 "images, dots = each image, dashed = best baseline", fontsize=11, x=0.02, ha="left")
    return _save(fig, path, plt, dpi=_DPI, overwrite=overwrite)


def inspection_figure(rgb: np.ndarray, results: dict, path, *, gt: np.ndarray | None = None,
                      valid: np.ndarray | None = None, patch: int = 15, title: str = "",
                      overwrite: bool = False) -> dict:
    """One figure for one image: the image with the background-light pixels (the legend in a panel
    of its own beside it), every prior's relative depth (titled with its Spearman rank correlation
    against ``gt`` on the ``valid`` pixels when ``gt`` is given), the three AIS channels, the
    beta-ratio check (ULAD-Depth Eq. 6-8) at the dark pixels, and the ground truth when given.

    ``results``: ``{method: PriorResult}``. The check uses ``gt`` when given, else the ULAD AD
    depth. Returns ``{"violation_fraction", "check_source", "depth_agreement"}``.
    """
    import uwprior

    from .attenuation import FAR_FRACTION, beta_check
    from .background import top_fraction
    from .priors.ulad import ais
    from .viz import depth_range

    _, plt = _pyplot()
    aismap = ais(rgb, patch=patch)
    if gt is not None:
        check_depth, check_src = gt, "ground-truth depth"
    else:
        # the figure's own patch, as the AIS panel beside it, whether or not ulad is among its methods
        check_depth = (results["ulad"].depth if "ulad" in results
                       else uwprior.estimate(rgb, "ulad", patch=patch).depth)
        check_src = "ULAD AD (no --depth given)"
    bc = beta_check(rgb, check_depth, valid=valid)

    # the input, its legend panel (the legend never covers the image), priors, AIS, beta check, gt
    panels = 2 + len(results) + 3 + 1 + (gt is not None)
    ncol = 4
    nrow = -(-panels // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.0 * nrow), squeeze=False)
    axes = list(axes.ravel())
    h, w = rgb.shape[:2]

    def show(ax, img, title, **kw):
        im = ax.imshow(img, **kw)
        ax.set_title(title, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        return im

    ax = axes.pop(0)
    show(ax, rgb, "input; background-light pixels")
    far_idx = top_fraction(np.where(valid, check_depth, -np.inf) if valid is not None else check_depth,
                           FAR_FRACTION * (valid.mean() if valid is not None else 1.0))
    ax.scatter(far_idx % w, far_idx // w, s=2, c="red", label=f"far 0.1 % ({check_src.split(' (')[0]})")
    ax.scatter(bc.dark_index % w, bc.dark_index // w, s=2, c="yellow", label="dark pixels (beta check)")
    for m, r in results.items():
        if r.background is not None:
            ax.plot([], [], "s", markersize=4, color=np.clip(r.background, 0, 1), label=f"B {m}")
    handles, labels = ax.get_legend_handles_labels()
    lax = axes.pop(0)
    lax.axis("off")
    lax.legend(handles, labels, loc="center left", fontsize=8, markerscale=2, ncol=2 if len(labels) > 8 else 1,
               title="left: marked pixels; B = each prior's background light", title_fontsize=8)

    for m, r in results.items():
        lo, hi = depth_range(r.depth)
        label = f"{m}: relative depth"
        if gt is not None:
            from .metrics import spearman

            label += f"\nSpearman ρ vs ground truth {spearman(r.depth[valid], gt[valid]):+.2f}"
        im = show(axes.pop(0), r.depth, label, cmap="viridis_r", vmin=lo, vmax=hi)
        fig.colorbar(im, ax=im.axes, fraction=0.04, label="larger = farther (2-98 % of this map)")
    # AD is ULAD's relative depth (larger = farther where the prior holds): the depth colours, as the
    # prior panels; lightness and edges are not depth-like and keep magma, their bars saying what larger is
    lo, hi = depth_range(aismap[..., 0])
    im = show(axes.pop(0), aismap[..., 0], "AIS: AD (Eq. 3), relative depth\n(larger = farther where the prior holds)",
              cmap="viridis_r", vmin=lo, vmax=hi)
    fig.colorbar(im, ax=im.axes, fraction=0.04,
                 label="larger = farther (2-98 % of this map)")
    for i, (name, note) in enumerate((("L (CIE-LAB)/100", "lightness: larger = lighter"),
                                      ("Sobel |∇L| (norm.)", "edges: larger = stronger")), 1):
        im = show(axes.pop(0), aismap[..., i], f"AIS: {name}", cmap="magma")
        fig.colorbar(im, ax=im.axes, fraction=0.04, label=note)

    ax = axes.pop(0)
    bmap = np.full((h, w), np.nan, np.float32)
    worst = np.fmax(bc.beta_rg, bc.beta_rb).ravel()
    bmap.ravel()[bc.dark_index] = worst[bc.dark_index]
    show(ax, rgb.mean(axis=2), "", cmap="gray", alpha=0.5)
    big = np.nanmax(np.abs(bmap)) if np.isfinite(bmap).any() else 1.0
    sc = ax.scatter(bc.dark_index % w, bc.dark_index // w, s=4,
                    c=worst[bc.dark_index], cmap="coolwarm", vmin=-big, vmax=big)
    fig.colorbar(sc, ax=ax, fraction=0.04, label=r"max($\beta^{G,R}$, $\beta^{B,R}$); >= 0 violates")
    ax.set_title(f"beta check (Eq. 8) vs {check_src}\nviolations {100 * bc.violation_fraction:.1f} % "
                 f"of dark px, depth agreement ρ={bc.depth_agreement:.2f}", fontsize=8)
    if gt is not None:
        lo, hi = depth_range(gt, valid=valid)
        cmap = plt.get_cmap("viridis_r").with_extremes(bad="black")  # invalid pixels black, as everywhere
        im = show(axes.pop(0), np.where(valid, gt, np.nan), "ground truth (m; black: invalid)", cmap=cmap,
                  vmin=lo, vmax=hi)
        fig.colorbar(im, ax=im.axes, fraction=0.04, label="depth (m)")
    for ax in axes:
        ax.axis("off")
    from_prior = "" if gt is not None else " of a relative prior (no --depth): a bright near object can pose as water"
    fig.suptitle(f"{title}: priors are relative depth (larger = farther); "
                 f"B = ({', '.join(f'{float(v):.3f}' for v in bc.background)}) from the far 0.1 %{from_prior}",
                 fontsize=10)
    fig.tight_layout()
    _save(fig, path, plt, dpi=90, overwrite=overwrite)
    return {"violation_fraction": bc.violation_fraction, "check_source": check_src,
            "depth_agreement": bc.depth_agreement}


__all__ = ["evaluation_figure", "summary_figure", "inspection_figure", "method_groups", "FIGURE_PERCENTILES",
           "MAX_WIDTH_PX"]
