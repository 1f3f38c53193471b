"""``uwdepth inspect``: one figure for a scientist looking at one image.

Panels: the image with the pixels the background light was taken from; every prior's relative
depth; the three AIS channels; the beta-ratio check (ULAD-Depth Eq. 6-8) map at the dark pixels and
its violation fraction; and the ground-truth depth when ``--depth`` is given.
"""

from __future__ import annotations

from pathlib import Path

from ._args import positive_float

HELP = "one inspection figure: image, every prior, AIS channels, background-light pixels, beta check"


def add_arguments(p) -> None:
    p.add_argument("image", help="an RGB image")
    p.add_argument("--out", required=True, help="output figure (.png)")
    p.add_argument("--depth", help="optional ground-truth depth map (metres; used for the beta check and shown)")
    p.add_argument("--depth-scale", type=positive_float, default=None,
                   help="divide integer depth by this to get metres (e.g. 1000 for mm; default: the "
                        "dataset.json depth_scale of the folder the depth file is in)")
    p.add_argument("--methods", default="all", help="comma-separated priors, or 'all' (default)")
    p.add_argument("--patch", type=int, default=15, help="patch size (default 15)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--overwrite", action="store_true", help="replace an existing figure")


#: longest side the figure's panels are computed at (a panel is about 380 px wide at 90 dpi)
PANEL_MAX_SIDE = 640


def at_figure_size(rgb, depth=None):
    """Downscale an image (area average) and its depth (nearest: invalid zeros stay invalid) to
    at most :data:`PANEL_MAX_SIDE` pixels on the long side; smaller images are returned as is."""
    import cv2

    h, w = rgb.shape[:2]
    f = PANEL_MAX_SIDE / max(h, w)
    if f >= 1:
        return rgb, depth
    size = (max(1, round(w * f)), max(1, round(h * f)))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return small, None if depth is None else cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)


def run(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    import uwprior
    from uwprior.background import top_fraction
    from uwprior.errors import InputError
    from uwprior.formation import beta_check
    from uwprior.io import (atomic_write, check_min_size, check_writable, dataset_depth_scale,
                            read_depth, read_rgb, valid_mask)
    from uwprior.priors.ulad import ais
    from uwprior.viz import depth_range

    from .prior import parse_methods

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: the figure is written as PNG; give a .png path")
    check_writable([out], overwrite=args.overwrite)
    rgb = read_rgb(args.image, gray=args.gray)
    check_min_size(rgb, name=args.image)
    if float(rgb.max() - rgb.min()) < 1e-6:
        raise InputError(f"{args.image}: image is constant (all black or saturated)")
    methods = parse_methods(args.methods)
    gt = valid = None
    if args.depth:
        scale = args.depth_scale if args.depth_scale is not None else dataset_depth_scale(args.depth)
        gt = read_depth(args.depth, scale=scale)
        if gt.shape != rgb.shape[:2]:
            raise InputError(f"{args.depth}: depth shape {gt.shape} != image shape {rgb.shape[:2]}")
    full = rgb.shape[:2]
    rgb, gt = at_figure_size(rgb, gt)  # a 6000x8000 photo needs no more pixels than its panel
    if gt is not None:
        valid = valid_mask(gt)
        if not valid.any():
            raise InputError(f"{args.depth}: no valid depth pixels")

    results = {}
    for m in methods:
        opts = {} if m == "rmi" else {"patch": args.patch}
        results[m] = uwprior.estimate(rgb, m, **opts)
    aismap = ais(rgb, patch=args.patch)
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
                           0.001 * (valid.mean() if valid is not None else 1.0))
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
    size = "" if rgb.shape[:2] == full else f" (computed at {w}x{h}, input {full[1]}x{full[0]})"
    fig.suptitle(f"{Path(args.image).name}{size}: priors are relative depth (larger = farther); "
                 f"B = ({', '.join(f'{float(v):.3f}' for v in bc.background)}) from the far 0.1 %", fontsize=10)
    fig.tight_layout()
    atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=90, format="png"), overwrite=args.overwrite)
    plt.close(fig)
    print(f"wrote {out}: beta-check violation fraction {bc.violation_fraction:.3f} "
          f"(dark pixels, depth from {check_src})")
    return 0
