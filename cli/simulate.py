"""``uwdepth simulate``: synthetic underwater data with exact ground truth, or a teaching figure.

Data: ``--procedural N`` (N independent procedural seabed views), ``--sequence N`` (one camera
path of N frames with ``poses.txt``) or ``--rgbd DIR`` (the in-air RGB-D frames of a dataset
folder rendered in water), written to ``--out DIR`` in the dataset-folder layout (``rgb/``,
``depth/`` float32 TIFF z-depth in metres, ``transmission/``, ``meta/``, ``dataset.json``).

Figure: ``--teach IMAGE --depth DEPTH --out FILE.png``: one scene at several distances in several
water types, transmission per channel against distance, and the attenuation degree AD against
depth (the idea behind ULAD-Depth's Fig. 2).
"""

from __future__ import annotations

from pathlib import Path

from ._args import nonneg_int, positive_float, positive_int

HELP = "render synthetic underwater data (procedural seabed, sequences, RGB-D) or a teaching figure"


def add_arguments(p) -> None:
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--procedural", type=positive_int, metavar="N", help="N independent procedural seabed views")
    src.add_argument("--sequence", type=positive_int, metavar="N", help="one camera sequence of N frames (with poses.txt)")
    src.add_argument("--rgbd", metavar="DIR", help="in-air RGB-D dataset folder to render in water")
    src.add_argument("--teach", metavar="IMAGE", help="in-air image for the teaching figure (needs --depth)")
    p.add_argument("--out", required=True, help="output dataset folder (or FILE.png with --teach)")
    p.add_argument("--water", default="random",
                   help="Jerlov type I, IA, IB, II, III, 1C, 3C, 5C, 7C, 9C, or 'random' (default); "
                        "with --teach a comma-separated list")
    p.add_argument("--beta", metavar="R,G,B", help="custom attenuation (1/m); needs --binf, replaces --water")
    p.add_argument("--binf", metavar="R,G,B", help="custom background light B_inf in [0, 1]")
    p.add_argument("--n", type=positive_int, default=None, help="--rgbd: number of frames (default: every frame once)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="random seed; everything is reproducible (default 0)")
    p.add_argument("--size", default="240x320", help="HxW of the frames (default 240x320; --rgbd: 'native' keeps it)")
    p.add_argument("--effects", default="random", choices=("random", "none", "default"),
                   help="camera/water effects: random per frame (default), none, or the defaults "
                        "(water only, 8-bit rounding)")
    p.add_argument("--model", choices=("simplified", "revised"), default=None,
                   help="force the image formation model (default: as --effects draws it)")
    p.add_argument("--kind", default=None, help="procedural scene kind: rocks, boulders, canyon, wall, reef, "
                                                "pilings, wreck, flat (default random)")
    p.add_argument("--mode", choices=("forward", "down", "survey", "facing", "lateral"), default=None,
                   help="camera looks forward or down (default: random of the two for --procedural, forward for --sequence); "
                        "survey: the wider survey layout (pitch -10..90; --procedural only); facing: level with or "
                        "looking up at a standing structure (pitch -30..15; --procedural only, best with --kind wall, "
                        "canyon, pilings or wreck); lateral: the camera looks "
                        "to one side of its track, moving sideways to its view (--sequence only)")
    p.add_argument("--sequences", type=positive_int, default=1,
                   help="--sequence: write this many sequences as seq_0000/, seq_0001/, ... (default 1)")
    p.add_argument("--fish", action="store_true", help="--sequence: add a moving fish and moving/ masks")
    p.add_argument("--speed", type=positive_float, default=0.15, help="--sequence: metres between frames (default 0.15)")
    p.add_argument("--views-per-scene", type=positive_int, default=1,
                   help="--procedural: views rendered from each scene (faster, less varied; default 1)")
    p.add_argument("--crops", metavar="DIR", help="folder of in-air images whose crops texture the seabed")
    p.add_argument("--encoding", choices=("linear", "srgb"), default="linear",
                   help="8-bit RGB encoding: linear light (default, matches the model) or sRGB")
    p.add_argument("--no-transmission", action="store_true", help="do not write transmission/")
    p.add_argument("--depth", metavar="DEPTH", help="--teach: depth map of IMAGE (metres or integer + --depth-scale)")
    p.add_argument("--depth-scale", type=positive_float, default=None,
                   help="--teach: integer depth / scale = metres (default: from the folder's dataset.json)")
    p.add_argument("--distances", default="1,3,6,12", help="--teach: median scene distances in metres")
    p.add_argument("--restore-panel", action="store_true",
                   help="--teach: also write <out>_restore.png (restored with true, offset and network depth)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output")


def _size(spec: str, allow_native: bool):
    from uwprior.errors import InputError

    if allow_native and spec == "native":
        return None
    try:
        h, w = (int(v) for v in spec.lower().split("x"))
    except ValueError:
        raise InputError(f"--size must be HxW like 240x320, got {spec!r}") from None
    from uwprior.io import MIN_SIDE

    if h < MIN_SIDE or w < MIN_SIDE or h > 4096 or w > 4096:  # every other command refuses < MIN_SIDE
        raise InputError(f"--size must be between {MIN_SIDE} and 4096 pixels per side, got {spec!r}")
    return h, w


def _floats(spec: str, name: str, n: int | None = 3) -> list:
    from uwprior.errors import InputError

    try:
        vals = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{name} must be comma-separated numbers, got {spec!r}") from None
    if n is not None and len(vals) not in (1, n):
        raise InputError(f"{name} needs 1 or {n} values, got {spec!r}")
    return vals


def _water(args):
    from uwprior.errors import InputError
    from uwprior.water import custom, get_water

    if args.beta or args.binf:
        if not (args.beta and args.binf):
            raise InputError("--beta and --binf go together")
        w = custom(_floats(args.beta, "--beta"), _floats(args.binf, "--binf"))
        return {"beta": w.beta.tolist(), "B_inf": w.B_inf.tolist()}
    if args.water.lower() == "random":
        return "random"
    get_water(args.water)  # validate the name now, before any work
    return args.water


def _teach_depth_scale(args):
    from uwprior.io import dataset_depth_scale

    return args.depth_scale if args.depth_scale is not None else dataset_depth_scale(args.depth)


def _run_teach(args) -> int:
    from uwprior.errors import InputError
    from uwprior.io import check_writable, read_depth, read_rgb
    from uwprior.teaching import teaching_figure

    if not args.depth:
        raise InputError("--teach needs --depth DEPTH (the depth map of the image)")
    out = Path(args.out)
    if out.suffix.lower() != ".png":
        raise InputError(f"--teach writes a PNG figure; --out must end in .png, got {out}")
    check_writable([out] + ([out.with_name(out.stem + "_restore.png")] if args.restore_panel else []),
                   overwrite=args.overwrite)
    if args.beta or args.binf:
        raise InputError("--teach shows Jerlov types (--water I,III,...); --beta/--binf apply to renders only")
    distances = _floats(args.distances, "--distances", None)
    if not distances:
        raise InputError(f"--distances: no distance given ({args.distances!r})")
    waters = [w.strip() for w in args.water.split(",") if w.strip()]
    if waters == ["random"]:
        waters = None
    elif any(w.lower() == "random" for w in waters):
        raise InputError("--water: 'random' cannot be mixed with named types for --teach")
    rgb = read_rgb(args.teach)
    depth = read_depth(args.depth, scale=_teach_depth_scale(args))
    teaching_figure(rgb, depth, out, waters=waters, distances_m=distances, overwrite=args.overwrite)
    print(f"wrote {out}")
    if args.restore_panel:
        from uwdepth.refine.infer import Predictor
        from uwprior.teaching import restoration_panel

        panel = out.with_name(out.stem + "_restore.png")
        restoration_panel(rgb, depth, panel, water=(waters or ["III"])[0],
                          network_depth=Predictor()(rgb).depth, overwrite=args.overwrite)
        print(f"wrote {panel}")
    return 0


def run(args) -> int:
    from uwprior.errors import InputError
    from uwprior.synth import write_dataset

    if args.teach:
        return _run_teach(args)
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise InputError(f"{out}: exists (pass --overwrite to replace it)")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    water = _water(args)
    effects = args.effects
    if args.model is not None:
        from uwprior.synth.render import Effects

        if effects == "random":
            raise InputError("--model needs --effects none or default (random effects draw the model per frame)")
        base = Effects.none() if effects == "none" else Effects()
        effects = dict(base.to_dict(), model=args.model)
    if args.kind is not None:
        from uwprior.synth.seabed import SCENE_KINDS

        if args.kind not in SCENE_KINDS:
            raise InputError(f"--kind must be one of {', '.join(SCENE_KINDS)}, got {args.kind!r}")
    if args.mode == "lateral" and args.sequence is None:
        raise InputError("--mode lateral is for --sequence only (a camera moving along a track)")
    if args.mode in ("survey", "facing") and args.procedural is None:
        raise InputError(f"--mode {args.mode} is for --procedural only")
    common = dict(water=water, effects=effects, seed=args.seed, encoding=args.encoding,
                  transmission=not args.no_transmission, crops_dir=args.crops, scene_kind=args.kind,
                  mode=args.mode, overwrite=args.overwrite, progress=True)
    if args.procedural is not None:
        path = write_dataset(out, kind="procedural", n=args.procedural, size=_size(args.size, False),
                             views_per_scene=args.views_per_scene, **common)
        n = args.procedural
    elif args.sequence is not None:
        path = write_dataset(out, kind="sequence", n=args.sequence, size=_size(args.size, False), fish=args.fish,
                             speed_m=args.speed, sequences=args.sequences, **common)
        n = args.sequence * args.sequences
    else:
        from uwprior.io import open_dataset, valid_mask

        ds = open_dataset(args.rgbd, require_depth=True)
        n = args.n if args.n is not None else len(ds)
        # every frame the render will use, before its progress bar starts: a gray image, 16-bit depth
        # without depth_scale or an all-invalid depth map is one line naming the file, no render
        for stem in ds.stems[:n]:
            sample = ds.load(stem)
            if not valid_mask(sample.depth).any():
                raise InputError(f"{ds.depth_paths[stem]}: no valid depth pixel (all 0, NaN, inf or negative)")
        path = write_dataset(out, kind="rgbd", n=n, size=_size(args.size, True), rgbd_dir=args.rgbd, **common)
    print(f"wrote {n} frame(s) to {path}")
    return 0
