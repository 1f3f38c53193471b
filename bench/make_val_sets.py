"""Render the two synthetic validation folders that choose checkpoints and recipes (issue 11).

    python bench/make_val_sets.py [--out runs/data] [--inair ../shared/data/inair]

Writes, reproducibly from fixed seeds (240x320, random camera/water effects):

* ``OUT/val_tum2``: the in-air ``slambook_tum2`` RGB-D frames rendered in random water, 60 frames,
  seed 99 — a scene kind (an indoor office) that no training render shows.
* ``OUT/val_murky``: procedural ``canyon`` / ``wall`` / ``pilings`` scenes in Jerlov III, 7C and 9C,
  8 frames of each of the 9 pairs (seeds 101-109, sRGB encoding), merged into one folder with
  stems ``<kind>_<water>_<i>``. These scene kinds are trained on; these seeds and this mix of
  murky water are not.

``--facing`` also writes ``OUT/val_facing``: 72 ``pilings`` views of the "facing" camera
(``uwdepth simulate --mode facing``: level with or looking up at the piles, seed 121), the one
folder whose depth does not follow the image row (issue 11: which recipe leaves the row shortcut?).
No training render uses these seeds or ``slambook_tum2``; flsea_dev is never used to choose.

``--gap`` also writes the four folders of the generalisation-gap check (issue 11: is the network
short of capacity, or of data like the validation scenes?), 72 frames each, 240x320, sRGB:

* ``OUT/gap_train_proc``, ``OUT/gap_train_survey``: the first 72 frames of the training folders
  ``proc_srgb`` (seed 2) and ``survey_srgb`` (seed 12, survey layout, two views per scene) of
  ``refine/weights/train_default.sh``, rendered again: frames the shipped models were trained on;
* ``OUT/gap_new_proc``, ``OUT/gap_new_survey``: the same generator and settings with seeds no
  training render uses (901, 902): new scenes from the training distribution.
  (Results: refine/weights/README.md, "Fit or generalisation?".)

The tables of refine/weights/README.md made before this script existed used folders rendered by
hand the same way: ``val_tum2`` is reproduced exactly (the shipped ``fused`` scores 0.162 / 0.678
on both); ``val_murky`` has the same scenes (the image-row baseline scores the same 0.257 / 0.689
on the first 60 frames, the old tables' ``--max-images``) but its RGB encoding was not recorded:
the shipped ``fused`` gets 0.240 / 0.678 here against the old table's 0.237 / 0.675.
Existing folders are kept (delete one to render it again).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

KINDS = ("canyon", "wall", "pilings")
WATERS = ("III", "7C", "9C")
PER_PAIR = 8
ENCODING = "srgb"


def make_tum2(out: Path, inair: Path) -> None:
    from uwprior import synth

    synth.write_dataset(out, kind="rgbd", n=60, seed=99, size=(240, 320), water="random",
                        rgbd_dir=inair / "slambook_tum2", encoding="srgb")


def make_murky(out: Path) -> None:
    from uwprior import synth

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        base, parts = None, []
        seed = 101
        for kind in KINDS:
            for water in WATERS:
                part = tmp / f"part_{kind}_{water}"
                synth.write_dataset(part, kind="procedural", n=PER_PAIR, seed=seed, size=(240, 320),
                                    water=water, scene_kind=kind, encoding=ENCODING)
                for sub in sorted(p for p in part.iterdir() if p.is_dir()):
                    (tmp / sub.name).mkdir(exist_ok=True)
                    for f in sub.iterdir():
                        shutil.move(str(f), tmp / sub.name / f"{kind}_{water}_{f.name}")
                meta = json.loads((part / "dataset.json").read_text())
                base = base or meta
                parts.append({"scene_kind": kind, "water": water, "seed": seed, "n_frames": PER_PAIR,
                              "stems": f"{kind}_{water}_000000 .. {kind}_{water}_{PER_PAIR - 1:06d}"})
                shutil.rmtree(part)
                seed += 1
        info = dict(base, name="val_murky", seed=None, n_frames=len(parts) * PER_PAIR,
                    water_request="per part", water=None, parts=parts,
                    note="made by bench/make_val_sets.py (9 procedural parts merged); validation "
                         "only, never trained on; per-frame water and camera in meta/<stem>.json")
        info.pop("intrinsics", None)  # the parts' cameras differ; see meta/<stem>.json
        (tmp / "dataset.json").write_text(json.dumps(info, indent=1))
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


GAP_SETS = {  # name: write_dataset keywords (the training folders' settings, see train_default.sh)
    "gap_train_proc": dict(seed=2),
    "gap_train_survey": dict(seed=12, mode="survey", views_per_scene=2),
    "gap_new_proc": dict(seed=901),
    "gap_new_survey": dict(seed=902, mode="survey", views_per_scene=2),
}


# ``--facing``: ``OUT/val_facing``, 72 ``pilings`` views of the "facing" camera (level with or
# looking up at the piles: depth that does not follow the image row), seed 121, random water,
# sRGB: the kind the FACING=1 training renders (walls, canyon sides) never show in that view.
FACING_SET = dict(kind="procedural", n=72, seed=121, size=(240, 320), water="random", encoding="srgb",
                  mode="facing", scene_kind="pilings", views_per_scene=2)


def make_gap(out: Path, name: str) -> None:
    from uwprior import synth

    synth.write_dataset(out / name, kind="procedural", n=72, size=(240, 320), water="random",
                        encoding="srgb", **GAP_SETS[name])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/data", help="parent folder (default runs/data)")
    ap.add_argument("--inair", default="../shared/data/inair", help="in-air RGB-D folders")
    ap.add_argument("--gap", action="store_true", help="also the generalisation-gap folders (see above)")
    ap.add_argument("--facing", action="store_true", help="also val_facing (facing views of piles, see FACING_SET)")
    a = ap.parse_args(argv)
    from uwprior.errors import InputError

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        print(f"make_val_sets: {out}: exists and is not a folder (--out names the parent folder)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    try:
        if not (out / "val_tum2").exists():
            make_tum2(out / "val_tum2", Path(a.inair))
        if not (out / "val_murky").exists():
            make_murky(out / "val_murky")
        for name in GAP_SETS if a.gap else ():
            if not (out / name).exists():
                make_gap(out, name)
        if a.facing and not (out / "val_facing").exists():
            from uwprior import synth

            synth.write_dataset(out / "val_facing", **FACING_SET)
    except InputError as exc:
        print(f"make_val_sets: {exc}", file=sys.stderr)
        return 2
    for name in ("val_tum2", "val_murky") + (tuple(GAP_SETS) if a.gap else ()) + (("val_facing",) if a.facing else ()):
        print(out / name, len(list((out / name / "rgb").iterdir())), "frames")
    return 0


if __name__ == "__main__":
    sys.exit(main())
