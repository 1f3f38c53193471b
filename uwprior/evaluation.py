"""Score depth methods against ground truth: the library behind ``uwdepth evaluate`` and the
validation of ``uwdepth train``.

>>> from uwprior.evaluation import evaluate, prior_methods           # doctest: +SKIP
>>> report = evaluate("data_samples/underwater", prior_methods(["ulad", "row"]))  # doctest: +SKIP
>>> print(report.to_markdown())                                       # doctest: +SKIP

A *method* is any callable ``fn(rgb) -> DepthResult`` (or :class:`~uwprior.result.PriorResult`)
with rgb float32 HxWx3 in [0, 1]; the caller passes them in as ``{name: fn}``. A method with the
attribute ``uses_sparse = True`` is called ``fn(rgb, sparse)`` with the image's ``sparse/<stem>.csv``
points (``row, col, depth_m``; depth completion, :class:`CompletionMethod`). Relative
predictions (larger = farther, any scale) are aligned to the ground truth with ``align``, metric
ones (metres) with ``align_metric`` (:func:`uwprior.metrics.evaluate_depth`). Scores are the
**mean over images of the per-image metrics** on pixels with valid ground truth (not pooled over
all pixels). An image whose alignment comes out with a negative scale (the fit reversed the
method's depth order) keeps its metrics and is flagged (``"inverted": true``, counted per method;
:meth:`Report.inverted_text`); the unit of every number is :meth:`Report.units`
(``settings.units`` of ``results.json``). With ``workers > 1`` the methods are pickled into
worker processes, so they must be picklable (the :class:`PriorMethod` / :class:`BaselineMethod`
here and the network methods of ``uwdepth.refine.methods`` are).
"""

from __future__ import annotations

import csv
import inspect
import io
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .metrics import BETTER, METRIC_NAMES, MIN_DEPTH
from .result import as_depth_result

#: Longest side of each figure panel in pixels (keeps the figure small for big frames).
FIGURE_PANEL = 320
#: Files a report is written as by :meth:`Report.write`.
REPORT_FILES = ("results.md", "results.csv", "results.json", "figure.png", "summary.png")


# ------------------------------------------------------------------------------------- methods
class PriorMethod:
    """A physics prior of :data:`uwprior.METHODS` as an evaluation method (picklable).

    ``options`` (e.g. ``patch``, ``smooth``; ``None`` = the prior's default) reach only the
    priors whose function takes them.
    """

    source = "prior"

    def __init__(self, name: str, **options):
        import uwprior

        self.name = name
        if "refine" in options:  # the deprecated old name of ``smooth``
            import warnings

            warnings.warn("refine= is deprecated; use smooth=", DeprecationWarning, stacklevel=2)
            options["smooth"] = options.pop("refine")
        params = inspect.signature(uwprior.get_method(name)).parameters
        self.options = {k: v for k, v in options.items() if v is not None and k in params}

    def __call__(self, rgb):
        import uwprior

        return uwprior.estimate(rgb, self.name, **self.options)


class BaselineMethod:
    """A trivial baseline of :data:`uwprior.baselines.BASELINES` ("row", "constant"), picklable."""

    source = "baseline"

    def __init__(self, name: str):
        self.name = name

    def __call__(self, rgb):
        from .baselines import estimate_baseline

        return estimate_baseline(rgb, self.name)


class CompletionMethod:
    """Sparse-to-metric completion (:func:`uwprior.completion.complete`, methods that need no
    network: ``interp``, ``spline``) as an evaluation method: ``fn(rgb, sparse) -> DepthResult``
    (metric). ``subset``/``noise`` draw a seeded random subset of the points and multiplicative
    range noise (the robustness protocol); the draw depends on ``seed`` and the points only."""

    source = "completion"
    uses_sparse = True

    def __init__(self, method: str, *, subset: int | None = None, noise: float = 0.0, seed: int = 0):
        self.method, self.subset, self.noise, self.seed = method, subset, noise, seed

    def points(self, sparse):
        return perturb_points(sparse, subset=self.subset, noise=self.noise, seed=self.seed)

    def variant(self, **change):
        """A copy with other ``subset``/``noise``/``seed`` (the robustness protocol)."""
        import copy

        new = copy.copy(self)
        for k, v in change.items():
            setattr(new, k, v)
        return new

    def __call__(self, rgb, sparse):
        from .completion import complete
        from .result import DepthResult

        res = complete(self.points(sparse), rgb.shape[:2], method=self.method)
        return DepthResult(res.depth, "metric", {"completion": self.method, **res.info})


def perturb_points(sparse, *, subset: int | None = None, noise: float = 0.0, seed: int = 0):
    """A seeded random subset of ``subset`` points (exact duplicates merged first) with
    multiplicative range noise ``depth * (1 + noise * N(0, 1))``; the points as given when neither."""
    import zlib

    pts = np.asarray(sparse, dtype=np.float64)
    if subset is None and not noise:
        return pts
    pts = np.unique(pts, axis=0)
    rng = np.random.default_rng([seed, zlib.crc32(pts.tobytes())])
    if subset is not None and subset < len(pts):
        pts = pts[np.sort(rng.choice(len(pts), subset, replace=False))]
    if noise:
        pts = pts.copy()
        pts[:, 2] *= np.maximum(1.0 + noise * rng.standard_normal(len(pts)), 0.05)
    return pts


