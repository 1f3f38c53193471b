"""``uwdepth inspect``: one figure for a scientist looking at one image
(:func:`uwprior.figures.inspection_figure`; this module only parses arguments).

Panels: the image with the pixels the background light was taken from (legend in its own panel);
every prior's relative depth (with its Spearman rank correlation against ``--depth`` when given);
the three AIS channels; the beta-ratio check (ULAD-Depth Eq. 6-8) map at the dark pixels and
its violation fraction; and the ground-truth depth when ``--depth`` is given.
"""

from __future__ import annotations

from pathlib import Path

HELP = "one inspection figure: image, every prior, AIS channels, background-light pixels, beta check"


def add_arguments(p) -> None:
    p.add_argument("image", help="an RGB image")
    p.add_argument("--out", required=True, help="output figure (.png)")
    p.add_argument("--depth", help="optional ground-truth depth map (metres; used for the beta check and shown)")
    p.add_argument("--depth-scale", type=float, default=None,
                   help="divide integer depth by this to get metres (e.g. 1000 for mm)")
    p.add_argument("--methods", default="all", help="comma-separated priors, or 'all' (default)")
    p.add_argument("--patch", type=int, default=15, help="patch size (default 15)")
    p.add_argument("--gray", choices=("error", "replicate"), default="error")
    p.add_argument("--overwrite", action="store_true")


def run(args) -> int:
    import uwprior
    from uwprior.errors import InputError
    from uwprior.figures import inspection_figure
    from uwprior.io import check_contrast, check_writable, read_depth, read_rgb, valid_mask

    from .prior import parse_methods

    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: the figure is written as PNG; give a .png path")
    check_writable([out], overwrite=args.overwrite)
    rgb = check_contrast(read_rgb(args.image, gray=args.gray), name=args.image)
    methods = parse_methods(args.methods)
    gt = valid = None
    if args.depth:
        gt = read_depth(args.depth, scale=args.depth_scale)
        if gt.shape != rgb.shape[:2]:
            raise InputError(f"{args.depth}: depth shape {gt.shape} != image shape {rgb.shape[:2]}")
        valid = valid_mask(gt)
        if not valid.any():
            raise InputError(f"{args.depth}: no valid depth pixels")
    results = {m: uwprior.estimate(rgb, m, **({} if m == "rmi" else {"patch": args.patch})) for m in methods}
    info = inspection_figure(rgb, results, out, gt=gt, valid=valid, patch=args.patch,
                             title=Path(args.image).name, overwrite=args.overwrite)
    print(f"wrote {out}: beta-check violation fraction {info['violation_fraction']:.3f} "
          f"(dark pixels, depth from {info['check_source']})")
    return 0
