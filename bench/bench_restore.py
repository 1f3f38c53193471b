"""Colour restoration from depth (``uwprior.seathru``) on synthetic renders with exact ground truth.

Scenes (not used by the tests): a forward-looking seabed, far at the top, with rocks, 1-15 m of range;
its radiance J is a patchwork of the renderer's procedural albedo textures (sand, rock, weed,
encrusting life, basalt; :func:`uwprior.synth.seabed.procedural_textures`) whose material is chosen
by low-frequency noise independent of range, with soft shading and small dark shadows (~3 % of the
area) everywhere -- the statistics Sea-thru assumes (a scene whose average colour does not change with
range, and dark pixels at every range). The water is the revised model
(:func:`uwprior.formation.render_revised`) with Jerlov types I, IA, II, III, 1C, 3C, 5C
(:mod:`uwprior.water`). "low noise" and "mid noise" add the renderer's sensor noise, variance
a I + b^2 with (a, b) = (5e-4, 2e-3) and (2e-3, 5e-3) (inside the renderer's random range
a in [1e-4, 4e-3], b in [1e-3, 1e-2]), and 8-bit rounding (:func:`uwprior.synth.render.sensor_noise`,
:func:`~uwprior.synth.render.quantize8`). "clean, fine patches" is a control: the same scenes with
the material chosen by noise 3x finer (6 px instead of 18 px), so that every range bin averages many
patches and Sea-thru's assumption holds better. The method was developed on scenes of seeds 100-150
of the same generator and its issue-12 follow-up was diagnosed on seeds 1000-1006 and 2000-2006; the
table uses seeds 3000-3006 and 4000-4006, first rendered for it. Renders are clipped to [0, 1].
All images are linear light; PSNR of each result against the true J, over the whole frame.

Rows: no correction (I itself); grey world on I; DCP and UDCP dehazing with their own transmission
and background light (:func:`uwprior.formation.restore`); ``seathru`` with the shipped network's
relative depth (offset fitted), with that depth made metric by 50 sparse true ranges (global scale +
shift), with the true depth (refined beta_D(z), and the constant fallback), with the true depth + 3 m,
with the true depth and ``denoise=True``; the true backscatter with beta_D from ``uwprior.seathru``'s
illuminant step on the direct signal that leaves (the best Sea-thru's assumption -- the scene's
average colour does not change with range -- allows on the scene); and the true coefficients (what
noise and the gain cap leave at best). Then the relative errors of B_inf, beta_B and beta_D (at the
median range) with the true depth, per condition. For the noisy renders PSNR is also given over the pixels whose true gain is at most
the cap (30) in every channel, i.e. where a capped restoration can recover J at all. Restorations are
compared before white balance (``white_balance_method="none"``), because the truth is J itself, with
the gain uncapped on clean renders and the default cap (30) on noisy ones.

    OMP_NUM_THREADS=1 python bench/bench_restore.py            # table + timing
    OMP_NUM_THREADS=1 python bench/bench_restore.py --no-network --repeat 3
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from uwprior import estimate
from uwprior import seathru as st
from uwprior.formation import render_revised, restore
from uwprior.synth.render import quantize8, sensor_noise
from uwprior.synth.textures import procedural_textures
from uwprior.water import jerlov

WATERS = ("I", "IA", "II", "III", "1C", "3C", "5C")
#: bench scenes (seed + index of the water); the tests use tests/conftest.py scenes. 1000 and 2000
#: were the diagnosis scenes of the issue-12 follow-up; 3000 and 4000 were first rendered for this table
SEEDS = (3000, 4000)


def seabed_scene(seed: int, size=(240, 320), near_m: float = 1.0, far_m: float = 15.0, patch_px: float = 18.0):
    """(J linear HxWx3, range HxW metres) of one bench scene (see the module docstring);
    ``patch_px``: width (Gaussian sigma, px at 320 wide) of the noise that picks the material."""
    rng = np.random.default_rng(seed)
    h, w = size
    tex = procedural_textures(rng, 256)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    d = (1.0 - yy / (h - 1)) ** 1.5
    for _ in range(6):
        cy, cx, r = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(0.05, 0.15) * w
        d = d - rng.uniform(0.05, 0.2) * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * r * r))
    d = (d - d.min()) / (d.max() - d.min())
    z = (near_m + (far_m - near_m) * d).astype(np.float32)
    s = 320.0 / w  # same texture scale at any size
    blur = lambda sig: cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), sig)
    n = [blur(patch_px / s) for _ in range(4)]
    label = np.argmax(np.stack(n + [0.5 * n[0] - 0.5 * n[1]]), axis=0)
    J = tex[label, (yy * 1.3 * s).astype(int) % 256, (xx * 1.3 * s).astype(int) % 256]
    sh = blur(2.0 / s)
    shadow = np.where(sh > np.quantile(sh, 0.97), 0.03, 1.0).astype(np.float32)
    shade = 0.6 + 0.4 * cv2.GaussianBlur(rng.uniform(size=(h, w)).astype(np.float32), (0, 0), 6 / s)
    return np.clip(J * (shade * shadow)[..., None] * 1.4, 0, 1).astype(np.float32), z


def psnr(a, b) -> float:
    return float(10 * np.log10(1.0 / np.mean((np.clip(a, 0, 1) - b) ** 2)))


def sparse_points(z, rng, n=50):
    r, c = rng.integers(0, z.shape[0], n), rng.integers(0, z.shape[1], n)
    return np.stack([r, c, z[r, c]], axis=1).astype(np.float64)


#: conditions: (name, sensor noise (shot, read) or None, material patch width patch_px)
CONDITIONS = (("clean", None, 18.0), ("clean, fine patches", None, 6.0),
              ("low noise", (5e-4, 2e-3), 18.0), ("mid noise", (2e-3, 5e-3), 18.0))


def oracle(I, z, w, cap):
    """Restoration with the TRUE coefficients: the ceiling the noise and the gain cap leave."""
    from uwprior.seathru import Attenuation, Backscatter, Coefficients

    s = float(np.median(z))
    zero = np.zeros(3, np.float32)
    bs = Backscatter(w.B_inf.copy(), (w.beta_b * s).astype(np.float32), zero, zero)
    at = Attenuation(np.stack([w.beta * s, zero, zero, zero], 1), zero.astype(np.float64), "constant")
    return st.restore(I, z, Coefficients(bs, at, s, 0.0, "metric"), white_balance_method="none", gain_cap=cap).J


def true_backscatter_best_illuminant(I, z, w):
    """The TRUE backscatter and beta_D from ``uwprior.seathru``'s illuminant step (LSAC, binned,
    constant fit) on the direct signal that leaves: the best Sea-thru's assumption (the scene's
    average colour does not change with range) allows on this scene."""
    from uwprior.seathru import Backscatter, Coefficients

    s = float(np.median(z))
    zero = np.zeros(3, np.float32)
    bs = Backscatter(w.B_inf.copy(), (w.beta_b * s).astype(np.float32), zero, zero)
    att, _ = st._fit_illuminant([(I, z, z > 0)], [z / np.float32(s)], bs, "constant", grid=st.LSAC_GRID,
                                p=st.LSAC_P, eps=st.LSAC_EPS, max_samples=20000)
    return Coefficients(bs, att, s, 0.0, "metric")


def run_table(network: bool):
    predictor = None
    if network:
        from uwdepth.refine.infer import Predictor

        predictor = Predictor()
    from uwdepth.cli.restore import metric_from_sparse  # the one place sparse depth is made metric

    rows = {}
    caught: dict = {}
    params: dict = {}
    for cond, noise, patch in CONDITIONS:
        rng = np.random.default_rng(7)
        # clean: gain uncapped (the truth is recoverable); noisy: the default cap against noise
        cap = 1e6 if noise is None else st.DEFAULT_GAIN_CAP
        opts = dict(encoding="linear", white_balance_method="none", gain_cap=cap)
        for wname in WATERS:
            w = jerlov(wname)
            for seed in SEEDS:
                J, z = seabed_scene(seed + WATERS.index(wname), patch_px=patch)
                # clipped like a camera (a bright patch in clear water can exceed 1 in green)
                I = np.clip(render_revised(J, z, w.beta, w.beta_b, w.B_inf), 0, 1)
                if noise is not None:
                    I = quantize8(sensor_noise(I, rng, shot=noise[0], read=noise[1]))
                res = {"no correction": I, "grey world": st.white_balance(I, "grey-world")}
                for m in ("dcp", "udcp"):
                    pr = estimate(I, m)
                    res[m.upper() + " (own t, B)"] = restore(I, pr.transmission, pr.background)
                if predictor is not None:
                    rel = predictor(I).depth
                    res["restore, network depth (relative, offset fitted)"] = st.seathru(
                        I, rel, depth_kind="relative", **opts).J
                    metric, _ = metric_from_sparse(rel, sparse_points(z, rng))
                    res["restore, network + 50 sparse true ranges"] = st.seathru(I, metric, **opts).J
                true = st.seathru(I, z, **opts)
                res["restore, true depth (refined beta_D(z), default)"] = true.J
                res["restore, true depth (constant beta_D)"] = st.seathru(I, z, attenuation="constant", **opts).J
                res["restore, true depth, --denoise"] = st.seathru(I, z, denoise=True, **opts).J
                off = st.seathru(I, z + np.float32(3), **opts)
                res["restore, true depth + 3 m"] = off.J
                for name, r in (("true depth", true), ("true depth + 3 m", off)):
                    caught.setdefault(cond, {}).setdefault(name, []).append(
                        any("offset" in m for m in r.coefficients.warnings))
                res["true backscatter, beta_D from its direct signal (assumption's best)"] = st.restore(
                    I, z, true_backscatter_best_illuminant(I, z, w), white_balance_method="none", gain_cap=cap).J
                res["true coefficients (ceiling)"] = oracle(I, z, w, cap)
                # pixels whose true gain exp(beta_D z) is at most the cap in every channel: the
                # ones a capped restoration can recover at all
                ok = np.all(np.exp(w.beta * z[..., None]) <= st.DEFAULT_GAIN_CAP, axis=2)
                for k, v in res.items():
                    rows.setdefault(k, {}).setdefault(cond, {}).setdefault(wname, []).append(psnr(v, J))
                    if noise is not None:
                        rows[k].setdefault(cond + ", gain <= 30 px", {}).setdefault(wname, []).append(
                            psnr(v[ok], J[ok]))
                c = true.coefficients.to_dict([z.min(), float(np.median(z)), z.max()])
                pc = params.setdefault(cond, {"B_inf": [], "beta_B": [], "beta_D at median range": []})
                pc["B_inf"].append(np.asarray(c["B_inf"]) / w.B_inf - 1)
                pc["beta_B"].append(np.asarray(c["beta_B"]) / w.beta_b - 1)
                pc["beta_D at median range"].append(
                    np.asarray(c["beta_D_at_depth"][f"{float(np.median(z)):.3g}"]) / w.beta - 1)
    print(f"PSNR (dB) of the result against the true J; per water: clean, mean of {len(SEEDS)} scenes; "
          "then the mean over waters and scenes for each condition\n")
    conds = list(next(iter(rows.values())))
    print("| method | " + " | ".join(WATERS) + " | " + " | ".join(f"mean {c}" for c in conds) + " |")
    print("|" + "---|" * (len(WATERS) + 1 + len(conds)))
    for k, by in rows.items():
        cells = [f"{np.mean(by['clean'][t]):.1f}" for t in WATERS]
        means = [f"{np.mean([v for t in WATERS for v in by[c][t]]):.1f}" for c in conds]
        print(f"| {k} | " + " | ".join(cells) + " | " + " | ".join(means) + " |")
    for cond, by in caught.items():
        print(f"\noffset warning ({cond}): " + ", ".join(f"{k} {sum(v)} of {len(v)}" for k, v in by.items()))
    print()
    for cond, by in params.items():
        for k, errs in by.items():
            e = np.abs(np.array(errs))
            print(f"{k} relative error, true depth, {cond} ({e.size} channel values): median {np.median(e):.3f}, "
                  f"within 10 %: {np.mean(e <= 0.10):.2f}, max {e.max():.3f}; per channel R,G,B median "
                  f"{np.round(np.median(e, axis=0), 3).tolist()}")


def run_beta_spread(water: str = "3C", seeds=range(300, 306)):
    """beta_D from the LSAC of the TRUE direct signal (true backscatter removed), constant fit:
    how far the illuminant step alone is off, scene to scene (material patches of 18 and 6 px)."""
    w = jerlov(water)
    for patch in (18.0, 6.0):
        betas = []
        for seed in seeds:
            J, z = seabed_scene(seed, patch_px=patch)
            I = render_revised(J, z, w.beta, w.beta_b, w.B_inf)
            c = true_backscatter_best_illuminant(np.clip(I, 0, 1), z, w)
            betas.append(c.attenuation.params[:, 0] / c.scale)
        b = np.array(betas)
        print(f"\nbeta_D (1/m) from the true direct signal, Jerlov {water}, patches {patch:g} px, {len(b)} scenes "
              f"(seeds {seeds[0]}-{seeds[-1]}): mean {np.round(b.mean(0), 3).tolist()}, sd "
              f"{np.round(b.std(0), 3).tolist()}, true {np.round(w.beta, 3).tolist()}")


def run_timing(repeat: int):
    """Per-image fit (and fit + restore) of a 480x640 frame, one thread: wall time and this
    process's CPU time (``time.process_time``; on a shared, loaded machine the wall time includes
    waiting for a core, the CPU time does not), with the 1-minute load average."""
    import os

    J, z = seabed_scene(99, size=(480, 640))
    w = jerlov("II")
    I = np.clip(render_revised(J, z, w.beta, w.beta_b, w.B_inf), 0, 1)
    st.seathru(I, z, encoding="linear")  # warm-up
    fit_t, all_t, fit_c, all_c = [], [], [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        c = st.fit(I, z)
        t1, c1 = time.perf_counter(), time.process_time()
        st.restore(I, z, c)
        t2, c2 = time.perf_counter(), time.process_time()
        fit_t.append(t1 - t0)
        all_t.append(t2 - t0)
        fit_c.append(c1 - c0)
        all_c.append(c2 - c0)
    ms = lambda v: f"{1e3 * np.median(v):.0f}"
    print(f"\n480x640, one thread, median of {repeat} (load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} cores): fit {ms(fit_t)} ms wall / {ms(fit_c)} ms CPU; fit + restore "
          f"{ms(all_t)} ms wall / {ms(all_c)} ms CPU (best wall {1e3 * min(all_t):.0f} ms)")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-network", action="store_true", help="skip the rows that need the network")
    ap.add_argument("--repeat", type=int, default=11, help="timing repeats (default 11)")
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    if not args.no_table:
        run_table(not args.no_network)
        run_beta_spread()
    run_timing(args.repeat)


if __name__ == "__main__":
    main()