def prior_methods(names, **options) -> dict:
    """``{name: method}`` for names of priors and baselines (unknown names: :class:`InputError`)."""
    import uwprior

    from .baselines import BASELINES

    out = {}
    for n in names:
        if n in uwprior.METHODS:
            out[n] = PriorMethod(n, **options)
        elif n in BASELINES:
            out[n] = BaselineMethod(n)
        else:
            raise InputError(f"unknown prior or baseline {n!r}; known: "
                             f"{', '.join(list(uwprior.METHODS) + list(BASELINES))}")
    return out


# -------------------------------------------------------------------------------------- report
@dataclass
class Report:
    """Scores of several methods on one dataset folder.

    ``n_images``: the images scored (every mean is over these); ``skipped``: the images left out
    by ``on_invalid="skip"``, ``[{"image": stem, "reason": str}]`` in stem order; ``methods``: per
    method ``{"source", "kind", "align", "n_images", "n_valid", "n_inverted", "mean": {metric:
    value}, "images": [per-image rows]}`` in the order given, each row holding the metrics, ``scale``
    and ``shift`` of the alignment and ``inverted`` (the fitted scale is < 0: the alignment reversed
    the method's depth order on that image, so its error metrics are those of the inverted
    prediction; ``n_inverted`` counts them); ``settings``: how it was scored (:meth:`to_dict` adds
    ``units``, :meth:`units`); ``figure_rows``: the images kept for :meth:`figure` (RGB, ground
    truth and each method's aligned depth, downsampled to :data:`FIGURE_PANEL`).
    """

    dataset: str
    root: str
    n_images: int
    settings: dict
    methods: dict
    command: str = ""
    figure_rows: list = field(default_factory=list, repr=False)
    #: sequence folders (``poses.txt``): :func:`sequence_temporal`'s result, else empty
    temporal: dict = field(default_factory=dict)
    #: images not scored (``on_invalid="skip"``): ``{"image", "reason"}`` each
    skipped: list = field(default_factory=list)

    def skipped_text(self, limit: int | None = None) -> str:
        """The skipped images as ``"name (reason), ..."`` (at most ``limit`` named); "" when none."""
        return skipped_text(self.skipped, limit)

    def mean(self, method: str) -> dict:
        """Metric name -> mean over images for one method."""
        return dict(self.methods[method]["mean"])

    def to_dict(self) -> dict:
        settings = {**self.settings, "units": self.units(), "inverted_meaning": INVERTED_MEANING}
        out = {"dataset": self.dataset, "root": self.root, "n_images": self.n_images,
               "skipped": self.skipped, "command": self.command, "settings": settings,
               "methods": self.methods}
        if self.temporal:
            out["temporal"] = self.temporal
        return out

    def units(self) -> dict:
        """What every number of the report is in, by key (``results.json``'s ``settings.units``;
        ``results.csv`` columns of the same names hold the same numbers). Where methods differ
        (rmse, sq_rel of a relative method under ``--align none``; scale and shift by kind and
        alignment) the value names the methods of each unit."""
        s = self.settings
        depth = {m: "m" if _in_metres(r, s) else "prediction units" for m, r in self.methods.items()}
        raw = [m for m, u in depth.items() if u != "m"]
        why = (" (a relative prediction that --align none leaves unaligned, scored as if it were metres)"
               if raw else "")
        scale, shift = self._fit_units()
        out = {
            "depth": "m: ground truth is metric z-depth along the optical axis (larger = farther); relative "
                     "predictions (larger = farther, any scale) are aligned to it in m (not under --align none: "
                     "their own units), metric ones are in m",
            "abs_rel": "fraction (unitless): mean |pred - gt| / gt",
            "sq_rel": _per_method(depth) + why + ": mean (pred - gt)^2 / gt",
            "rmse": _per_method(depth) + why + ": sqrt(mean (pred - gt)^2)",
            "rmse_log": "unitless (natural log of the depth ratio): sqrt(mean (ln pred - ln gt)^2)",
            "log10": "unitless (log10 of the depth ratio): mean |log10 pred - log10 gt|",
            "silog": "unitless (natural log): 10 sqrt(mean d^2 - 0.85 mean(d)^2), d = ln pred - ln gt",
            "si_mse": "unitless (natural log): 0.5 var(ln pred - ln gt)",
            **{f"a{k}": f"fraction of the valid pixels, in [0, 1]: max(pred/gt, gt/pred) < 1.25^{k}"
               for k in (1, 2, 3)},
            "pearson": "unitless correlation in [-1, 1] of the prediction before alignment (oriented as "
                       "depth) with gt; < 0 = the method's depth order is inverted",
            "spearman": "unitless rank correlation in [-1, 1], as pearson",
            "n_valid": "pixels (valid ground truth scored; a method's mean row: summed over its images)",
            "scale": scale + ("" if scale == "1 (not fitted)" else
                              "; < 0 = the alignment inverted the method's depth order on that image (its "
                              "\"inverted\": true; see inverted_meaning)"),
            "shift": shift,
            "max_depth": "m", "min_depth": "m",
            "files": "results.csv and results.json hold every number in these units (the csv header names "
                     "none: its columns are these keys); results.md states them in its headers and notes",
        }
        if self.temporal:
            out["flicker"] = ("fraction (unitless): mean over consecutive frames of |D~_{k+1} - D_k| / D_k "
                              "(temporal.note)")
        return out

    def _fit_units(self) -> tuple:
        """(scale unit, shift unit) of the per-image alignments, naming the methods where they differ."""
        s = self.settings
        fits = {m: [_fit_units(k, s["align"] if k == "relative" else s["align_metric"], s.get("sparse_fit"))
                    for k in r["kind"].split("/")] for m, r in self.methods.items()}
        return tuple(_per_method({m: " or ".join(dict.fromkeys(f[i] for f in v)) for m, v in fits.items()})
                     for i in (0, 1))

    def inverted_text(self) -> list:
        """One line per method whose alignment came out with a negative scale on some image (its
        depth order inverted there; the error metrics of those images score the inverted
        prediction); empty when none did."""
        out = []
        for m, r in self.methods.items():
            imgs = [row["image"] for row in r["images"] if row["inverted"]]
            if imgs:
                shown = ", ".join(imgs[:5]) + (f", and {len(imgs) - 5} more" if len(imgs) > 5 else "")
                out.append(f"{m}: aligned with a negative scale on {len(imgs)} of {_images(len(r['images']))} "
                           f"({shown}; its depth order inverted, so those images' error metrics score the "
                           "reversed prediction)")
        return out

    def to_json(self) -> str:
        """The report as standard JSON: a NaN or infinite number (a flicker with no pair, an
        uncapped ``max_depth``) is written as ``null``, never as ``NaN`` / ``Infinity``, which
        strict JSON readers refuse."""
        from .io import json_text

        return json_text(self.to_dict())

    def to_markdown(self) -> str:
        s = self.settings
        # rmse and sq_rel are in metres unless a relative prediction was left unaligned (--align none)
        raw = [m for m, r in self.methods.items() if not _in_metres(r, s)]
        scale_unit, shift_unit = self._fit_units()
        inverted = self.inverted_text()
        unit = "m" if not raw else "pred. units" if len(raw) == len(self.methods) else "m / pred. units"
        n_skip = len(self.skipped)
        lines = [
            f"# Evaluation: {self.dataset}", "",
            f"- data: `{self.root}` ({_images(self.n_images)} scored" + (f", {n_skip} skipped" if n_skip else "")
            + f"); command: `{self.command}`",
            *([f"- {_images(n_skip)} skipped: {self.skipped_text()}; not scored, so every mean is over the "
               f"{_images(self.n_images)} scored"] if n_skip else []),
            "- scores: **mean over images of per-image metrics**, on pixels with valid ground truth "
            f"(> 0, finite{', <= %g m' % s['max_depth'] if s['max_depth'] else ''}); "
            f"relative predictions aligned by `{s['align']}`, metric ones by `{s['align_metric']}`; "
            f"aligned depth clipped to [{s['min_depth']:g}, "
            + (f"{s['max_depth']:g}" if s['max_depth'] else
               "each image's deepest ground truth" if "lstsq-disp" in (s['align'], s['align_metric']) else "inf")
            + "] m" + ("; `lstsq-disp` takes predictions as disparity-like (larger = nearer; its scale and "
                       "shift are in 1/m)" if "lstsq-disp" in (s['align'], s['align_metric']) else ""),
            f"- prior options: patch {s.get('patch') or 'default'}, smooth {s.get('smooth') or 'default'} "
            "(default = each prior's own)",
            "- pearson/spearman: correlation of the prediction *before* alignment with ground truth "
            "(an inverted method scores < 0; a constant one 0); silog = 10 sqrt(mean d² - 0.85 mean(d)²), "
            "si_mse = 0.5 var(d), d = ln pred - ln gt (see `uwprior.metrics`); ↓ lower is better, "
            "↑ higher is better",
            *([f"- rmse, sq_rel: metres, but in the prediction's own units for {', '.join(raw)} (relative "
               "predictions, which `--align none` leaves unaligned)"] if raw and len(raw) < len(self.methods)
              else []),
            f"- units: abs_rel and a1-a3 are fractions; rmse_log, log10, silog, si_mse, pearson and spearman "
            f"are unitless; per-image scale: {scale_unit} ({INVERTED_MARK} where < 0); shift: {shift_unit}. "
            "results.csv and "
            "results.json hold the same numbers in the units listed under `settings.units` in results.json "
            "(the csv header names no unit)", "",
            "## Mean over images", "",
            "| method | kind | align | " + " | ".join(_heads(unit)) + " |",
            "|---|---|---|" + "---|" * len(METRIC_NAMES),
        ]
        for m, r in self.methods.items():
            label = f"{m} (baseline)" if r.get("source") == "baseline" else m
            lines.append(f"| {label} | {r['kind']} | {r['align']} | "
                         + " | ".join(_fmt(r["mean"][k]) for k in METRIC_NAMES) + " |")
        if inverted:  # after a blank line: mean_table() (the console's table) stops before these
            lines += ["", *(f"- {INVERTED_MARK} {t}" for t in inverted)]
        lines += ["", "## Per image", ""]
        for m, r in self.methods.items():
            heads = _heads("m" if _in_metres(r, s) else "pred. units")
            lines += [f"### {m}", "", "| image | n_valid | scale | shift | " + " | ".join(heads) + " |",
                      "|---|---|---|---|" + "---|" * len(METRIC_NAMES)]
            flipped = False
            for row in r["images"]:
                mark = f" {INVERTED_MARK}" if row["inverted"] else ""
                flipped |= bool(mark)
                lines.append(f"| {row['image']} | {row['n_valid']} | {row['scale']:.4g}{mark} | {row['shift']:.4g} | "
                             + " | ".join(_fmt(row[k]) for k in METRIC_NAMES) + " |")
            if flipped:
                lines += ["", f"{INVERTED_MARK} {INVERTED_MEANING}"]
            lines.append("")
        if self.temporal:
            lines += _temporal_markdown(self.temporal)
        elif s.get("temporal_note"):
            lines += ["## Temporal consistency", "", s["temporal_note"], ""]
        return "\n".join(lines) + "\n"

    def mean_table(self) -> str:
        """The "Mean over images" markdown table alone."""
        return self.to_markdown().split("## Mean over images\n\n", 1)[1].split("\n\n", 1)[0]

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        # source (prior, baseline, network, ...) last, so that older readers' columns keep their places;
        # the "mean" row's n_valid is the sum over its images
        w.writerow(["method", "image", "kind", "align", "n_valid", "scale", "shift", *METRIC_NAMES, "source"])
        for m, r in self.methods.items():
            src = r.get("source", "")
            w.writerow([m, "mean", r["kind"], r["align"], r["n_valid"], "", "",
                        *(repr(r["mean"][k]) for k in METRIC_NAMES), src])
            for row in r["images"]:
                w.writerow([m, row["image"], r["kind"], r["align"], row["n_valid"], repr(row["scale"]),
                            repr(row["shift"]), *(repr(row[k]) for k in METRIC_NAMES), src])
        return buf.getvalue()

    def figure(self, path, *, overwrite: bool = False):
        """Write the evaluation grid (:func:`uwprior.figures.evaluation_figure`) as PNG."""
        from .figures import evaluation_figure

        return evaluation_figure(self, path, overwrite=overwrite)

    def summary(self, path, *, overwrite: bool = False):
        """Write the per-method bar chart (:func:`uwprior.figures.summary_figure`) as PNG."""
        from .figures import summary_figure

        return summary_figure(self, path, overwrite=overwrite)

    def write(self, folder, *, overwrite: bool = False) -> list:
        """Write :data:`REPORT_FILES` into ``folder`` (each atomically); returns their paths."""
        from pathlib import Path

        from .io import save_text

        folder = Path(folder)
        paths = [save_text(folder / "results.md", self.to_markdown(), overwrite=overwrite),
                 save_text(folder / "results.csv", self.to_csv(), overwrite=overwrite),
                 save_text(folder / "results.json", self.to_json(), overwrite=overwrite)]
        if self.figure_rows:
            paths.append(self.figure(folder / "figure.png", overwrite=overwrite))
        paths.append(self.summary(folder / "summary.png", overwrite=overwrite))
        return paths


