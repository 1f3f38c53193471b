"""Figures for people looking at results: the evaluation grid and the one-image inspection figure.

(The teaching figure of the formation model is :func:`uwprior.synth.teach.teaching_figure`.)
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


def evaluation_figure(report, path, *, overwrite: bool = False) -> Path:
    """Rows = the report's figure images; columns = RGB, ground truth, each method's aligned depth.

    All in metres with one colour range per row (the ground truth's 2-98th percentile).
    ``report``: a :class:`uwprior.evaluation.Report` with ``figure_rows``.
    """
    matplotlib, plt = _pyplot()
    rows, summary = report.figure_rows, report.methods
    names = list(summary)
    ncol = 2 + len(names)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(2.3 * ncol + 0.6, 1.9 * len(rows) + 0.6),
                             squeeze=False, constrained_layout=True)
    cmap = matplotlib.colormaps["viridis_r"].with_extremes(bad="black")
    for i, r in enumerate(rows):
        fig_data = r["figure"]
        gt = fig_data["gt"].astype(np.float64)
        valid = np.isfinite(gt) & (gt > 0)
        vmin, vmax = np.percentile(gt[valid], FIGURE_PERCENTILES)
        vmax = max(vmax, vmin + 1e-6)
        axes[i, 0].imshow(fig_data["rgb"])
        axes[i, 0].set_ylabel(r["stem"])
        im = axes[i, 1].imshow(np.ma.masked_where(~valid, gt), cmap=cmap, vmin=vmin, vmax=vmax)
        for j, m in enumerate(names):
            axes[i, 2 + j].imshow(fig_data["methods"][m], cmap=cmap, vmin=vmin, vmax=vmax)
            axes[i, 2 + j].set_xlabel(f"abs_rel {r['methods'][m]['abs_rel']:.3f}", fontsize=8)
        if i == 0:
            for ax, title in zip(axes[0], ["RGB", "ground truth"] + [f"{m} ({summary[m]['align']})"
                                                                     for m in names]):
                ax.set_title(title, fontsize=9)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
        fig.colorbar(im, ax=axes[i, -1], fraction=0.08, pad=0.02).set_label("depth (m)", fontsize=8)
    fig.suptitle(f"aligned depth; colour range per row = ground truth {FIGURE_PERCENTILES[0]:g}-"
                 f"{FIGURE_PERCENTILES[1]:g}th percentile; invalid ground truth black", fontsize=9)
    return _save(fig, path, plt, dpi=100, overwrite=overwrite)


def inspection_figure(rgb: np.ndarray, results: dict, path, *, gt: np.ndarray | None = None,
                      valid: np.ndarray | None = None, patch: int = 15, title: str = "",
                      overwrite: bool = False) -> dict:
    """One figure for one image: the image with the background-light pixels, every prior's
    relative depth, the three AIS channels, the beta-ratio check (ULAD-Depth Eq. 6-8) at the dark
    pixels, and the ground truth when given.

    ``results``: ``{method: PriorResult}``. The check uses ``gt`` when given, else the ULAD AD
    depth. Returns ``{"violation_fraction", "check_source"}``.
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
        check_depth = results["ulad"].depth if "ulad" in results else uwprior.estimate(rgb, "ulad").depth
        check_src = "ULAD AD (no --depth given)"
    bc = beta_check(rgb, check_depth, valid=valid)

    panels = 1 + len(results) + 3 + 1 + (gt is not None)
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
            ax.plot([], [], "s", color=np.clip(r.background, 0, 1), label=f"B {m}")
    ax.legend(fontsize=6, loc="lower left", markerscale=3, framealpha=0.7)

    for m, r in results.items():
        lo, hi = depth_range(r.depth)
        im = show(axes.pop(0), r.depth, f"{m}: relative depth", cmap="viridis_r", vmin=lo, vmax=hi)
        fig.colorbar(im, ax=im.axes, fraction=0.04, label="larger = farther")
    for i, name in enumerate(("AD (Eq. 3)", "L (CIE-LAB)/100", "Sobel |∇L| (norm.)")):
        im = show(axes.pop(0), aismap[..., i], f"AIS: {name}", cmap="magma")
        fig.colorbar(im, ax=im.axes, fraction=0.04)

    ax = axes.pop(0)
    bmap = np.full((h, w), np.nan, np.float32)
    worst = np.fmax(bc.beta_rg, bc.beta_rb).ravel()
    bmap.ravel()[bc.dark_index] = worst[bc.dark_index]
    show(ax, rgb.mean(axis=2), "", cmap="gray", alpha=0.5)
    big = np.nanmax(np.abs(bmap)) if np.isfinite(bmap).any() else 1.0
    sc = ax.scatter(bc.dark_index % w, bc.dark_index // w, s=4,
                    c=worst[bc.dark_index], cmap="coolwarm", vmin=-big, vmax=big)
    fig.colorbar(sc, ax=ax, fraction=0.04, label="max(β^{G,R}, β^{B,R}); > 0 violates")
    ax.set_title(f"beta check (Eq. 8) vs {check_src}\nviolations {100 * bc.violation_fraction:.1f} % "
                 f"of dark px, depth agreement ρ={bc.depth_agreement:.2f}", fontsize=8)
    if gt is not None:
        lo, hi = depth_range(gt, valid=valid)
        im = show(axes.pop(0), np.where(valid, gt, np.nan), "ground truth (m)", cmap="viridis_r", vmin=lo, vmax=hi)
        fig.colorbar(im, ax=im.axes, fraction=0.04, label="depth (m)")
    for ax in axes:
        ax.axis("off")
    fig.suptitle(f"{title}: priors are relative depth (larger = farther); "
                 f"B = ({', '.join(f'{float(v):.3f}' for v in bc.background)}) from the far 0.1 %", fontsize=10)
    fig.tight_layout()
    _save(fig, path, plt, dpi=90, overwrite=overwrite)
    return {"violation_fraction": bc.violation_fraction, "check_source": check_src}


__all__ = ["evaluation_figure", "inspection_figure", "FIGURE_PERCENTILES"]
