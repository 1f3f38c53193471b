"""``uwdepth inspect``: one figure for a scientist looking at one image
(:func:`uwprior.figures.inspection_figure`; this module only parses arguments).

Panels: the image with the pixels the background light was taken from (legend in its own panel);
every prior's relative depth (with its Spearman rank correlation against ``--depth`` when given);
the three AIS channels; the beta-ratio check (ULAD-Depth Eq. 6-8) map at the dark pixels and
its violation fraction; and the ground-truth depth when ``--depth`` is given.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ._args import positive_float, positive_odd_int

HELP = "one inspection figure: image, every prior, AIS channels, background-light pixels, beta check"


def add_arguments(p) -> None:
    p.add_argument("image", help="an RGB image")
    p.add_argument("--out", required=True, help="output figure (.png)")
    p.add_argument("--depth", help="optional ground-truth depth map (metres; used for the beta check and shown)")
    p.add_argument("--depth-scale", type=positive_float, default=None,
                   help="divide integer depth by this to get metres (e.g. 1000 for mm; default: the "
                        "dataset.json depth_scale of the folder the depth file is in)")
    p.add_argument("--methods", default="all", help="comma-separated priors, or 'all' (default)")
    p.add_argument("--patch", type=positive_odd_int, default=15, help="patch side in pixels, odd (default 15)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error",
                   help="gray input: refuse (default) or copy into R, G, B")
    p.add_argument("--overwrite", action="store_true", help="replace an existing figure")


#: longest side the figure's panels are computed at (a panel is about 380 px wide at 90 dpi)
PANEL_MAX_SIDE = 640


def at_figure_size(rgb, depth=None, *, min_side: int = 1):
    """Downscale an image (area average) and its depth (nearest: invalid zeros stay invalid) to
    at most :data:`PANEL_MAX_SIDE` pixels on the long side, but the short side no smaller than
    ``min_side`` (the priors' patch: a long strip stays wide enough for it); smaller images are
    returned as is."""
    import cv2

    h, w = rgb.shape[:2]
    f = max(PANEL_MAX_SIDE / max(h, w), min_side / min(h, w))
    if f >= 1:
        return rgb, depth
    size = (max(1, round(w * f)), max(1, round(h * f)))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return small, None if depth is None else cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)


def run(args) -> int:
    import uwprior
    from uwprior.errors import InputError
    from uwprior.figures import inspection_figure
    from uwprior.io import (check_contrast, check_min_size, check_writable, dataset_depth_scale,
                            read_depth, read_rgb, valid_mask)

    from .prior import parse_methods

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: the figure is written as PNG; give a .png path")
    if out.is_dir():
        raise InputError(f"{out}: is a folder; --out names the figure file (.png)")
    check_writable([out], overwrite=args.overwrite)
    rgb = read_rgb(args.image, gray=args.gray)
    check_min_size(rgb, name=args.image)
    rgb = check_contrast(rgb, name=args.image)
    methods = parse_methods(args.methods)
    gt = valid = None
    if args.depth:
        scale = args.depth_scale if args.depth_scale is not None else dataset_depth_scale(args.depth)
        gt = read_depth(args.depth, scale=scale)
        if gt.shape != rgb.shape[:2]:
            raise InputError(f"{args.depth}: depth shape {gt.shape} != image shape {rgb.shape[:2]}")
    full = rgb.shape[:2]
    rgb, gt = at_figure_size(rgb, gt, min_side=max(args.patch, 1))  # a 6000x8000 photo needs no more pixels than its panel
    if gt is not None:
        valid = valid_mask(gt)
        if not valid.any():
            raise InputError(f"{args.depth}: no valid depth pixels")
    results = {m: uwprior.estimate(rgb, m, **({} if m == "rmi" else {"patch": args.patch})) for m in methods}
    h, w = rgb.shape[:2]
    size = "" if (h, w) == full else f" (computed at {w}x{h}, input {full[1]}x{full[0]})"
    info = inspection_figure(rgb, results, out, gt=gt, valid=valid, patch=args.patch,
                             title=Path(args.image).name + size, overwrite=args.overwrite)
    print(f"wrote {out}: beta-check violation fraction {info['violation_fraction']:.3f} "
          f"(dark pixels, depth from {info['check_source']})")
    if gt is not None and info["violation_fraction"] > 0.5:
        print(f"uwdepth inspect: warning: most dark pixels break the attenuation ordering under {args.depth}: "
              "either this water breaks the prior, or the depth map is not this image's (another frame "
              "of the same size is not detected)", file=sys.stderr)
    return 0