#: Marker of an image aligned with a negative scale in ``results.md``, and what it means.
INVERTED_MARK = "†"
INVERTED_MEANING = ("negative scale: the alignment fitted this method's prediction with its direction reversed "
                    "(its larger values taken as nearer; with lstsq-disp, as farther), so the method's depth "
                    "order, read as the alignment declares it, is inverted on this image, and its error metrics "
                    "(abs_rel ... a3, si_mse) are those of the reversed prediction; pearson and spearman, taken "
                    "before alignment, show the method's own order")


def _fit_units(kind: str, align: str, sparse_fit) -> tuple:
    """(scale unit, shift unit) of the alignment ``align`` of a ``kind`` ("relative"/"metric")
    prediction (:func:`uwprior.metrics.align`: depth = scale * pred + shift, or 1 / (scale * pred
    + shift) for lstsq-disp)."""
    per = "prediction unit" if kind == "relative" else "m of prediction"
    if align == "none":
        return "1 (not fitted)", "0 (not fitted)"
    if align == "lstsq-disp":
        return f"1/m per {per} (fitted in inverse depth)", "1/m"
    if align == "median" or (align == "sparse" and sparse_fit == "scale"):
        return f"m per {per}", "0 (not fitted)"
    return f"m per {per}", "m"


def _per_method(units: dict) -> str:
    """``{method: unit}`` as one unit when all agree, else ``"unit for a, b; unit2 for c"``."""
    groups: dict = {}
    for m, u in units.items():
        groups.setdefault(u, []).append(m)
    if len(groups) <= 1:
        return next(iter(groups), "")
    return "; ".join(f"{u} for {', '.join(ms)}" for u, ms in groups.items())


