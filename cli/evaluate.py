"""``uwdepth evaluate``: score priors, baselines and networks against ground-truth depth.

For every ``--data`` folder (dataset layout of :mod:`uwprior.io`) it writes, under
``OUT/<folder name>/``:

* ``results.md``, ``results.csv``, ``results.json``: per method the **mean over images of the
  per-image metrics** (not pooled over all pixels) and one row per image;
* ``figure.png``: rows = images, columns = RGB, ground truth, each method's aligned depth, all in
  metres with one colour range per row (the ground truth's 2-98th percentile; near = yellow,
  far = dark blue, invalid ground truth = black).

Methods: a prior of :data:`uwprior.METHODS`, a baseline of :data:`uwprior.baselines.BASELINES`
("row", "constant"), "all" (every available prior and the baselines; may be combined, e.g.
"all,fused"), or a network method from the
hook ``uwdepth.refine.methods.evaluation_methods()``, which returns ``{name: fn}`` with
``fn(rgb float32 HxWx3 in [0, 1]) -> (depth float32 HxW, kind)`` and ``kind`` "relative" (larger =
farther, any scale) or "metric" (metres). The dict must be cheap to build (load weights on the
first call of ``fn``). Relative predictions are aligned with ``--align``, metric ones with
``--align-metric``. Metrics: :mod:`uwprior.metrics`.
"""

from __future__ import annotations

import importlib
import inspect
import os
import shlex
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

HELP = "score priors, baselines and networks against ground-truth depth (tables and a figure)"

HOOK_MODULE = "uwdepth.refine.methods"
OUTPUTS = ("results.md", "results.csv", "results.json", "figure.png")
#: Longest side of each figure panel in pixels (keeps the PNG small for big frames).
FIGURE_PANEL = 320
#: Colour range of a figure row: these percentiles of the row's valid ground truth.
FIGURE_PERCENTILES = (2.0, 98.0)


def add_arguments(p) -> None:
    from uwprior.metrics import ALIGNMENTS

    p.add_argument("--data", action="append", required=True, metavar="DIR",
                   help="dataset folder (rgb/, depth/, optional sparse/, dataset.json); repeat for several")
    p.add_argument("--methods", default="all",
                   help="comma-separated priors, baselines (row, constant) and network methods, or 'all' "
                        "(every available prior + baselines; default)")
    p.add_argument("--align", choices=ALIGNMENTS, default="lstsq",
                   help="alignment of relative predictions to metres (default lstsq: scale + shift in depth)")
    p.add_argument("--align-metric", choices=ALIGNMENTS + ("same",), default="none",
                   help="alignment of methods that predict metric depth (default none; 'same' = --align)")
    p.add_argument("--sparse-fit", choices=("scale-shift", "scale"), default="scale-shift",
                   help="for --align sparse: trimmed-lstsq scale + shift (default) or median-ratio scale")
    p.add_argument("--max-depth", type=float, default=None, metavar="M",
                   help="score only ground truth <= M metres and clip predictions to M")
    p.add_argument("--min-depth", type=float, default=None, metavar="M",
                   help="clip aligned predictions to >= M metres (default 0.001)")
    p.add_argument("--patch", type=int, default=None,
                   help="patch size for the priors that take one (default: each prior's own)")
    p.add_argument("--refine", choices=("none", "guided", "fast"), default=None,
                   help="transmission/depth refinement for the priors that take one (default: each "
                        "prior's own); the reference table in data/README.md is unrefined (none)")
    p.add_argument("--figure-rows", type=int, default=6,
                   help="images shown in figure.png, evenly spaced (default 6)")
    p.add_argument("--out", required=True, help="output folder (one subfolder per dataset)")
    p.add_argument("--workers", type=int, default=1, help="worker processes over images (default 1)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")


# ------------------------------------------------------------------------- method resolution
def _network_methods() -> dict | None:
    """The refine hook's methods, or None when the hook module does not exist (yet)."""
    from uwprior.errors import InputError

    try:
        mod = importlib.import_module(HOOK_MODULE)
    except ModuleNotFoundError as exc:
        if exc.name and HOOK_MODULE.startswith(exc.name):
            return None
        raise InputError(f"network methods unavailable: importing {HOOK_MODULE} failed ({exc})") from None
    return dict(mod.evaluation_methods())


def _prior_available(name: str) -> bool:
    import uwprior

    mod = uwprior.METHODS[name][0]
    try:
        uwprior.get_method(name)
    except ModuleNotFoundError as exc:
        if exc.name == f"uwprior.priors.{mod}":
            return False
        raise
    return True


