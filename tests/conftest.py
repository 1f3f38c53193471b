"""Shared fixtures: scenes rendered from the image formation model with known depth, B and beta."""

from __future__ import annotations

import os
from pathlib import Path

# The CLI's process default (uwdepth.cli._runtime.DEFAULTS), set before torch starts its OpenMP
# threads: the tests call main() in this process, but an earlier test may import torch first.
# With spinning threads the whole suite took 17 min instead of ~3 beside a training run.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

SAMPLES = Path(__file__).resolve().parent.parent / "data_samples"

# Ocean-like water: red attenuated most (1/m), blue-green veiling light.
OCEAN_BETA = np.array([0.45, 0.12, 0.08], np.float32)
OCEAN_B = np.array([0.05, 0.35, 0.45], np.float32)


def smooth_depth(h: int, w: int, *, near: float = 0.5, far: float = 10.0, seed: int = 0) -> np.ndarray:
    """A ramp (far at the top, like a seabed) plus low-frequency bumps, in metres."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    ramp = 1.0 - yy / (h - 1)
    bumps = sum(rng.uniform(-0.08, 0.08) * np.sin(2 * np.pi * (xx * rng.uniform(0.5, 2) / w + rng.uniform()))
                for _ in range(3))
    d = np.clip(ramp + bumps, 0, 1)
    return (near + (far - near) * d).astype(np.float32)


def textured_radiance(h: int, w: int, *, seed: int = 0, dark_every: int = 8) -> np.ndarray:
    """Grey-ish scene radiance with texture and a dark (shadow) pixel in every ``dark_every`` block,
    so that dark-channel-type assumptions hold (J ~ 0 somewhere in every patch)."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.35, 0.85, size=(h, w, 1)).astype(np.float32)
    tint = rng.uniform(0.85, 1.0, size=(h, w, 3)).astype(np.float32)
    J = base * tint
    J[::dark_every, ::dark_every] = 0.0
    return J


def procedural_sparse_scene(n: int):
    """The bundled procedural rendering (120x160), its exact depth (capped at 30 m, 0 = none) and
    ``n`` exact keypoint ranges (row, col, depth_m): the sparse-completion tests' scene."""
    import uwprior
    from uwprior.synth.sparse import simulate_sparse

    root = SAMPLES / "synthetic" / "procedural"
    rgb = uwprior.read_rgb(root / "rgb" / "000001.png")
    depth = uwprior.read_depth(root / "depth" / "000001.tif")
    depth = np.where(depth > 0, np.minimum(depth, 30.0), 0).astype(np.float32)
    pts = simulate_sparse(rgb, depth, np.random.default_rng(0), n=n, noise=0.0, outliers=0.0)
    return rgb, depth, pts


def write_dive_video(vid: Path, depth_dir: Path, n: int, h: int, w: int) -> None:
    """An MJPG video of ``n`` frames rendered in Jerlov 1C water (the revised model) with each
    frame's metric depth as ``depth_dir/<index:06d>.tif`` (the layout ``restore VIDEO --depth``
    reads)."""
    import cv2

    from uwprior.formation import render_revised
    from uwprior.io import save_tiff
    from uwprior.water import jerlov

    w3 = jerlov("1C")
    depth_dir.mkdir(parents=True, exist_ok=True)
    vw = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (w, h))
    for i in range(n):
        d = smooth_depth(h, w, near=1.0, far=9.0, seed=i)
        I = render_revised(textured_radiance(h, w, seed=i, dark_every=6), d, w3.beta, w3.beta_b, w3.B_inf)
        vw.write(np.round(I[..., ::-1] * 255).astype(np.uint8))
        save_tiff(depth_dir / f"{i:06d}.tif", d)
    vw.release()


@pytest.fixture
def ocean_scene():
    h, w = 64, 96
    d = smooth_depth(h, w)
    J = textured_radiance(h, w)
    from uwprior.formation import render

    return render(J, d, OCEAN_BETA, OCEAN_B), d, J