def _heads(unit: str) -> list:
    """Table headers of :data:`METRIC_NAMES`: the unit of the errors in depth and which way is better."""
    arrow = {-1: "↓", 1: "↑"}
    return [f"{k}{f' ({unit})' if k in ('rmse', 'sq_rel') else ''} {arrow[BETTER[k]]}" for k in METRIC_NAMES]


def _in_metres(summary: dict, settings: dict) -> bool:
    """Whether a method's scored depth is in metres: metric predictions, and relative ones aligned
    to the ground truth (every alignment but "none" maps them to metres)."""
    return not ("relative" in summary["kind"].split("/") and settings["align"] == "none")


def _images(n: int) -> str:
    return f"{n} image{'s' if n != 1 else ''}"


def skipped_text(skipped: list, limit: int | None = None) -> str:
    """``[{"image", "reason"}]`` as ``"name (reason), ..."``, at most ``limit`` named (then "and N more")."""
    shown = skipped if limit is None else skipped[:limit]
    text = ", ".join(f"{r['image']} ({r['reason']})" for r in shown)
    return text + (f", and {len(skipped) - len(shown)} more" if len(shown) < len(skipped) else "")


def _temporal_markdown(t: dict) -> list:
    lines = ["## Temporal consistency (sequence)", "",
             f"- {t['note']}", f"- ground truth itself scores {_fmt(t['ground_truth'])} (interpolation floor)", "",
             "| method | flicker ↓ | pairs | sequence scale | sequence shift |", "|---|---|---|---|---|"]
    for m, r in t["methods"].items():
        lines.append(f"| {m} | {_fmt(r['flicker'])} | {r['n_pairs']} | {r['scale']:.4g} | {r['shift']:.4g} |")
    return lines + [""]