def resolve_methods(spec: str) -> tuple[list[tuple[str, str]], list[str]]:
    """Parse ``--methods`` into ``[(name, source)]`` with source "prior", "baseline" or "network".

    Returns the list and the names of registered priors that "all" skipped because their module
    does not exist. Unknown names raise one :class:`InputError` listing every known name.
    """
    import uwprior
    from uwprior.baselines import BASELINES
    from uwprior.errors import InputError

    names = [m.strip() for m in spec.split(",") if m.strip()]
    if not names:
        raise InputError("no method given (--methods)")
    skipped: list[str] = []
    if "all" in names:  # "all" = every available prior and the baselines; may be combined
        avail = [m for m in uwprior.METHODS if _prior_available(m)]
        skipped = [m for m in uwprior.METHODS if m not in avail]
        i = names.index("all")
        rest = names[:i] + names[i + 1:]
        names = names[:i] + [m for m in avail + list(BASELINES) if m not in rest] + names[i + 1:]
    if len(set(names)) != len(names):
        raise InputError(f"--methods lists a method twice: {spec}")
    out, nets = [], None
    for m in names:
        if m in uwprior.METHODS:
            if not _prior_available(m):
                raise InputError(f"prior {m!r} is registered but uwprior.priors.{uwprior.METHODS[m][0]} "
                                 "does not exist yet")
            out.append((m, "prior"))
        elif m in BASELINES:
            out.append((m, "baseline"))
        else:
            if nets is None:
                nets = _network_methods() or {}
            if m not in nets:
                known = list(uwprior.METHODS) + list(BASELINES) + sorted(nets)
                hook = "" if nets else f" (no network methods: {HOOK_MODULE} is not available)"
                raise InputError(f"unknown method {m!r}; known: {', '.join(known)}, or 'all'{hook}")
            out.append((m, "network"))
    return out, skipped


def _predictor(name: str, source: str, options: dict, nets: dict | None):
    """callable(rgb) -> (depth float32 HxW, kind) for one resolved method.

    ``options`` (e.g. patch, refine; None = the prior's default) go to the priors whose function
    takes them; ``nets`` is the refine hook's dict.
    """
    import uwprior
    from uwprior.baselines import estimate_baseline

    if source == "baseline":
        return lambda rgb: (estimate_baseline(rgb, name).depth, "relative")
    if source == "prior":
        params = inspect.signature(uwprior.get_method(name)).parameters
        opts = {k: v for k, v in options.items() if v is not None and k in params}
        return lambda rgb: (uwprior.estimate(rgb, name, **opts).depth, "relative")
    return nets[name]


# ------------------------------------------------------------------------------ per image
_STATE: dict = {}


def _init_worker(config: dict) -> None:
    """Open the datasets and build the predictors once per process."""
    from uwprior.io import open_dataset

    _STATE.clear()
    _STATE["config"] = config
    _STATE["datasets"] = [open_dataset(root) for root in config["roots"]]
    nets = _network_methods() if any(s == "network" for _, s in config["methods"]) else None
    _STATE["predictors"] = {n: _predictor(n, s, config["prior_options"], nets) for n, s in config["methods"]}


def _panel(a, shape, *, rgb: bool = False):
    """Downsample a map for the figure (nearest for depth so invalid 0s stay unmixed)."""
    import cv2

    h, w = shape
    f = min(1.0, FIGURE_PANEL / max(h, w))
    size = (max(1, round(w * f)), max(1, round(h * f)))
    if f == 1.0:
        return a
    return cv2.resize(a, size, interpolation=cv2.INTER_AREA if rgb else cv2.INTER_NEAREST)


def _score_image(ds_index: int, stem: str, keep_figure: bool) -> dict:
    """All methods on one image: per-method metrics (+ figure panels when ``keep_figure``)."""
    import numpy as np

    from uwprior.errors import InputError
    from uwprior.metrics import evaluate_depth

    cfg = _STATE["config"]
    ds = _STATE["datasets"][ds_index]
    sample = ds.load(stem)
    where = f"{ds.root}/depth/{ds.depth_paths[stem].name}"
    gt = sample.depth
    if not np.any(gt > 0):
        raise InputError(f"{where}: no valid depth pixel (all 0, NaN or inf)")
    out = {"stem": stem, "methods": {}, "figure": None}
    panels = {}
    for name, _ in cfg["methods"]:
        try:
            depth, kind = _STATE["predictors"][name](sample.rgb)
            if kind not in ("relative", "metric"):
                raise InputError(f"kind must be 'relative' or 'metric', got {kind!r}")
            align = cfg["align"] if kind == "relative" else cfg["align_metric"]
            metrics, aligned = evaluate_depth(
                np.asarray(depth, dtype=np.float32), gt, align=align, max_depth=cfg["max_depth"],
                min_depth=cfg["min_depth"], sparse=sample.sparse, sparse_shift=cfg["sparse_shift"],
                return_aligned=True)
        except InputError as exc:
            raise InputError(f"{ds.root.name}/{stem}, method {name}: {exc}") from None
        metrics["kind"] = kind
        out["methods"][name] = metrics
        if keep_figure:
            panels[name] = _panel(aligned, gt.shape)
    if keep_figure:
        out["figure"] = {"rgb": _panel(sample.rgb, gt.shape, rgb=True), "gt": _panel(gt, gt.shape),
                         "methods": panels}
    return out


