"""Sea-thru's fit from z-depth or from range along the rays (prints numbers).

    python bench/bench_restore_range.py [--seeds 5000:5008] [--waters IB,III,1C,3C] [--size 240x320]

The revised model's attenuation and backscatter grow with the range along each ray (Akkaynak &
Treibitz 2018, Eq. 3); depth maps hold z-depth, which is shorter off the optical axis. Each
procedural render (``uwprior.synth.procedural.render_procedural``, no camera effects, the
renderer's own random field of view) is fitted by :func:`uwprior.seathru.fit` twice: with its
z-depth as if it were range (what ``uwdepth restore`` did before ``--intrinsics``) and with
:func:`uwprior.seathru.range_from_z` of it (what ``restore`` does now with intrinsics). Printed:
the relative error of the fitted beta_D at the median range and of B_inf against the render's
water (per channel; median and mean over channels and scenes), and how far the corners are
along their rays (range / z).
"""

from __future__ import annotations

import argparse


def _pair(sep: str):
    def parse(text: str) -> tuple[int, int]:
        try:
            a, b = (int(v) for v in text.split(sep))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected two integers A{sep}B, got {text!r}") from None
        if sep == ":" and not 0 <= a < b:
            raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= first < last")
        if sep == "x" and min(a, b) < 16:
            raise argparse.ArgumentTypeError(f"{text!r}: each side at least 16")
        return a, b
    return parse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=_pair(":"), default="5000:5008", help="first:last (exclusive)")
    ap.add_argument("--waters", default="IB,III,1C,3C", help="Jerlov types")
    ap.add_argument("--size", type=_pair("x"), default="240x320", help="HxW")
    args = ap.parse_args()
    import numpy as np

    from uwprior import seathru as st
    from uwprior.synth.procedural import render_procedural

    (lo, hi), size = args.seeds, args.size
    errs = {"z-depth as range": ([], []), "range from z-depth": ([], [])}
    factors = []
    for water in args.waters.split(","):
        for seed in range(lo, hi):
            v = render_procedural(seed, size, water=water, effects="none")
            z, k = v["depth"], v["meta"]["intrinsics"]
            r = st.range_from_z(z, k["fx"], k["fy"], k["cx"], k["cy"])
            valid = z > 0
            factors.append(float((r[valid] / z[valid]).max()))
            beta, b_inf = np.asarray(v["water"].beta), np.asarray(v["B"])
            med = float(np.median(r[valid]))
            for name, d in (("z-depth as range", z), ("range from z-depth", r)):
                try:
                    c = st.fit(v["rgb"], d, depth_kind="metric")
                except Exception as exc:  # noqa: BLE001 (a failed fit is reported, not hidden)
                    print(f"{water} seed {seed} {name}: fit failed ({exc})")
                    continue
                bd = np.asarray(c.to_dict((med, med, med))["beta_D_at_depth"][f"{med:.3g}"])
                errs[name][0].append(np.abs(bd / beta - 1))
                errs[name][1].append(np.abs(np.asarray(c.backscatter.B_inf) / b_inf - 1))
    print(f"{len(factors)} renders ({args.waters}, seeds {lo}-{hi - 1}, {size[0]}x{size[1]}); "
          f"largest range / z per render: median {np.median(factors):.3f}, max {max(factors):.3f}")
    print("| depth given to the fit | beta_D at median range: median / mean abs. rel. error | B_inf: median / mean |")
    print("|---|---|---|")
    for name, (bd, bi) in errs.items():
        bd, bi = np.concatenate(bd), np.concatenate(bi)
        print(f"| {name} | {np.median(bd):.3f} / {bd.mean():.3f} | {np.median(bi):.3f} / {bi.mean():.3f} |")


if __name__ == "__main__":
    import sys

    from uwprior.errors import InputError

    try:
        main()
    except InputError as exc:  # e.g. an unknown --waters name: one line, not a traceback
        sys.exit(f"bench_restore_range.py: error: {exc}")
