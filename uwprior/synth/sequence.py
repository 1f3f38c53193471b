"""Camera sequences through procedural scenes: frames with depth, intrinsics and poses.

The camera follows a smooth, meandering horizontal track at a smoothly varying altitude above
the seabed, with slowly oscillating tilt, heading and roll, as an AUV's would; it looks along
the track ("forward"), down, or to one side of it ("lateral": a survey along a wall or over
relief, the camera moving sideways to its view, so consecutive frames have the most parallax). An optional
"fish" (an ellipsoid) swims across the view with its own motion, so that the self-supervised
trainer's occlusion / moving-object masks have something to find; its pixels are returned as
``moving`` masks. Water and effects stay fixed along a sequence (only the noise is redrawn); a
random water's visibility is scaled to the first view's median distance. Note that an artificial
light (drawn in a quarter of random effects) moves with the camera, so the scene's brightness is
then view-dependent -- as on a real AUV; use ``effects="none"`` for exact photometric constancy.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..errors import InputError
from ..water import sample_water
from .camera import Camera, pose as make_pose, smooth_path
from .procedural import FOV_DEG, frame_meta, render_geometry, render_view, sample_light_dir
from .render import get_effects
from .meshes import MATERIALS, Mesh, icosphere
from .seabed import make_scene


#: camera view modes of :func:`render_sequence`
SEQUENCE_MODES = ("forward", "down", "lateral")


def fish_mesh(rng: np.random.Generator, length_m: float) -> Mesh:
    """A fish-sized ellipsoid along +x (length, 0.3 length high, 0.2 length wide), at the origin."""
    v, f = icosphere(2)
    p = v * np.array([length_m / 2, 0.1 * length_m, 0.15 * length_m])
    mat = np.zeros((len(v), len(MATERIALS)))
    mat[:, 3] = 1.0
    tint = np.tile(rng.uniform(0.6, 1.6, 3), (len(v), 1))
    return Mesh(p, f, mat, tint)


def _place(mesh: Mesh, position, heading: float) -> Mesh:
    c, s = np.cos(heading), np.sin(heading)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return Mesh(mesh.vertices @ R.T + np.asarray(position)[None], mesh.faces, mesh.materials, mesh.tint)


def render_sequence(seed: int, n_frames: int = 5, size: tuple[int, int] = (240, 320), *,
                    water="random", effects="random", kind: str | None = None, mode: str = "forward",
                    speed_m: float = 0.15, fish: bool = False, fov_deg: float | None = None,
                    crops: list | None = None):
    """Yield ``n_frames`` frames of one camera path through one procedural scene.

    Parameters
    ----------
    seed : int
    n_frames : int
    size : (H, W)
    water, effects, kind, crops : as in :func:`uwprior.synth.render_procedural`.
    mode : "forward" (looking along the track, tilt 5-35 deg), "down" (75-88 deg) or "lateral"
        (looking 90 deg to the left or right of the track, tilt 5-35 deg; the scene is laid out
        around that view direction, so a wall runs along the track)
    speed_m : float
        Distance travelled between frames (m).
    fish : bool
        Add a moving fish.
    fov_deg : float, optional
        Horizontal field of view (fixed along the sequence), None = random 50-80.

    Yields
    ------
    dict
        Per frame, the keys of :func:`uwprior.synth.procedural.render_view` plus ``camera``,
        ``pose`` (4x4 camera-to-world), ``moving`` (bool HxW, pixels of the fish), ``water``,
        ``effects``, ``index`` and ``meta`` (JSON-ready).
    """
    if n_frames < 1:
        raise InputError(f"a sequence needs at least 1 frame, got {n_frames}")
    if mode not in SEQUENCE_MODES:
        raise InputError(f"sequence view mode must be one of {', '.join(SEQUENCE_MODES)}, got {mode!r}")
    rng = np.random.default_rng(int(seed))
    heading = float(rng.uniform(0, 360))
    xy, head = smooth_path(rng, n_frames, start=(0.0, 0.0), heading_deg=heading, speed_m=speed_m)
    lo, hi = xy.min(0) - 1.5, xy.max(0) + 1.5
    # view direction relative to the track (drawn only for "lateral": forward/down stay as before)
    view_off = float(rng.choice([-90.0, 90.0])) if mode == "lateral" else 0.0
    scene = make_scene(rng, kind=kind, focus=(lo, hi), heading_deg=heading + view_off, crops=crops)
    fov = float(fov_deg if fov_deg is not None else rng.uniform(*FOV_DEG))
    cam = Camera.from_fov(size, fov)
    # altitude: follow the (smoothed) ground plus a slowly varying clearance
    ground = np.array([scene.ground(x, y) for x, y in xy])
    sigma = max(1.0, 1.0 / max(speed_m, 1e-3))  # ~1 m of smoothing
    ground = np.maximum(ndimage.gaussian_filter1d(ground, sigma, mode="nearest"), ground - 0.2)
    alt0 = float(np.exp(rng.uniform(np.log(0.8), np.log(4.0))))
    s = np.arange(n_frames) * speed_m
    alt = alt0 * (1 + 0.15 * np.sin(2 * np.pi * s / rng.uniform(5, 12) + rng.uniform(0, 6.3)))
    tilt0 = rng.uniform(75, 88) if mode == "down" else rng.uniform(5, 35)
    ph = rng.uniform(0, 2 * np.pi, 3)
    tilt = tilt0 + 3 * np.sin(2 * np.pi * s / 6 + ph[0])
    yaw = head + view_off + 5 * np.sin(2 * np.pi * s / 8 + ph[1])
    roll = 2 * np.sin(2 * np.pi * s / 5 + ph[2])
    poses = [make_pose((x, y, g + a), yw, tl, rl) for (x, y), g, a, yw, tl, rl in
             zip(xy, ground, alt, yaw, tilt, roll)]
    med = None
    if isinstance(water, str) and water == "random":  # visibility scaled to the first view
        r0 = render_geometry(scene, cam, poses[0])["range"]
        med = float(np.median(r0[r0 > 0])) if (r0 > 0).any() else None
    w = sample_water(rng, water, median_range_m=med)
    fx = get_effects(effects, rng)
    light = sample_light_dir(rng)
    body = None
    if fish:
        body = fish_mesh(rng, rng.uniform(0.2, 0.6))
        T0 = poses[0]
        dist = rng.uniform(1.0, 3.0)
        start = T0[:3, 3] + T0[:3, :3] @ np.array([rng.uniform(-1, 1) * dist * 0.5, 0.0, dist])
        start[2] = max(start[2], scene.ground(start[0], start[1]) + 0.3)
        vel_dir = rng.uniform(0, 2 * np.pi)
        fish_speed = rng.uniform(0.05, 0.25)  # m per frame
    n_scene = len(scene.mesh.faces)
    for k in range(n_frames):
        extra = None
        if body is not None:
            wig = 0.3 * np.sin(k * 0.8)
            pos = start + fish_speed * k * np.array([np.cos(vel_dir), np.sin(vel_dir), 0.0])
            extra = _place(body, pos, vel_dir + wig)
        out = render_view(scene, cam, poses[k], w, fx, rng, light_dir=light, extra=extra)
        out["moving"] = out["face"] >= n_scene
        out.update(camera=cam, pose=poses[k], water=w, effects=fx, scene=scene, index=k)
        out["meta"] = frame_meta(seed=int(seed), kind="sequence", scene_kind=scene.kind, camera=cam,
                                 pose=poses[k], water=w, effects=fx, frame=k, light_dir=light,
                                 speed_m=speed_m, fish=bool(fish), view_mode=mode,
                                 valid_fraction=float((out["depth"] > 0).mean()),
                                 B_image=out["B"], exposure_gain=out["exposure_gain"])
        yield out