# --------------------------------------------------------------------------------- outputs
def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.3f}"
    return str(v)


def _summaries(per_image: list[dict], methods: list[tuple[str, str]]) -> dict:
    import numpy as np

    from uwprior.metrics import METRIC_NAMES

    out = {}
    for name, source in methods:
        rows = [{"image": r["stem"], **r["methods"][name]} for r in per_image]
        kinds = sorted({r["kind"] for r in rows})
        mean = {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES}
        aligns = sorted({r["align"] for r in rows})
        out[name] = {"source": source, "kind": "/".join(kinds), "align": "/".join(aligns),
                     "n_images": len(rows), "n_valid": int(sum(r["n_valid"] for r in rows)),
                     "mean": mean,
                     "images": [{k: v for k, v in r.items() if k not in ("kind", "align")} for r in rows]}
    return out


def _markdown(name: str, root: str, summary: dict, settings: dict, command: str) -> str:
    from uwprior.metrics import BETTER, METRIC_NAMES

    arrow = {-1: "↓", 1: "↑"}
    heads = [f"{k}{' (m)' if k in ('rmse', 'sq_rel') else ''} {arrow[BETTER[k]]}" for k in METRIC_NAMES]
    n_img = next(iter(summary.values()))["n_images"]
    lines = [
        f"# Evaluation: {name}", "",
        f"- data: `{root}` ({n_img} images); command: `{command}`",
        "- scores: **mean over images of per-image metrics**, on pixels with valid ground truth "
        f"(> 0, finite{', <= %g m' % settings['max_depth'] if settings['max_depth'] else ''}); "
        f"relative predictions aligned by `{settings['align']}`, metric ones by `{settings['align_metric']}`; "
        f"aligned depth clipped to [{settings['min_depth']:g}, {settings['max_depth'] or 'inf'}] m",
        f"- prior options: patch {settings['patch'] or 'default'}, refine {settings['refine'] or 'default'} "
        "(default = each prior's own)",
        "- pearson/spearman: correlation of the prediction *before* alignment with ground truth "
        "(an inverted method scores < 0; a constant one 0); silog = 10 sqrt(mean d² - 0.85 mean(d)²), "
        "si_mse = 0.5 var(d), d = ln pred - ln gt (see `uwprior.metrics`)", "",
        "## Mean over images", "",
        "| method | kind | align | " + " | ".join(heads) + " |",
        "|---|---|---|" + "---|" * len(heads),
    ]
    for m, s in summary.items():
        lines.append(f"| {m} | {s['kind']} | {s['align']} | "
                     + " | ".join(_fmt(s["mean"][k]) for k in METRIC_NAMES) + " |")
    lines += ["", "## Per image", ""]
    for m, s in summary.items():
        lines += [f"### {m}", "", "| image | n_valid | scale | shift | " + " | ".join(METRIC_NAMES) + " |",
                  "|---|---|---|---|" + "---|" * len(METRIC_NAMES)]
        for r in s["images"]:
            lines.append(f"| {r['image']} | {r['n_valid']} | {r['scale']:.4g} | {r['shift']:.4g} | "
                         + " | ".join(_fmt(r[k]) for k in METRIC_NAMES) + " |")
        lines.append("")
    return "\n".join(lines)


def _csv(summary: dict) -> str:
    import csv
    import io

    from uwprior.metrics import METRIC_NAMES

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["method", "image", "kind", "align", "n_valid", "scale", "shift", *METRIC_NAMES])
    for m, s in summary.items():
        w.writerow([m, "mean", s["kind"], s["align"], s["n_valid"], "", "",
                    *(repr(s["mean"][k]) for k in METRIC_NAMES)])
        for r in s["images"]:
            w.writerow([m, r["image"], s["kind"], s["align"], r["n_valid"], repr(r["scale"]),
                        repr(r["shift"]), *(repr(r[k]) for k in METRIC_NAMES)])
    return buf.getvalue()


def _figure(path: Path, rows: list[dict], summary: dict, overwrite: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from uwprior.io import atomic_write

    names = list(summary)
    ncol = 2 + len(names)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(2.3 * ncol + 0.6, 1.9 * len(rows) + 0.6),
                             squeeze=False, constrained_layout=True)
    # toolkit convention: near yellow, far dark blue, invalid black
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
    try:
        atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=100), overwrite=overwrite)
    finally:
        plt.close(fig)


