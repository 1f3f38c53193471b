"""A lecture figure: what water does to an image, and why colour tells distance.

Panels: (a) one in-air scene moved to several distances in several Jerlov water types (the
simplified model, ULAD-Depth Eq. 1-2); (b) transmission t_c = exp(-beta_c d) per channel against
distance; (c) the mean attenuation degree AD (ULAD-Depth Eq. 3) of the rendered scene against its
distance -- beyond the first metre or so it grows with distance, which is the idea behind
ULAD-Depth's Fig. 2; (d) AD per pixel against true depth for one rendering, with the Spearman rank
correlation. The depth map's z-depth is used as the distance along every ray (exact on the optical
axis, a little short towards the corners), beta is the Jerlov type's diffuse attenuation K_d,
and pixels without depth are shown black and left out of (c) and (d).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .colour import linear_to_srgb, srgb_to_linear
from .errors import InputError
from .formation import render
from .io import atomic_write, check_depth, valid_mask
from .priors.ulad import attenuation_degree
from .water import jerlov

DEFAULT_WATERS = ("I", "III", "3C", "7C")
DEFAULT_DISTANCES_M = (1.0, 3.0, 6.0, 12.0)
AD_PATCH = 15  # patch of the minima of ULAD-Depth Eq. 3 (the paper gives no size; the priors' default)


def extreme_colour(J: np.ndarray, *, patch: int = AD_PATCH) -> np.ndarray:
    """bool HxW: pixels whose in-air patch is near white (min channel > 0.6), near black (max
    channel < 0.03) or vivid (channel spread > 0.3), all in linear radiance over a ``patch``
    neighbourhood -- where AD says more about the object's colour than about the water."""
    import cv2

    k = np.ones((patch, patch), np.uint8)
    lo = cv2.erode(J.min(axis=2), k)
    hi = cv2.dilate(J.max(axis=2), k)
    spread = cv2.dilate(J.max(axis=2) - J.min(axis=2), k)
    return (lo > 0.6) | (hi < 0.03) | (spread > 0.3)


