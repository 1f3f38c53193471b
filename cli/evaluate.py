"""``uwdepth evaluate``: score priors, baselines and networks against ground-truth depth.

For every ``--data`` folder (dataset layout of :mod:`uwprior.io`) it writes, under
``OUT/<folder name>/``:

* ``results.md``, ``results.csv``, ``results.json``: per method the **mean over images of the
  per-image metrics** (not pooled over all pixels) and one row per image; with ``--skip-invalid``,
  the images left out (too little valid ground truth) and why, in ``results.md`` and under
  ``"skipped"`` in ``results.json`` (the means and ``n_images`` count the scored images only);
* ``figure.png``: one block per image: RGB, ground truth and each method's aligned depth, grouped
  (priors / baselines / networks / fusion) and wrapped to at most 2 400 px wide, all in metres with
  one colour range per image (the ground truth's 2-98th percentile; near = yellow, far = dark
  blue, invalid ground truth = black);
* ``summary.png``: per method the mean abs_rel and Spearman as bars with every image's value,
  sorted by abs_rel, baselines hatched.

Units: ``results.json``'s ``settings.units`` says what every number is in (m, fraction, unitless,
m per prediction unit; rmse / sq_rel of a relative method under ``--align none`` are in its own
units); ``results.csv`` holds the same numbers under the same names (its header names no unit,
so that readers keyed on the column names keep working). An image whose alignment came out with
a negative scale (the fit reversed the method's depth order; its metrics are left as they are) is
``"inverted": true`` in ``results.json``, marked † in ``results.md``, and counted per method
there and on the console.

Methods: a prior of :data:`uwprior.METHODS`, a baseline of :data:`uwprior.baselines.BASELINES`
("row", "constant"), "all" (every prior but ais, whose depth is ulad's, and the baselines; may be combined, e.g. "all,fused"), or
a network method of :func:`uwdepth.refine.methods.evaluation_methods`. This module only parses
arguments: the scoring, the tables and the figure are :func:`uwprior.evaluation.evaluate` and its
:class:`~uwprior.evaluation.Report`. Relative predictions are aligned with ``--align``, metric
ones with ``--align-metric``. Metrics: :mod:`uwprior.metrics`.
"""

from __future__ import annotations

import shlex
from pathlib import Path

HELP = "score priors, baselines and networks against ground-truth depth (tables and a figure)"



