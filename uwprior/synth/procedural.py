"""Rendering views of procedural seabed scenes: camera placement, z-buffer, shading, water.

:func:`render_view` turns one (scene, camera, pose) into an image with exact ground truth;
:func:`render_procedural` draws a whole random sample from a seed.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..errors import InputError
from ..water import WaterType, sample_water
from .camera import Camera, pose as make_pose
from .raycast import ambient_occlusion, rasterize, shade, to_camera
from .render import (Effects, artificial_light, sensor_output, daylight_colour, expose, get_effects, lambert,
                     water_image)
from .meshes import Mesh
from .seabed import Scene, make_scene

VIEW_MODES = ("forward", "down", "survey", "facing")
ALTITUDE_M = (0.5, 5.0)     # camera height above the seabed, as AUVs fly
FORWARD_TILT_DEG = (0.0, 40.0)
DOWN_TILT_DEG = (70.0, 90.0)
# "survey": forward-looking survey cameras (issue 11): pitch 0-70 deg down at 0.5-4 m, so the
# open-water band takes many heights (none at all when steep); some frames look up to 10 deg
# above the horizon (open water above a receding seabed); a few look straight down.
SURVEY_ALTITUDE_M = (0.5, 4.0)
SURVEY_TILT_DEG = (0.0, 70.0)
SURVEY_UP_TILT_DEG = (-10.0, 0.0)
SURVEY_P_UP, SURVEY_P_DOWN = 0.08, 0.12
# "facing": a camera level with or looking up at what stands in front of it (walls, piles,
# hulls, canyon sides; issue 11's row shortcut): pitch 30 deg up to 15 deg down at 0.5-4 m, so
# the depth no longer grows towards the top of the frame (on a leaning wall it shrinks there).
FACING_TILT_DEG = (-30.0, 15.0)
FOV_DEG = (50.0, 80.0)      # horizontal field of view


def sample_light_dir(rng: np.random.Generator) -> np.ndarray:
    """Unit direction towards the daylight: within 40 degrees of the zenith."""
    zen, az = np.radians(rng.uniform(0, 40)), rng.uniform(0, 2 * np.pi)
    return np.array([np.sin(zen) * np.cos(az), np.sin(zen) * np.sin(az), np.cos(zen)])


def sample_view(rng: np.random.Generator, scene: Scene, size: tuple[int, int], *,
                mode: str | None = None, fov_deg: float | None = None, heading_deg: float = 0.0,
                centre=(0.0, 0.0), altitude_m: float | None = None) -> tuple[Camera, np.ndarray, dict]:
    """A random camera over ``scene``: altitude 0.5-5 m above whatever is below it, forward-
    looking (tilt 0-40 deg down) or down-looking (70-90 deg), FOV 50-80 deg, heading within
    30 deg of ``heading_deg``. ``mode="survey"`` draws the wider survey layout instead
    (:data:`SURVEY_TILT_DEG`: 0-70 deg down at 0.5-4 m, 8 % looking up to 10 deg above the
    horizon, 12 % down-looking); ``mode="facing"`` a camera at 0.5-4 m pitched
    :data:`FACING_TILT_DEG` (30 deg up to 15 deg down), meant for the scene kinds that stand up
    in front of the camera (wall, canyon, pilings, wreck). Neither is ever drawn by
    ``mode=None``, so older datasets render as before. Returns (camera, camera-to-world pose,
    description)."""
    mode = mode or ("forward" if rng.random() < 0.7 else "down")
    if mode not in VIEW_MODES:
        raise InputError(f"view mode must be one of {VIEW_MODES}, got {mode!r}")
    fov = float(fov_deg if fov_deg is not None else rng.uniform(*FOV_DEG))
    cam = Camera.from_fov(size, fov)
    xy = np.asarray(centre, float) + rng.uniform(-1.0, 1.0, 2)
    alt_range = SURVEY_ALTITUDE_M if mode in ("survey", "facing") else ALTITUDE_M
    alt = float(altitude_m if altitude_m is not None else np.exp(rng.uniform(*np.log(alt_range))))
    z = scene.ground(xy[0], xy[1]) + alt
    if mode == "survey":
        u = rng.random()
        tilt_range = (SURVEY_UP_TILT_DEG if u < SURVEY_P_UP else
                      DOWN_TILT_DEG if u < SURVEY_P_UP + SURVEY_P_DOWN else SURVEY_TILT_DEG)
    else:
        tilt_range = {"forward": FORWARD_TILT_DEG, "down": DOWN_TILT_DEG, "facing": FACING_TILT_DEG}[mode]
    tilt = float(rng.uniform(*tilt_range))
    yaw = float(heading_deg + rng.uniform(-30, 30))
    roll = float(rng.normal(0, 3))
    T = make_pose((xy[0], xy[1], z), yaw, tilt, roll)
    return cam, T, {"mode": mode, "fov_deg": fov, "altitude_m": alt, "tilt_deg": tilt, "yaw_deg": yaw,
                    "roll_deg": roll}


def render_geometry(scene: Scene, camera: Camera, cam_to_world: np.ndarray, *,
                    extra: Mesh | None = None) -> dict:
    """The geometry pass of one view: z-buffer and shading look-ups, no light and no water.

    Returns ``depth`` (float32 HxW z-depth, m, 0 = open water), ``range`` (m along the ray, 0 =
    none), ``face`` (int32, -1 = none; faces of ``extra`` come after the scene's), ``position``
    (world, m), ``normal`` (world, unit, facing the camera), ``albedo`` (linear RGB).
    """
    mesh = scene.mesh
    if extra is not None:
        mesh = Mesh.concat([mesh, extra])
    vc = to_camera(mesh.vertices, cam_to_world)
    depth, face, bary = rasterize(vc, mesh.faces, camera)
    pos, nrm, alb = shade(face, bary, depth, mesh.faces, mesh.vertices, mesh.normals, mesh.tint,
                          mesh.materials, scene.textures, scene.tile_m, camera,
                          np.asarray(cam_to_world)[:3, 3], atlas=scene.atlas)
    return {"depth": depth, "range": (depth * camera.range_per_z()).astype(np.float32), "face": face,
            "position": pos, "normal": nrm, "albedo": alb}


def finish_view(geom: dict, camera: Camera, cam_to_world: np.ndarray, water: WaterType,
                effects: Effects, rng: np.random.Generator, *, light_dir=None) -> dict:
    """Light, water and camera effects on a :func:`render_geometry` result (updated in place
    and returned); see :func:`render_view` for the keys added."""
    ld = sample_light_dir(rng) if light_dir is None else np.asarray(light_dir, float)
    alb, nrm = geom["albedo"], geom["normal"]
    sun = (effects.daylight * daylight_colour(water, effects.daylight_tint)).astype(np.float32)
    shading = lambert(nrm, ld)
    if effects.occlusion > 0:
        # at half resolution (occlusion is smooth once blurred), then blurred and resized back
        R = np.asarray(cam_to_world, np.float64)[:3, :3].astype(np.float32)
        d2 = geom["depth"][::2, ::2]
        n2 = nrm[::2, ::2] @ R
        half = Camera(width=d2.shape[1], height=d2.shape[0], fx=camera.fx / 2, fy=camera.fy / 2,
                      cx=camera.cx / 2, cy=camera.cy / 2)  # pixel j of the strided grid is pixel 2j
        ao = cv2.blur(ambient_occlusion(d2, n2, half, radius_m=effects.occlusion_radius_m), (3, 3))
        ao = cv2.resize(ao, (camera.width, camera.height), interpolation=cv2.INTER_LINEAR)
        shading *= 1.0 - np.float32(effects.occlusion) * (1.0 - ao)
        geom["occlusion"] = ao
    J = alb * (shading[..., None] * sun)
    if effects.light_power > 0:
        J += alb * artificial_light(geom["position"], nrm, cam_to_world, water.beta, power=effects.light_power,
                                    spot_power=effects.light_spot_power, offset_m=effects.light_offset_m)
    J = np.clip(J, 0, 1)  # the radiance water_image renders (it clips too): the J returned obeys I = J t + B (1 - t)
    w = water_image(J, geom["range"], water, model=effects.model, forward_scatter=effects.forward_scatter)
    w, J, gain = expose(w, J, water, effects.exposure)
    J[geom["face"] < 0] = 0.0
    geom.update(**sensor_output(w["image"], camera, effects, rng), transmission=w["transmission"], J=J,
                B=w["B"], exposure_gain=gain, light_dir=ld)
    return geom


def render_view(scene: Scene, camera: Camera, cam_to_world: np.ndarray, water: WaterType,
                effects: Effects, rng: np.random.Generator, *, light_dir=None,
                extra: Mesh | None = None) -> dict:
    """Render one view of ``scene`` (plus an optional moving ``extra`` mesh, e.g. a fish).

    Returns
    -------
    dict
        ``rgb`` float32 HxWx3 linear [0, 1] (the camera image, on the 8-bit grid when the effects
        round), ``rgb_unrounded`` (before that rounding); ``depth`` float32 HxW z-depth (m,
        along the optical axis, 0 = open water); ``range`` float32 HxW distance along the ray
        (m, 0 = none); ``transmission`` float32 HxWx3 exp(-beta range) (0 = none); ``J`` scene
        radiance before the water (times the exposure gain, so it may exceed 1 where the image
        clips); ``B`` (3,) the background light in the image's units (B_inf times the exposure
        gain ``exposure_gain``), so that I = J t + B (1 - t) holds for the simplified model
        before noise; ``albedo``; ``normal`` (world, unit, facing the camera); ``position``
        (world, m); ``face`` int32 triangle index (-1 none; faces of ``extra`` come after the
        scene's); ``light_dir``.
    """
    geom = render_geometry(scene, camera, cam_to_world, extra=extra)
    return finish_view(geom, camera, cam_to_world, water, effects, rng, light_dir=light_dir)


def render_procedural(seed: int, size: tuple[int, int] = (240, 320), *, water="random",
                      effects="random", kind: str | None = None, mode: str | None = None,
                      fov_deg: float | None = None, crops: list | None = None,
                      visibility: bool = True) -> dict:
    """One random procedural seabed sample, reproducible from ``seed``.

    Parameters
    ----------
    seed : int
    size : (H, W)
    water : "random", a Jerlov name ("I" ... "9C"), a dict(beta=..., B_inf=...) or WaterType
    effects : "random", "none", "default", dict or :class:`Effects`
    kind : scene kind (see :data:`uwprior.synth.seabed.SCENE_KINDS`), None = random
    mode : "forward", "down", "survey" (the wider survey layout of :func:`sample_view`), "facing"
        (level with or looking up at a standing structure) or None
        = random forward/down
    fov_deg : horizontal field of view, None = random in 50-80
    crops : in-air sRGB images to texture the "crop" material from
    visibility : bool
        With ``water="random"``, scale beta to the scene's median distance so that it is
        neither invisible nor clear (see :func:`uwprior.water.sample_water`).

    Returns
    -------
    dict
        The keys of :func:`render_view` plus ``camera`` (:class:`Camera`), ``pose`` (4x4
        camera-to-world), ``water`` (:class:`WaterType`), ``effects`` (:class:`Effects`),
        ``scene`` (:class:`Scene`) and ``meta`` (JSON-ready ground truth and provenance).
    """
    rng = np.random.default_rng(int(seed))
    heading = float(rng.uniform(0, 360))
    scene = make_scene(rng, kind=kind, heading_deg=heading, crops=crops)
    return _view(rng, scene, heading, size, seed=int(seed), water=water, effects=effects, mode=mode,
                 fov_deg=fov_deg, visibility=visibility)


def render_procedural_views(seed: int, n_views: int, size: tuple[int, int] = (240, 320), *,
                            water="random", effects="random", kind: str | None = None,
                            mode: str | None = None, fov_deg: float | None = None,
                            crops: list | None = None, visibility: bool = True):
    """Yield ``n_views`` independent views (camera, water, effects) of ONE procedural scene.

    Building the scene costs about as much as two or three views, so sharing it is how
    :func:`uwprior.synth.write_dataset` (``views_per_scene``) renders faster; the views differ in
    position (within 1 m), heading, tilt, altitude, field of view, water and effects, but they
    show the same seabed. View j is seeded by ``SeedSequence([seed, j])``. Same keys as
    :func:`render_procedural`.
    """
    if n_views < 1:
        raise InputError(f"need at least one view, got {n_views}")
    rng = np.random.default_rng(int(seed))
    heading = float(rng.uniform(0, 360))
    scene = make_scene(rng, kind=kind, heading_deg=heading, crops=crops)
    for j in range(n_views):
        vseed = int(np.random.SeedSequence([int(seed), j]).generate_state(1)[0])
        yield _view(np.random.default_rng(vseed), scene, heading, size, seed=int(seed), water=water,
                    effects=effects, mode=mode, fov_deg=fov_deg, visibility=visibility, view_index=j)


def _view(rng, scene: Scene, heading: float, size, *, seed: int, water, effects, mode, fov_deg,
          visibility: bool, view_index: int | None = None) -> dict:
    cam, T, view = sample_view(rng, scene, size, mode=mode, fov_deg=fov_deg, heading_deg=heading)
    geom = render_geometry(scene, cam, T)
    med = None
    if visibility and isinstance(water, str) and water == "random" and (geom["range"] > 0).any():
        med = float(np.median(geom["range"][geom["range"] > 0]))
    w = sample_water(rng, water, median_range_m=med)
    fx = get_effects(effects, rng)
    out = finish_view(geom, cam, T, w, fx, rng)
    out.update(camera=cam, pose=T, water=w, effects=fx, scene=scene)
    out["meta"] = frame_meta(seed=seed, kind="procedural", scene_kind=scene.kind, camera=cam, pose=T,
                             water=w, effects=fx, view=view, light_dir=out["light_dir"],
                             valid_fraction=float((out["depth"] > 0).mean()),
                             B_image=out["B"], exposure_gain=out["exposure_gain"], view_index=view_index)
    return out


def frame_meta(*, seed, kind, camera: Camera, pose, water: WaterType, effects: Effects, **extra) -> dict:
    """JSON-ready per-frame ground truth (units in the key names)."""
    from .camera import pose_line

    meta = {"seed": seed, "kind": kind, "water": water.to_dict(), "effects": effects.to_dict(),
            "intrinsics": camera.to_dict(),
            "pose_cam_to_world": None if pose is None else [[float(v) for v in row] for row in np.asarray(pose)],
            "pose_tum": None if pose is None else pose_line(np.asarray(pose))}
    for k, v in extra.items():
        if isinstance(v, np.ndarray):
            v = v.tolist()
        meta[k] = v
    return meta