def _scene(rgb_srgb, depth_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The lecture scene checked once: float32 RGB, depth in metres, its valid mask."""
    depth = check_depth(depth_m)
    rgb = np.asarray(rgb_srgb, np.float32)
    if rgb.shape[:2] != depth.shape:
        raise InputError(f"image {rgb.shape[:2]} and depth {depth.shape} differ in size")
    valid = valid_mask(depth)
    if valid.mean() < 0.05:
        raise InputError("depth map has fewer than 5 % valid pixels")
    return rgb, depth, valid


def _scaled(depth: np.ndarray, valid: np.ndarray, median_m: float) -> np.ndarray:
    d = depth * (median_m / float(np.median(depth[valid])))
    return np.where(valid, d, median_m).astype(np.float32)  # holes at the median for display only


def teaching_figure(rgb_srgb: np.ndarray, depth_m: np.ndarray, out_png, *, waters=None,
                    distances_m=None, overwrite: bool = False, dpi: int = 110) -> Path:
    """Write the teaching figure for an in-air image and its depth.

    Parameters
    ----------
    rgb_srgb : float32 HxWx3
        In-air image, sRGB-encoded, [0, 1] (decoded to linear radiance J here).
    depth_m : float32 HxW
        Its depth (any metric scale, 0 = invalid); the scene is rescaled so its median depth is
        each of ``distances_m`` in turn, keeping its relative shape.
    waters : list of Jerlov names, default ("I", "III", "3C", "7C")
    distances_m : list of float, default (1, 3, 6, 12)
    out_png : path of the PNG to write (atomically; refused if it exists unless ``overwrite``)
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import spearmanr

    rgb, depth, valid = _scene(rgb_srgb, depth_m)
    waters = [jerlov(w) for w in (waters or DEFAULT_WATERS)]
    dists = [float(d) for d in (DEFAULT_DISTANCES_M if distances_m is None else distances_m)]
    if not dists or not all(np.isfinite(d) and d > 0 for d in dists):
        raise InputError(f"distances must be finite and > 0 m, got {dists}")
    # keep the figure light: work on at most 240 rows
    step = max(1, int(np.ceil(rgb.shape[0] / 240)))
    J = srgb_to_linear(rgb[::step, ::step])
    depth, valid = depth[::step, ::step], valid[::step, ::step]

    nw, nd = len(waters), len(dists)
    aspect = J.shape[0] / J.shape[1]
    cell = 2.2  # inches per image column
    width = max(cell * (nd + 1), 12.0)  # the three plots below need room, however few distances
    fig = plt.figure(figsize=(width, (cell * aspect + 0.3) * nw + 3.6), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[(cell * aspect + 0.3) * nw, 3.6])
    grid = top.subplots(nw, nd + 1, squeeze=False)
    grid[0, 0].imshow(linear_to_srgb(J))
    grid[0, 0].set_title("in air", fontsize=9)
    for i in range(nw):
        grid[i, 0].axis("off")
    for i, w in enumerate(waters):
        for j, d in enumerate(dists):
            I = np.where(valid[..., None], render(J, _scaled(depth, valid, d), w.beta, w.B_inf), 0.0)
            a = grid[i, j + 1]
            a.imshow(linear_to_srgb(I))
            a.set_xticks([])
            a.set_yticks([])
            if i == 0:
                a.set_title(f"median {d:g} m", fontsize=9)
            if j == 0:
                a.set_ylabel(f"Jerlov {w.name}", fontsize=9)
    ax_t, ax_ad, ax_sc = bottom.subplots(1, 3)

    r = np.linspace(0, 20, 200)
    styles = ["-", "--", ":", "-."]
    for k, w in enumerate(waters):
        t = w.transmission(r)
        for c, col in enumerate(("tab:red", "tab:green", "tab:blue")):
            ax_t.plot(r, t[:, c], styles[k % 4], color=col, lw=1.2, label=f"{w.name}" if c == 0 else None)
    ax_t.set_xlabel("distance d (m)")
    ax_t.set_ylabel("t = exp(-beta d)")
    ax_t.set_title("(b) transmission per channel (beta = Jerlov K_d, 1/m)", fontsize=9)
    ax_t.legend(fontsize=7, title="colour: channel\nline: type", title_fontsize=7,
                loc="upper left", bbox_to_anchor=(1.0, 1.0))

    dgrid = np.geomspace(0.3, 20, 14)
    for k, w in enumerate(waters):
        mean_ad = [float(attenuation_degree(render(J, _scaled(depth, valid, d), w.beta, w.B_inf),
                                            patch=AD_PATCH)[valid].mean()) for d in dgrid]
        ax_ad.plot(dgrid, mean_ad, styles[k % 4], color="k", lw=1.2, label=w.name)
    ax_ad.set_xscale("log")
    ax_ad.set_xlabel("median scene distance (m)")
    ax_ad.set_ylabel("mean AD")
    ax_ad.set_title("(c) mean attenuation degree vs distance", fontsize=9)
    ax_ad.legend(fontsize=7)

    w = waters[min(1, nw - 1)]
    d_med = dists[min(1, nd - 1)]
    d = _scaled(depth, valid, d_med)
    ad = attenuation_degree(render(J, d, w.beta, w.B_inf), patch=AD_PATCH)
    # ULAD-Depth's stated limitation (Sec. III-A, Fig. 2): white, black and vivid objects
    odd = extreme_colour(J)
    for group, colour, label in ((valid & ~odd, "k", "other"), (valid & odd, "tab:red", "white/black/vivid")):
        sel = np.flatnonzero(group.ravel())
        if sel.size < 3:
            continue
        rho = float(spearmanr(d.ravel()[sel], ad.ravel()[sel]).statistic)
        rho_text = "undefined (one depth)" if not np.isfinite(rho) else f"{rho:.2f}"
        sel = sel[:: max(1, sel.size // 3000)]
        ax_sc.scatter(d.ravel()[sel], ad.ravel()[sel], s=2, alpha=0.3, color=colour,
                      label=f"{label}: Spearman {rho_text}")
    ax_sc.set_xlabel(f"depth (m; the scene at median {d_med:g} m)")
    ax_sc.set_ylabel("AD per pixel")
    ax_sc.set_title(f"(d) AD vs depth, Jerlov {w.name}", fontsize=9)
    ax_sc.legend(fontsize=7, markerscale=4)

    top.suptitle("(a) the same scene in water: I = J t + B(1 - t), t = exp(-beta d) (ULAD-Depth Eq. 1-2), "
                 "d = z-depth; black: no depth\nAD = |(R-G, R-B)| of patch minima (Eq. 3)", fontsize=9)
    out = Path(out_png)

    def write(tmp):
        fig.savefig(tmp, dpi=dpi, format="png")

    try:
        atomic_write(out, write, overwrite=overwrite)
    finally:
        plt.close(fig)
    return out


def restoration_panel(rgb_srgb: np.ndarray, depth_m: np.ndarray, out_png, *, water: str = "III",
                      median_m: float = 4.0, offset_m: float = 3.0, network_depth: np.ndarray | None = None,
                      overwrite: bool = False, dpi: int = 110) -> Path:
    """A lecture panel on why depth matters for colour restoration.

    The in-air scene is moved to a median range of ``median_m`` metres in Jerlov ``water`` (revised
    model, :func:`uwprior.formation.render_revised`). Top row: inverted with the TRUE water
    coefficients and the true depth (perfect), the depth + ``offset_m`` and, if given,
    ``network_depth`` (relative, larger = farther; scaled to the true median for this row) -- what
    the depth alone does. Bottom row: the same three depths with the coefficients estimated from
    the image by :func:`uwprior.seathru.seathru` (the network's depth as relative, its offset fitted).
    Every restoration is shown before white balance with its PSNR against the in-air radiance.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import seathru
    from .formation import render_revised

    rgb, depth, valid = _scene(rgb_srgb, depth_m)
    step = max(1, int(np.ceil(rgb.shape[0] / 240)))
    J = srgb_to_linear(rgb[::step, ::step])
    valid = valid[::step, ::step]
    d = _scaled(depth[::step, ::step], valid, median_m)
    w = jerlov(water)
    I = np.clip(render_revised(J, d, w.beta, w.beta_b, w.B_inf), 0.0, 1.0)  # what a camera records (clear water can exceed 1)
    depths = [("true depth", d, "metric"), (f"depth + {offset_m:g} m", d + np.float32(offset_m), "metric")]
    if network_depth is not None:
        nd = np.asarray(network_depth, np.float32)[::step, ::step]
        if nd.shape != d.shape:
            raise InputError(f"network depth {nd.shape} and image {d.shape} differ in size")
        depths.append(("network depth", nd, "relative"))

    def true_water(z):
        Dt = I - w.B_inf * (1 - np.exp(-z[..., None] * w.beta_b))
        return np.maximum(Dt, 0) * np.exp(z[..., None] * w.beta)

    opts = dict(encoding="linear", white_balance_method="none")
    top = [("in air (truth)", J), (f"in water, Jerlov {w.name}, median {median_m:g} m", I)]
    bottom = [None, None]
    for name, z, kind in depths:
        zt = z * np.float32(median_m / max(float(np.median(z)), 1e-12)) if kind == "relative" else z
        top.append((f"true water, {name}", true_water(zt)))
        bottom.append((f"estimated water, {name}", seathru.seathru(I, z, depth_kind=kind, **opts).J))
    panels = top + bottom
    ncol = len(top)
    fig, axes = plt.subplots(2, ncol, figsize=(2.6 * ncol, 2 * (2.6 * J.shape[0] / J.shape[1] + 0.5)),
                             layout="constrained", squeeze=False)
    for a, item in zip(axes.ravel(), panels):
        a.axis("off")
        if item is None:
            continue
        name, img = item
        img = np.clip(img, 0, 1)
        mse = float(np.mean((img - J) ** 2))
        score = "exact" if mse < 1e-10 else f"PSNR {10 * np.log10(1.0 / mse):.1f} dB"
        a.imshow(linear_to_srgb(img))
        a.set_title(name if name.startswith("in air") else f"{name}\n{score}", fontsize=8)
    beta_b = ", ".join(f"{v:.2f}" for v in w.beta_b)
    fig.suptitle("Revised model (Akkaynak & Treibitz), Jerlov "
                 f"{w.name} (backscatter beta_b {beta_b} 1/m).\nTop: inverting the water with its true "
                 "coefficients; bottom: coefficients estimated from the image (uwprior.seathru, which "
                 "assumes the scene's average colour does not change with range)", fontsize=8)
    out = Path(out_png)
    try:
        atomic_write(out, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"), overwrite=overwrite)
    finally:
        plt.close(fig)
    return out