def add_arguments(p) -> None:
    from uwdepth.refine.fusion import CUES  # NumPy only: no torch at parse time
    from uwprior.metrics import ALIGNMENTS

    p.add_argument("--data", action="append", required=True, metavar="DIR",
                   help="dataset folder (rgb/, depth/, optional sparse/, dataset.json); repeat for several")
    p.add_argument("--methods", default="all",
                   help="comma-separated priors, baselines (row, constant), network methods and sparse "
                        "completion methods (sparse-spline, sparse-learned, sparse-local, sparse-affine, "
                        "sparse-interp: metric depth from sparse/<stem>.csv; 'sparse' = all of them), "
                        "or 'all' (every prior but ais, whose depth is ulad's, + baselines; default)")
    p.add_argument("--align", choices=ALIGNMENTS, default="lstsq",
                   help="alignment of relative predictions to metres (default lstsq: scale + shift in depth; "
                        "lstsq-disp treats each prediction as disparity-like, larger = nearer, which no "
                        "method of this project is: it is for methods of your own)")
    p.add_argument("--align-metric", choices=ALIGNMENTS + ("same",), default="none",
                   help="alignment of methods that predict metric depth (default none; 'same' = --align)")
    p.add_argument("--sparse-fit", choices=("scale-shift", "scale"), default="scale-shift",
                   help="for --align sparse: trimmed-lstsq scale + shift (default) or median-ratio scale")
    p.add_argument("--max-depth", type=float, default=None, metavar="M",
                   help="score only ground truth <= M metres and clip predictions to M")
    p.add_argument("--min-depth", type=float, default=None, metavar="M",
                   help="clip aligned predictions to >= M metres (default 0.001)")
    p.add_argument("--skip-invalid", action="store_true",
                   help="leave out images with too little valid ground truth (no valid pixel, fewer than "
                        "16, all beyond --max-depth, or one depth everywhere) and list them, with why, in "
                        "results.md / results.json; by default such an image is an error")
    p.add_argument("--patch", type=int, default=None,
                   help="patch size for the priors that take one (default: each prior's own)")
    p.add_argument("--smooth", "--refine", dest="smooth", choices=("none", "guided", "fast"), default=None,
                   help="guided-filter smoothing of transmission/depth for the priors that take it "
                        "(default: each prior's own; the FLSea reference table in the README's Results is unsmoothed, "
                        "none); --refine is its deprecated old name")
    p.add_argument("--sparse-robustness", action="store_true",
                   help="also score the sparse-* completion methods with random subsets of 300 / 100 / "
                        "30 / 10 points and with 5 %% range noise (robustness.md / .json)")
    p.add_argument("--sparse-draws", type=int, default=3,
                   help="random subsets per image and count for --sparse-robustness (default 3)")
    p.add_argument("--fuse-prior", default=None, metavar="PRIOR",
                   help="prior the hard-fusion/soft-fusion methods combine with the network "
                        "(default: the best measured, uwdepth.refine.methods.FUSION_PRIOR)")
    p.add_argument("--fuse-cue", default=None, choices=CUES,
                   help="expected-error cue of the fusion rule, at its default threshold "
                        "(default: the best measured, uwdepth.refine.fusion.DEFAULT_CUE)")
    p.add_argument("--figure-rows", type=int, default=6,
                   help="images shown in figure.png, evenly spaced (default 6)")
    p.add_argument("--out", required=True, help="output folder (one subfolder per dataset)")
    p.add_argument("--workers", type=int, default=1, help="worker processes over images (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


# ------------------------------------------------------------------------- method resolution
def resolve_methods(spec: str, *, patch: int | None = None, smooth: str | None = None,
                    fuse_prior: str | None = None, fuse_cue: str | None = None) -> tuple[dict, dict]:
    """Parse ``--methods`` into ``({name: callable(rgb) -> DepthResult | PriorResult},
    {name: source})``, source "prior", "baseline" or "network"
    (:func:`uwdepth.refine.methods.evaluation_methods`).

    "all" = every prior (but ``ais``, whose depth is ``ulad``'s) and the baselines, in registry order;
    it may be combined ("all,fused").
    ``patch`` and ``smooth`` (None = each prior's default) reach the priors that take them;
    ``fuse_prior`` and ``fuse_cue`` set the fusion methods' prior and cue (None = the default).
    Unknown names raise one :class:`InputError` listing every known name.
    """
    import uwprior
    from uwprior.baselines import BASELINES
    from uwprior.errors import InputError
    from uwprior.evaluation import prior_methods

    names = [m.strip() for m in spec.split(",") if m.strip()]
    if not names:
        raise InputError("no method given (--methods)")
    physics_names = list(uwprior.METHODS) + list(BASELINES)
    if "sparse" in names:  # every completion method (metric depth from sparse/<stem>.csv)
        from uwdepth.refine.methods import sparse_methods

        i = names.index("sparse")
        names = names[:i] + [m for m in sparse_methods() if m not in names] + names[i + 1:]
    if "all" in names:
        i = names.index("all")
        rest = names[:i] + names[i + 1:]
        # as `prior all`: ais is left out, its depth is ULAD's AD map, bit for bit (a twin panel and bar)
        from .prior import SAME_DEPTH_AS

        names = names[:i] + [m for m in physics_names if m not in rest and m not in SAME_DEPTH_AS] + names[i + 1:]
    if len(set(names)) != len(names):
        raise InputError(f"--methods lists a method twice: {spec}")
    physics = prior_methods([m for m in names if m in physics_names], patch=patch, smooth=smooth)
    nets = {}
    if len(physics) < len(names):
        from uwdepth.refine.methods import evaluation_methods

        nets = evaluation_methods(fuse_prior=fuse_prior, fuse_cue=fuse_cue)
    unknown = [m for m in names if m not in physics and m not in nets]
    if unknown:
        raise InputError(f"unknown method {unknown[0]!r}; known: {', '.join(physics_names + sorted(nets))}, "
                         "or 'all'")
    methods = {m: physics[m] if m in physics else nets[m] for m in names}
    sources = {m: getattr(nets[m], "source", "network") if m in nets and m not in physics else physics[m].source
               for m in names}
    return methods, sources


def _command(args) -> str:
    parts = ["uwdepth", "evaluate"]
    for d in args.data:
        parts += ["--data", d]
    parts += ["--methods", args.methods, "--align", args.align, "--align-metric", args.align_metric]
    if args.align == "sparse" or args.align_metric == "sparse":
        parts += ["--sparse-fit", args.sparse_fit]
    if args.skip_invalid:
        parts.append("--skip-invalid")
    for flag, v in (("--max-depth", args.max_depth), ("--min-depth", args.min_depth), ("--patch", args.patch),
                    ("--smooth", args.smooth), ("--fuse-prior", args.fuse_prior),
                    ("--fuse-cue", args.fuse_cue)):
        if v is not None:
            parts += [flag, str(v)]
    parts += ["--out", args.out]
    return shlex.join(parts)


# ------------------------------------------------------------------------------------- run
def run(args) -> int:
    from uwprior.errors import InputError
    from uwprior.evaluation import REPORT_FILES, check_depth_meta, evaluate
    from uwprior.io import check_writable, open_dataset
    from uwprior.metrics import MIN_DEPTH

    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    if args.figure_rows < 1:
        raise InputError("--figure-rows must be >= 1")
    min_depth = MIN_DEPTH if args.min_depth is None else args.min_depth
    if not 0 < min_depth < float("inf") or (args.max_depth is not None and not args.max_depth > min_depth):
        raise InputError("need 0 < --min-depth < --max-depth, --min-depth finite")
    datasets = [open_dataset(d) for d in args.data]
    for ds in datasets:  # ground truth stated in units or a kind the scores would misread: before any work
        check_depth_meta(ds)
    names = [ds.root.resolve().name for ds in datasets]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"two --data folders share the name {dup!r}; their outputs would collide")
    methods, sources = resolve_methods(args.methods, patch=args.patch, smooth=args.smooth,
                                       fuse_prior=args.fuse_prior, fuse_cue=args.fuse_cue)
    align_metric = args.align if args.align_metric == "same" else args.align_metric
    completion = [m for m, fn in methods.items() if getattr(fn, "uses_sparse", False)]
    if args.sparse_robustness:  # refused before the scoring, not after it
        if not completion:
            raise InputError("--sparse-robustness needs sparse-* methods in --methods (e.g. --methods sparse)")
        if args.sparse_draws < 1:
            raise InputError("--sparse-draws must be >= 1")
    if "sparse" in (args.align, align_metric) or completion:
        why = "--align sparse" if not completion else f"method {completion[0]}"
        for ds in datasets:   # refused before any work, not at the first image without a CSV
            missing = [s for s in ds.stems if s not in ds.sparse_paths]
            if missing:
                raise InputError(f"{ds.root}: {why} needs sparse/<stem>.csv; missing for "
                                 f"{len(missing)} image(s), e.g. '{missing[0]}'")
    from .outputs import check_out_folder

    out = Path(args.out)
    check_out_folder(out)  # a folder this user can write (or create), before any scoring
    check_writable([out / n / f for n in names for f in REPORT_FILES], overwrite=args.overwrite)
    command = _command(args)
    on_invalid = "skip" if args.skip_invalid else "error"
    # score every folder before writing any file: a bad image in the second folder leaves no output
    reports = [evaluate(ds, methods, align=args.align, align_metric=align_metric, max_depth=args.max_depth,
                        min_depth=min_depth, sparse_fit=args.sparse_fit, figure_rows=args.figure_rows,
                        on_invalid=on_invalid, workers=args.workers, progress=True, sources=sources,
                        settings={"patch": args.patch, "smooth": args.smooth,
                                  "fuse_prior": args.fuse_prior, "fuse_cue": args.fuse_cue},
                        command=command)
               for ds in datasets]
    robust = []
    if args.sparse_robustness:
        from uwprior.evaluation import sparse_robustness

        sparse = {m: methods[m] for m in completion}
        robust = [sparse_robustness(ds, sparse, draws=args.sparse_draws, max_depth=args.max_depth,
                                    on_invalid=on_invalid)
                  for ds in datasets]
        check_writable([out / n / f for n in names for f in ("robustness.md", "robustness.json")],
                       overwrite=args.overwrite)
    for i, (report, name) in enumerate(zip(reports, names)):
        folder = out / name
        report.write(folder, overwrite=args.overwrite)
        if not robust:  # an earlier run's robustness files would sit beside results they do not belong to
            for stale in ("robustness.md", "robustness.json"):
                (folder / stale).unlink(missing_ok=True)
        flicker = "".join(f"\n{m}: flicker {r['flicker']:.4f} (sequence)" for m, r in report.temporal.get("methods", {}).items())
        scored = f"{report.n_images} image{'s' if report.n_images != 1 else ''} scored"
        if report.skipped:
            scored += f", {len(report.skipped)} skipped: {report.skipped_text(3)} (all in results.md)"
        # a method the alignment flipped (negative scale) on some images: counted under the table
        inverted = "".join(f"{t}\n" for t in report.inverted_text())
        print(f"{name}: {scored}\n{report.mean_table()}\n{inverted}{flicker.lstrip()}"
              + ("\n" if flicker else "") + f"wrote {', '.join(str(folder / f) for f in REPORT_FILES)}")
        if robust:
            from uwprior.io import json_text
            from uwprior.io import atomic_write

            md = (f"# {name}: sparse completion with fewer / noisier points\n\n"
                  f"{args.sparse_draws} seeded draws per image; metric, no alignment, "
                  + (f"max depth {args.max_depth:g} m" if args.max_depth else "no max depth")
                  + "\n\n" + robust[i]["markdown"])
            atomic_write(folder / "robustness.md", lambda t: Path(t).write_text(md), overwrite=args.overwrite)
            atomic_write(folder / "robustness.json", lambda t: Path(t).write_text(
                json_text(robust[i]["rows"])), overwrite=args.overwrite)
            print(robust[i]["markdown"] + f"wrote {folder / 'robustness.md'}")
    return 0