def _command(args) -> str:
    parts = ["uwdepth", "evaluate"]
    for d in args.data:
        parts += ["--data", d]
    parts += ["--methods", args.methods, "--align", args.align, "--align-metric", args.align_metric]
    if args.align == "sparse" or args.align_metric == "sparse":
        parts += ["--sparse-fit", args.sparse_fit]
    for flag, v in (("--max-depth", args.max_depth), ("--min-depth", args.min_depth), ("--patch", args.patch),
                    ("--refine", args.refine)):
        if v is not None:
            parts += [flag, str(v)]
    parts += ["--out", args.out]
    return shlex.join(parts)


# ------------------------------------------------------------------------------------- run
def run(args) -> int:
    import numpy as np
    from tqdm import tqdm

    from uwprior.errors import InputError
    from uwprior.io import check_writable, open_dataset, save_json, save_text
    from uwprior.metrics import MIN_DEPTH

    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    if args.figure_rows < 1:
        raise InputError("--figure-rows must be >= 1")
    min_depth = MIN_DEPTH if args.min_depth is None else args.min_depth
    if not min_depth > 0 or (args.max_depth is not None and not args.max_depth > min_depth):
        raise InputError("need 0 < --min-depth < --max-depth")
    datasets = [open_dataset(d) for d in args.data]
    names = [ds.root.resolve().name for ds in datasets]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"two --data folders share the name {dup!r}; their outputs would collide")
    methods, skipped = resolve_methods(args.methods)
    if skipped:
        print(f"uwdepth evaluate: note: skipping priors not available yet: {', '.join(skipped)}", file=sys.stderr)
    align_metric = args.align if args.align_metric == "same" else args.align_metric
    if "sparse" in (args.align, align_metric):
        for ds in datasets:
            missing = [s for s in ds.stems if s not in ds.sparse_paths]
            if missing:
                raise InputError(f"{ds.root}: --align sparse needs sparse/<stem>.csv; missing for "
                                 f"{len(missing)} image(s), e.g. '{missing[0]}'")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    check_writable([out / n / f for n in names for f in OUTPUTS], overwrite=args.overwrite)

    config = {"roots": [str(ds.root) for ds in datasets], "methods": methods,
              "prior_options": {"patch": args.patch, "refine": args.refine},
              "align": args.align, "align_metric": align_metric, "max_depth": args.max_depth,
              "min_depth": min_depth, "sparse_shift": args.sparse_fit == "scale-shift"}
    settings = {k: config[k] for k in ("align", "align_metric", "max_depth", "min_depth")}
    settings.update(patch=args.patch, refine=args.refine)
    settings["sparse_fit"] = args.sparse_fit
    settings["aggregation"] = "mean over images of per-image metrics (valid ground-truth pixels only)"
    command = _command(args)
    tasks = []
    for i, ds in enumerate(datasets):
        shown = set(np.unique(np.linspace(0, len(ds) - 1, min(args.figure_rows, len(ds))).round().astype(int)))
        tasks += [(i, s, j in shown) for j, s in enumerate(ds.stems)]
    results: dict = {}
    bar = tqdm(total=len(tasks), desc="evaluate", unit="img", disable=None)
    try:
        if args.workers == 1 or len(tasks) < 2:
            _init_worker(config)
            for t in tasks:
                results[t[:2]] = _score_image(*t)
                bar.update()
        else:
            import multiprocessing

            n = min(args.workers, len(tasks), os.cpu_count() or 1)
            # spawn, not fork: numba and torch thread pools are not fork-safe
            with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_init_worker, initargs=(config,)) as pool:
                futures = {pool.submit(_score_image, *t): t[:2] for t in tasks}
                try:
                    for f in as_completed(futures):
                        results[futures[f]] = f.result()
                        bar.update()
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    finally:
        bar.close()

    for i, (ds, name) in enumerate(zip(datasets, names)):
        per_image = [results[(i, s)] for s in ds.stems]
        summary = _summaries(per_image, methods)
        folder = out / name
        doc = {"dataset": name, "root": str(ds.root), "n_images": len(ds), "command": command,
               "settings": settings, "methods": summary}
        md = _markdown(name, str(ds.root), summary, settings, command)
        save_text(folder / "results.md", md + "\n", overwrite=args.overwrite)
        save_text(folder / "results.csv", _csv(summary), overwrite=args.overwrite)
        save_json(folder / "results.json", doc, overwrite=args.overwrite)
        _figure(folder / "figure.png", [r for r in per_image if r["figure"] is not None], summary, args.overwrite)
        table = md.split("## Mean over images\n\n", 1)[1].split("\n\n", 1)[0]
        print(f"{name}: {len(ds)} images\n{table}\nwrote {', '.join(str(folder / f) for f in OUTPUTS)}")
    return 0