#: ``depth_units`` of a ``dataset.json`` -> the ``depth_scale`` that turns such files into metres
#: (what :func:`check_depth_meta` checks the stated scale against; other units need a scale)
DEPTH_UNIT_SCALES = {"m": 1.0, "metre": 1.0, "metres": 1.0, "meter": 1.0, "meters": 1.0, "cm": 100.0,
                     "mm": 1000.0}
#: ``depth_kind`` values of a ``dataset.json`` that are z-depth along the optical axis, what every
#: score assumes (range along the ray, disparity or inverse depth are not)
Z_DEPTH_KINDS = ("z", "z-depth", "depth")


def check_depth_meta(ds) -> None:
    """Refuse a dataset whose ``dataset.json`` states ground truth the scores would misread
    (:class:`InputError`, one line): ``depth_units`` other than metres without a ``depth_scale``
    (the files would be taken as metres), a ``depth_scale`` that contradicts stated units other
    than metres (e.g. "mm" with 1), or a ``depth_kind`` that is not z-depth (:data:`Z_DEPTH_KINDS`)."""
    meta = getattr(ds, "meta", None) or {}
    where = f"{ds.root}/dataset.json"
    units, scale = meta.get("depth_units"), meta.get("depth_scale")
    if units is not None:
        factor = DEPTH_UNIT_SCALES.get(str(units).strip().lower())
        if scale is None and factor != 1.0:
            raise InputError(f"{where}: depth_units {units!r} but no depth_scale: the depth files would be read as "
                             "metres; give the depth_scale that divides them into metres (e.g. 1000 for mm)")
        # "m" with a scale is left alone: it may name the unit after scaling, which is what the scores take
        if scale is not None and factor not in (None, 1.0) and float(scale) != factor:
            raise InputError(f"{where}: depth_units {units!r} and depth_scale {scale:g} disagree (depth in {units} "
                             f"is divided by {factor:g} to give metres)")
    kind = meta.get("depth_kind")
    if kind is not None and str(kind).strip().lower() not in Z_DEPTH_KINDS:
        raise InputError(f"{where}: depth_kind {kind!r}: the scores need z-depth along the optical axis in metres, "
                         f"larger = farther (depth_kind {', '.join(map(repr, Z_DEPTH_KINDS))}); convert the "
                         "ground truth first")


def sequence_geometry(ds, shape: tuple):
    """``(poses, K)`` of a sequence folder: (N, 4, 4) camera-to-world poses of ``poses.txt`` (one per
    frame) and the 3x3 intrinsics of ``dataset.json`` in pixels of frames of ``shape`` (H, W)
    (:func:`uwprior.io.pinhole_from_meta`: rescaled when the entry states another ``width`` and
    ``height``). None when the folder has no ``poses.txt`` or no ``intrinsics`` object; an
    :class:`InputError` (one line) for a ``poses.txt`` or an intrinsics entry that cannot be used."""
    from .io import pinhole_or_error
    from .synth.camera import read_poses

    intr = ds.intrinsics if hasattr(ds, "intrinsics") else None
    path = ds.root / "poses.txt"
    if not path.is_file() or not isinstance(intr, dict):
        return None
    pin = pinhole_or_error(intr, shape, where=f"{ds.root}/dataset.json")
    try:
        with np.errstate(invalid="ignore", divide="ignore"):  # an all-zero quaternion: NaN, refused below
            poses = read_poses(path)
    except ValueError as exc:  # a word or a short line: np.loadtxt's own message
        raise InputError(f"{path}: cannot read the poses ({exc})") from None
    bad = ~np.isfinite(poses).all(axis=(1, 2))
    if bad.any():
        raise InputError(f"{path}: pose {int(np.argmax(bad)) + 1} of {len(poses)} is not a pose (a NaN or inf, "
                         "or an all-zero quaternion)")
    if len(poses) != len(ds.stems):
        raise InputError(f"{path}: {len(poses)} poses for {len(ds.stems)} frames")
    fx, fy, cx, cy = pin
    return poses, np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def sequence_temporal(ds, per_image: list, methods: dict, *, max_depth, min_depth, align: str = "lstsq") -> dict:
    """Flicker (:func:`uwprior.metrics.sequence_flicker`, pose correspondence) of every method on a
    sequence folder (``poses.txt``, intrinsics in ``dataset.json``; :func:`sequence_geometry`), from
    the per-image rows' kept ``_depth`` maps; ``{}`` for a folder that is not a sequence. ``align``:
    the alignment of relative predictions; under "lstsq-disp" they are disparity-like and the one
    sequence fit is in inverse depth, as the per-image one."""
    from .metrics import sequence_flicker

    if len(per_image) < 2:
        return {}
    shape = next(iter(per_image[0]["methods"].values()))["_depth"].shape  # resized to the ground truth's
    geometry = sequence_geometry(ds, shape)
    if geometry is None:
        return {}
    poses, K = geometry
    index = {s: i for i, s in enumerate(ds.stems)}
    P = poses[[index[r["stem"]] for r in per_image]]
    gts = [ds.load(r["stem"]).depth for r in per_image]
    out = {"methods": {}, "max_depth": max_depth,
           "note": "flicker = mean over consecutive frames of |D~_{k+1} - D_k| / D_k, D~_{k+1} = frame k+1's "
                   "depth at the point where frame k's pixel lands (from frame k's ground-truth depth and the "
                   "poses; occluded and moving pixels dropped) times the true depth change z_k / z_{k+1}; "
                   "relative predictions get ONE least-squares scale and shift for the whole sequence "
                   + ("in inverse depth (lstsq-disp: disparity-like predictions; scale and shift in 1/m) "
                      if align == "lstsq-disp" else "")
                   + "(so per-frame scale changes count; a constant map does not score 0)"}
    steps = np.diff([index[r["stem"]] for r in per_image])
    if (steps > 1).any():  # frames skipped (on_invalid="skip"): their neighbours are paired across the gap
        out["note"] += (f"; {int((steps > 1).sum())} of {len(steps)} pairs span a skipped frame (the poses "
                        "still give the correspondence, over a longer baseline)")
    out["ground_truth"] = sequence_flicker(gts, gts, poses=P, K=K, kind="metric", max_depth=max_depth)["flicker"]
    for name in methods:
        depths = [r["methods"][name]["_depth"] for r in per_image]
        kind = "metric" if per_image[0]["methods"][name]["kind"] == "metric" else "relative"
        r = sequence_flicker(depths, gts, poses=P, K=K, kind=kind, max_depth=max_depth, min_depth=min_depth,
                             disparity=align == "lstsq-disp")
        out["methods"][name] = {k: r[k] for k in ("flicker", "n_pairs", "scale", "shift", "per_pair")}
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.3f}"
    return str(v)


