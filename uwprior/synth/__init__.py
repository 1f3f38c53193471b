"""Synthetic water: procedural seabed scenes, RGB-D renderings and camera sequences with exact
ground truth, written as ordinary dataset folders.

Python API
----------
>>> from uwprior import synth
>>> s = synth.render_procedural(seed=0, size=(240, 320), water="random")   # doctest: +SKIP
>>> s["rgb"]            # float32 HxWx3, linear light in [0, 1]                # doctest: +SKIP
>>> s["depth"]          # float32 HxW, metric z-depth (m), 0 = open water      # doctest: +SKIP
>>> synth.write_dataset("out/train", kind="procedural", n=1000, seed=0,
...                     size=(240, 320), water="random")                      # doctest: +SKIP

* :func:`render_procedural` ``(seed, size=(240, 320), *, water="random", effects="random",
  kind=None, mode=None, fov_deg=None, crops=None) -> dict``: one procedural seabed view. Keys:
  ``rgb`` (linear [0, 1]), ``depth`` (z-depth, m, 0 = no surface), ``range`` (m along the ray),
  ``transmission`` (HxWx3, exp(-beta range), 0 = no surface), ``J`` (radiance before the water)
  and ``B`` (background light), both in the image's units (times the auto-exposure gain), so
  I = J t + B (1 - t) before noise; ``camera`` (:class:`Camera`), ``pose`` (4x4
  camera-to-world), ``water`` (:class:`WaterType`), ``effects`` (:class:`Effects`), ``meta``
  (JSON-ready ground truth). Scene kinds: rocks, boulders, canyon, wall (with overhangs),
  reef, pilings, wreck, flat; open water (rays that miss) has depth 0 and shows pure B.
* :func:`render_procedural_views` ``(seed, n_views, size, **same options)``: a generator of
  views of one scene (cheaper per frame; the views share the seabed).
* :func:`render_sequence` ``(seed, n_frames=5, size, *, water, effects, kind, mode="forward",
  speed_m=0.15, fish=False)``: a generator of such frames along a smooth camera path, each with
  ``pose`` and a ``moving`` mask (the fish); ``mode`` "forward", "down" or "lateral" (looking
  to one side of the track: the camera moves sideways to its view).
* :func:`render_rgbd` ``(rgb_srgb, depth_m, rng, *, camera, size=None, water, effects)``: an
  in-air RGB-D frame in water, its depth mapped by a random scale/offset into 0.5-20 m.
* :func:`write_dataset` ``(out_dir, kind="procedural"|"rgbd"|"sequence", n, seed, size, water,
  *, effects="random", rgbd_dir=None, crops_dir=None, encoding="linear", transmission=True,
  fish=False, views_per_scene=1, sequences=1, overwrite=False, progress=False) -> Path``: the
  dataset-folder layout (``rgb/``, ``depth/`` float32 TIFF metres, ``transmission/``,
  ``meta/``, ``dataset.json``, ``poses.txt`` and ``moving/`` for sequences), readable with
  :func:`uwprior.io.open_dataset`; ``sequences=K`` writes ``seq_0000/`` ... subfolders.
* :func:`read_frame_meta` ``(root, stem)``: per-frame ground truth (water, B, effects, pose).
* Water types: :mod:`uwprior.water` (Jerlov I ... 9C, or user beta and B_inf).

Conventions: metres; world z up; camera x right, y down, z forward (OpenCV); poses
camera-to-world; depth written is the z-depth, transmission uses the range along the ray;
images are linear light unless written with ``encoding="srgb"``.
"""

from __future__ import annotations

from ..water import JERLOV_TYPES, WaterType, get_water, jerlov, sample_water
from .camera import Camera, pose, read_poses
from .dataset import read_frame_meta, sample_seed, write_dataset
from .procedural import render_procedural, render_procedural_views, render_view
from .render import Effects
from .rgbd import render_rgbd
from .seabed import SCENE_KINDS, make_scene
from .sequence import render_sequence

__all__ = ["render_procedural", "render_procedural_views", "render_sequence", "render_rgbd", "render_view", "write_dataset",
           "read_frame_meta", "read_poses", "sample_seed", "make_scene", "Camera", "pose", "Effects",
           "WaterType", "JERLOV_TYPES", "jerlov", "get_water", "sample_water", "SCENE_KINDS"]
