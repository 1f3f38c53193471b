"""Speed of the synthetic-water renderer on one core; prints numbers.

    python bench/bench_synth.py [--size 240x320] [--frames 40]

Measures (after a warm-up that compiles the Numba kernels and builds the texture bank):
* sequence frames: one scene, many views (z-buffer + shading + water + effects) -- the rate that
  matters for video / self-supervised training data;
* independent procedural samples: a new scene every frame (scene build included);
* RGB-D frames: an in-air frame of data_samples/inair rendered in water;
* write_dataset end to end (PNG/TIFF/JSON writing included).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

cv2.setNumThreads(1)

from uwprior.io import open_dataset, parse_size  # noqa: E402
from uwprior.synth import raycast  # noqa: E402
from uwprior.synth.dataset import write_dataset  # noqa: E402
from uwprior.synth.procedural import (render_procedural, render_procedural_views, render_view,  # noqa: E402
                                      sample_view)
from uwprior.synth.render import Effects  # noqa: E402
from uwprior.synth.rgbd import camera_for, render_rgbd  # noqa: E402
from uwprior.synth.seabed import make_scene  # noqa: E402
from uwprior.water import jerlov  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def _rate(fn, n: int) -> tuple[float, float]:
    """(frames per second of CPU time, median wall-clock ms per frame). With one thread the
    process CPU time is the time on one core, unaffected by other jobs sharing the machine."""
    wall = []
    c0 = time.process_time()
    for i in range(n):
        t = time.perf_counter()
        fn(i)
        wall.append(time.perf_counter() - t)
    cpu = time.process_time() - c0
    return n / cpu, float(np.median(wall)) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="240x320")
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    size = parse_size(args.size)
    n = args.frames

    render_procedural(0, size)  # warm-up: compile kernels, build texture bank
    rng = np.random.default_rng(0)
    print(f"synthetic water, {size[0]}x{size[1]}, one thread, {n} frames per row")

    scenes = [make_scene(np.random.default_rng(s), kind=k) for s, k in enumerate(("rocks", "canyon", "wall"))]
    for sc in scenes:
        cams = [sample_view(np.random.default_rng(i), sc, size) for i in range(n)]
        water = jerlov("III")
        for label, fx in (("none", Effects.none()), ("all effects", Effects(
                forward_scatter=0.3, noise_shot=1e-3, noise_read=3e-3, vignetting=0.3, light_power=1.5,
                daylight=0.5, exposure=0.8, occlusion=0.8))):
            fps, med = _rate(lambda i: render_view(sc, cams[i][0], cams[i][1], water, fx, rng), n)
            print(f"  sequence frame, scene {sc.kind:8s} ({len(sc.mesh.faces) / 1e3:.0f}k faces), effects {label:11s}: "
                  f"{fps:6.1f} frames/s per core (median wall {med:.1f} ms)")
    sc = scenes[0]
    cam, T, _ = cams[0]
    vc = raycast.to_camera(sc.mesh.vertices, T)
    fps, med = _rate(lambda i: raycast.rasterize(vc, sc.mesh.faces, cam), n)
    print(f"  of which z-buffer alone ({len(sc.mesh.faces) / 1e3:.0f}k faces): {1000 / fps:.1f} ms CPU")
    d, f, b = raycast.rasterize(vc, sc.mesh.faces, cam)
    m = sc.mesh
    fps, med = _rate(lambda i: raycast.shade(f, b, d, m.faces, m.vertices, sc.normals, m.tint, m.materials,
                                             sc.textures, sc.tile_m, cam, T[:3, 3], atlas=sc.atlas), n)
    print(f"  of which shading alone: {1000 / fps:.1f} ms CPU")

    fps, med = _rate(lambda i: make_scene(np.random.default_rng(1000 + i)), n)
    print(f"  scene build alone: {fps:6.1f} scenes/s per core (median wall {med:.1f} ms)")
    fps, med = _rate(lambda i: render_procedural(1000 + i, size), n)
    print(f"  independent procedural sample (new scene each, random water/effects): {fps:6.1f} frames/s per core "
          f"(median wall {med:.1f} ms)")

    views = 4
    fps, med = _rate(lambda i: list(render_procedural_views(2000 + i, views, size)), max(1, n // views))
    print(f"  procedural, {views} views per scene (random water/effects):   {fps * views:6.1f} frames/s per core")

    ds = open_dataset(ROOT / "data_samples" / "inair")
    s = ds.load(0)
    cam0, _ = camera_for(ds.intrinsics, s.depth.shape)
    fps, med = _rate(lambda i: render_rgbd(s.rgb, s.depth, np.random.default_rng(i), camera=cam0, size=size), n)
    print(f"  RGB-D frame (640x480 in-air -> {size[0]}x{size[1]}, random water/effects): {fps:6.1f} frames/s "
          f"per core (median wall {med:.1f} ms)")

    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("sequence", "procedural"):
            t, c = time.perf_counter(), time.process_time()
            write_dataset(Path(tmp) / kind, kind=kind, n=n, seed=0, size=size)
            el, cpu = time.perf_counter() - t, time.process_time() - c
            print(f"  write_dataset kind={kind:10s}: {n / cpu:6.1f} frames/s per core ({n / el:.1f} wall) "
                  "including PNG/TIFF/JSON writing")
    print(f"  load average while running: {os.getloadavg()[0]:.1f} (wall times suffer from other jobs; "
          "CPU-time rates do much less)")


if __name__ == "__main__":
    main()