# -------------------------------------------------------------------------------- scoring
_STATE: dict = {}


def _init(root: str, methods: dict, config: dict) -> None:
    """Open the dataset and keep the methods once per (worker) process."""
    from .io import open_dataset

    _STATE.clear()
    _STATE.update(dataset=open_dataset(root), methods=methods, config=config)


def _panel(a, shape, *, rgb: bool = False):
    """Downsample a map for the figure (nearest for depth so invalid 0s stay unmixed)."""
    import cv2

    h, w = shape
    f = min(1.0, FIGURE_PANEL / max(h, w))
    if f == 1.0:
        return a
    size = (max(1, round(w * f)), max(1, round(h * f)))
    return cv2.resize(a, size, interpolation=cv2.INTER_AREA if rgb else cv2.INTER_NEAREST)


#: an image with fewer valid ground-truth pixels than this is not scored (``on_invalid``)
MIN_SCORED_PIXELS = 16


def _score_image(stem: str, keep_figure: bool) -> dict:
    """All methods on one image: per-method metrics (+ figure panels when ``keep_figure``).
    ``{"stem", "skipped": reason}`` when the image has too little valid depth to score and
    ``config["on_invalid"] == "skip"`` (else :class:`InputError`)."""
    from .metrics import evaluate_depth, valid_mask

    cfg, ds = _STATE["config"], _STATE["dataset"]
    sample = ds.load(stem)
    gt = sample.depth
    values = gt[valid_mask(gt, max_depth=cfg["max_depth"])]  # the scorer's own mask: finite, > 0, <= max_depth
    n_valid = values.size
    flat = n_valid > 0 and float(values.max()) == float(values.min())
    if n_valid < MIN_SCORED_PIXELS or flat:
        # too few pixels, or one depth everywhere: an aligned prediction scores (near) perfect
        # whatever it is, which would flatter every method in the mean
        beyond = "" if cfg["max_depth"] is None else f" up to max_depth {cfg['max_depth']:g} m"
        deeper = (cfg["max_depth"] is not None and n_valid == 0
                  and bool((valid_mask(gt) & (gt > cfg["max_depth"])).any()))
        # the reason (listed in the report when skipped) holds no parentheses: it is shown as "name (reason)"
        why, hint = ((f"every valid depth pixel lies beyond max_depth {cfg['max_depth']:g} m",
                      " (nothing to score; raise --max-depth or leave this image out)") if deeper else
                     (f"no valid depth pixel{beyond}, all 0, NaN or inf", "") if n_valid == 0 else
                     (f"only {n_valid} valid depth pixel{'s' if n_valid != 1 else ''}{beyond}, fewer than "
                      f"{MIN_SCORED_PIXELS}", "") if not flat else
                     (f"the valid ground truth is one depth everywhere, {float(values[0]):g} m: nothing to "
                      "rank or align", ""))
        if cfg["on_invalid"] == "skip":
            return {"stem": stem, "skipped": why}
        raise InputError(f"{ds.root}/depth/{ds.depth_paths[stem].name}: {why}{hint}; "
                         "--skip-invalid (on_invalid='skip') scores the other images and lists this one")
    out = {"stem": stem, "methods": {}, "figure": None}
    panels = {}
    for name, fn in _STATE["methods"].items():
        try:
            if getattr(fn, "uses_sparse", False):   # a completion method: image + its sparse ranges
                if sample.sparse is None:
                    raise InputError(f"no sparse/{stem}.csv (method {name} completes sparse ranges)")
                res = as_depth_result(fn(sample.rgb, sample.sparse))
            else:
                res = as_depth_result(fn(sample.rgb))
            align = cfg["align"] if res.kind == "relative" else cfg["align_metric"]
            metrics, aligned = evaluate_depth(
                np.asarray(res.depth, dtype=np.float32), gt, align=align, max_depth=cfg["max_depth"],
                min_depth=cfg["min_depth"], sparse=sample.sparse, sparse_shift=cfg["sparse_shift"],
                return_aligned=True)
        except InputError as exc:
            raise InputError(f"{ds.root.name}/{stem}, method {name}: {exc}") from None
        metrics["kind"] = res.kind
        if cfg.get("keep_depth"):  # a sequence: flicker needs every frame's prediction
            from .metrics import resize_to

            metrics["_depth"] = resize_to(np.asarray(res.depth, dtype=np.float32), gt.shape)
        out["methods"][name] = metrics
        if keep_figure:
            panels[name] = _panel(aligned, gt.shape)
    if keep_figure:
        out["figure"] = {"rgb": _panel(sample.rgb, gt.shape, rgb=True), "gt": _panel(gt, gt.shape),
                         "methods": panels}
    return out


def _summaries(per_image: list, methods: dict, sources: dict) -> dict:
    out = {}
    for name, fn in methods.items():
        rows = [{"image": r["stem"], **r["methods"][name]} for r in per_image]
        mean = {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES}
        # inverted: the fit reversed the method's direction (metrics left as they are; flagged)
        images = [{**{k: v for k, v in r.items() if k not in ("kind", "align")}, "inverted": bool(r["scale"] < 0)}
                  for r in rows]
        out[name] = {"source": sources.get(name, getattr(fn, "source", "custom")),
                     "kind": "/".join(sorted({r["kind"] for r in rows})),
                     "align": "/".join(sorted({r["align"] for r in rows})),
                     "n_images": len(rows), "n_valid": int(sum(r["n_valid"] for r in rows)),
                     "n_inverted": sum(r["inverted"] for r in images),
                     "mean": mean, "images": images}
    return out


def evaluate(dataset, methods: dict, *, align: str = "lstsq", align_metric: str = "none",
             max_depth: float | None = None, min_depth: float = MIN_DEPTH, sparse_fit: str = "scale-shift",
             max_images: int | None = None, figure_rows: int = 0, on_invalid: str = "error",
             workers: int = 1, progress: bool = False, sources: dict | None = None,
             settings: dict | None = None, command: str = "") -> Report:
    """Score ``methods`` on one dataset folder.

    Parameters
    ----------
    dataset : path or :class:`uwprior.io.Dataset`
        A dataset folder (``rgb/``, ``depth/``, optional ``sparse/``; :func:`uwprior.io.open_dataset`).
    methods : dict
        ``{name: fn}``, ``fn(rgb float32 HxWx3 [0, 1]) -> DepthResult | PriorResult``.
    align, align_metric : str
        Alignment (:data:`uwprior.metrics.ALIGNMENTS`) of relative and of metric predictions
        (``align_metric="same"``: as ``align``).
    max_depth, min_depth : float
        Ground truth above ``max_depth`` m is not scored; aligned predictions are clipped to
        [min_depth, max_depth].
    sparse_fit : str
        For ``"sparse"`` alignment: ``"scale-shift"`` (trimmed lstsq) or ``"scale"``.
    max_images : int, optional
        Score only the first ``max_images`` images (in stem order).
    figure_rows : int
        Images kept for :meth:`Report.figure`, evenly spaced (0 = none).
    on_invalid : str
        An image without enough valid depth to score (fewer than :data:`MIN_SCORED_PIXELS` pixels
        that are finite, > 0 and, with ``max_depth``, no farther; or one depth on all of them):
        ``"error"`` (:class:`InputError`) or ``"skip"`` (left out of every mean and listed, with
        the reason, in :attr:`Report.skipped`).
    workers : int
        Processes over images (spawned; ``methods`` must then be picklable).
    sources : dict, optional
        Method name -> where it comes from ("prior", "network", ...) for the report; default the
        method's ``source`` attribute.
    settings, command : optional
        Extra settings and the command line, recorded in the report.
    """
    from .io import open_dataset

    if not methods:
        raise InputError("no method to evaluate")
    if on_invalid not in ("error", "skip"):
        raise ValueError(f"on_invalid must be 'error' or 'skip', got {on_invalid!r}")
    if workers < 1:
        raise InputError("workers must be >= 1")
    if not 0 < min_depth < np.inf or (max_depth is not None and not max_depth > min_depth):
        raise InputError("need 0 < min_depth < max_depth, min_depth finite")
    ds = dataset if hasattr(dataset, "stems") and hasattr(dataset, "load") else open_dataset(dataset)
    check_depth_meta(ds)
    align_metric = align if align_metric == "same" else align_metric
    stems = ds.stems if max_images is None else ds.stems[:max_images]
    if "sparse" in (align, align_metric):
        missing = [s for s in stems if s not in ds.sparse_paths]
        if missing:
            raise InputError(f"{ds.root}: --align sparse needs sparse/<stem>.csv; missing for "
                             f"{len(missing)} image(s), e.g. '{missing[0]}'")
    config = {"align": align, "align_metric": align_metric, "max_depth": max_depth, "min_depth": min_depth,
              "sparse_shift": sparse_fit == "scale-shift", "on_invalid": on_invalid}
    shown = set()
    if figure_rows > 0:
        shown = set(np.unique(np.linspace(0, len(stems) - 1, min(figure_rows, len(stems))).round().astype(int)))
    config["keep_depth"] = (ds.root / "poses.txt").is_file()
    if config["keep_depth"] and stems:  # a poses.txt or intrinsics that cannot be used: refused before the scoring
        sequence_geometry(ds, ds.load(stems[0]).depth.shape)
    tasks = [(s, j in shown) for j, s in enumerate(stems)]
    results = _run(str(ds.root), methods, config, tasks, workers=workers, progress=progress)
    per_image = [results[s] for s in stems if "skipped" not in results[s]]
    skipped = [{"image": s, "reason": results[s]["skipped"]} for s in stems if "skipped" in results[s]]
    if not per_image:
        raise InputError(f"{ds.root}: no image with valid depth to score; skipped {skipped_text(skipped, 3)}")
    temporal = (sequence_temporal(ds, per_image, methods, max_depth=max_depth, min_depth=min_depth, align=align)
                if config["keep_depth"] else {})
    for r in per_image:
        for m in r["methods"].values():
            m.pop("_depth", None)
    report_settings = {k: config[k] for k in ("align", "align_metric", "max_depth", "min_depth")}
    report_settings.update(settings or {})
    report_settings["sparse_fit"] = sparse_fit
    report_settings["on_invalid"] = on_invalid
    report_settings["aggregation"] = "mean over images of per-image metrics (valid ground-truth pixels only)"
    if not temporal and str(getattr(ds, "meta", {}).get("kind", "")) == "sequence":
        report_settings["temporal_note"] = ("No flicker: this sequence folder lacks poses.txt or intrinsics in "
                                            "dataset.json, which the pose correspondence needs.")
    return Report(dataset=ds.root.resolve().name, root=str(ds.root), n_images=len(per_image),
                  settings=report_settings, methods=_summaries(per_image, methods, sources or {}),
                  command=command, figure_rows=[r for r in per_image if r["figure"] is not None],
                  temporal=temporal, skipped=skipped)


def _run(root: str, methods: dict, config: dict, tasks: list, *, workers: int, progress: bool) -> dict:
    from tqdm import tqdm

    results: dict = {}
    bar = tqdm(total=len(tasks), desc="evaluate", unit="img", disable=None if progress else True)
    try:
        if workers == 1 or len(tasks) < 2:
            _init(root, methods, config)
            for stem, keep in tasks:
                results[stem] = _score_image(stem, keep)
                bar.update()
        else:
            import multiprocessing

            n = min(workers, len(tasks), os.cpu_count() or 1)
            # spawn, not fork: numba and torch thread pools are not fork-safe
            with ProcessPoolExecutor(max_workers=n, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=_init, initargs=(root, methods, config)) as pool:
                futures = {pool.submit(_score_image, *t): t[0] for t in tasks}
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
    return results


__all__ = ["evaluate", "Report", "PriorMethod", "BaselineMethod", "prior_methods", "REPORT_FILES"]


#: The sparse robustness protocol: point counts (random subsets) and the range noise of the last row.
ROBUSTNESS_COUNTS = (300, 100, 30, 10)
ROBUSTNESS_NOISE = 0.05


def sparse_robustness(dataset, methods: dict, *, counts=ROBUSTNESS_COUNTS, noise: float = ROBUSTNESS_NOISE,
                      draws: int = 3, max_depth: float | None = 10.0, on_invalid: str = "error",
                      progress: bool = False) -> dict:
    """Completion methods with fewer and noisier points: mean metrics over images and draws.

    ``methods``: ``{name: fn}`` of completion methods (``uses_sparse`` and a ``variant(subset=,
    noise=, seed=)`` copy, e.g. :class:`CompletionMethod`). For every count, ``draws`` seeded random
    subsets per image; then all points with ``noise`` multiplicative range noise. Scored as metric
    depth with no alignment; ``on_invalid`` as for :func:`evaluate`. Returns ``{"rows": [{"method",
    "points", "noise", "abs_rel", "rmse", "a1", "n_draws"}], "markdown": str, "n_images": int,
    "skipped": [{"image", "reason"}]}`` (the markdown names the skipped images).
    """
    rows = []
    cases = [(k, 0.0) for k in counts] + [(None, noise)]
    # every case, method and draw in one pass over the images (each image is read once)
    variants = {f"{name}#{ci}#{d}": fn.variant(subset=k, noise=nz, seed=d)
                for ci, (k, nz) in enumerate(cases) for name, fn in methods.items() for d in range(draws)}
    rep = evaluate(dataset, variants, align="none", align_metric="none", max_depth=max_depth,
                   on_invalid=on_invalid, progress=progress)
    for ci, (k, nz) in enumerate(cases):
        for name in methods:
            means = [rep.methods[f"{name}#{ci}#{d}"]["mean"] for d in range(draws)]
            rows.append({"method": name, "points": "all" if k is None else k, "noise": nz,
                         **{m: float(np.mean([x[m] for x in means])) for m in ("abs_rel", "rmse", "a1")},
                         "n_draws": draws})
    lines = ["| method | points | range noise | abs_rel | rmse (m) | a1 |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['method']} | {r['points']} | {100 * r['noise']:.0f} % | {r['abs_rel']:.4f} | "
              f"{r['rmse']:.3f} | {r['a1']:.3f} |" for r in rows]
    if rep.skipped:
        lines += ["", f"{_images(rep.n_images)} scored; {_images(len(rep.skipped))} skipped: {rep.skipped_text()}"]
    return {"rows": rows, "markdown": "\n".join(lines) + "\n", "n_images": rep.n_images, "skipped": rep.skipped}
