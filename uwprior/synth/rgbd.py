"""Underwater renderings of in-air RGB-D frames (any dataset folder: rgb/, depth/, dataset.json).

The in-air depth is mapped by a random scale and offset, d' = a d + b, so that indoor scenes
(0.5-5 m) land between 0.5 and 20 m; a pure scale is the same scene made larger (its image
unchanged), the offset (at most 3 m) adds the same z to every pixel with the image and the
intrinsics unchanged: not a rigid move of the scene (that would shrink it in the image) but a
scene stretched in depth, relative depth differences compressed, which no camera would see
exactly; it widens the range of depths the renders cover. Holes in the in-air depth are filled
from the nearest valid pixel for rendering only; the depth written keeps them at 0 (unknown,
and transmission 0 there likewise means unknown, not open water).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

from ..colour import srgb_to_linear
from ..errors import InputError
from ..io import Sample, open_dataset
from ..water import sample_water
from .camera import Camera
from .render import artificial_light, sensor_output, daylight_colour, expose, get_effects, water_image

NEAR_M, FAR_M = 0.5, 20.0       # where the mapped depth lands
MAX_OFFSET_M = 3.0
ASSUMED_FOV_DEG = 60.0          # for folders without intrinsics (Kinect-like sensors, ~57-62 deg)


def depth_mapping(rng: np.random.Generator, depth: np.ndarray) -> tuple[float, float]:
    """Random (a, b) with a d + b inside [0.5, 20] m for the 1st-99th percentile of valid d."""
    d = depth[depth > 0]
    if d.size == 0:
        raise InputError("depth map has no valid pixel")
    lo, hi = np.percentile(d, [1, 99])
    lo, hi = max(float(lo), 1e-3), max(float(hi), float(lo) + 1e-3)
    a_max = FAR_M / hi
    a_min = min(a_max, max(NEAR_M / lo, 0.25 * a_max))
    a = float(np.exp(rng.uniform(np.log(a_min), np.log(a_max))))
    b = float(rng.uniform(0.0, max(0.0, min(MAX_OFFSET_M, FAR_M - a * hi))))
    return a, b


def _fit(rgb: np.ndarray, depth: np.ndarray, cam: Camera, size, *, rng=None,
         crop: str = "centre") -> tuple[np.ndarray, np.ndarray, Camera]:
    """Crop to the aspect of ``size`` and resize (RGB by area, depth by nearest). ``crop``:
    "centre" = the largest centred window; "random" = a window of 60-100 % of that at a random
    position, mirrored left-right half of the time (intrinsics follow)."""
    h, w = depth.shape
    th, tw = (h, w) if size is None else (int(size[0]), int(size[1]))
    if h * tw > w * th:  # too tall
        ch, cw = int(round(w * th / tw)), w
    else:
        ch, cw = h, int(round(h * tw / th))
    i0, j0 = (h - ch) // 2, (w - cw) // 2
    flip = False
    if crop == "random":
        f = rng.uniform(0.6, 1.0)
        ch, cw = max(8, int(round(ch * f))), max(8, int(round(cw * f)))
        i0, j0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        flip = bool(rng.random() < 0.5)
    elif crop != "centre":
        raise InputError(f"crop must be 'centre' or 'random', got {crop!r}")
    rgb = rgb[i0:i0 + ch, j0:j0 + cw]
    depth = depth[i0:i0 + ch, j0:j0 + cw]
    cam = Camera(width=cw, height=ch, fx=cam.fx, fy=cam.fy, cx=cam.cx - j0, cy=cam.cy - i0)
    if flip:
        rgb, depth = rgb[:, ::-1], depth[:, ::-1]
        cam = Camera(width=cw, height=ch, fx=cam.fx, fy=cam.fy, cx=(cw - 1) - cam.cx, cy=cam.cy)
    if (ch, cw) == (th, tw):
        return np.ascontiguousarray(rgb), np.ascontiguousarray(depth), cam
    interp = cv2.INTER_AREA if ch >= th else cv2.INTER_LINEAR
    rgb = cv2.resize(np.ascontiguousarray(rgb), (tw, th), interpolation=interp)
    depth = cv2.resize(np.ascontiguousarray(depth), (tw, th), interpolation=cv2.INTER_NEAREST_EXACT)  # centres, as the RGB
    return rgb, depth, cam.scaled(th / ch, tw / cw)


def camera_for(meta_intrinsics: dict | None, shape) -> tuple[Camera, bool]:
    """Camera from a dataset.json ``intrinsics`` dict, or an assumed 60-degree one.
    Returns (camera, assumed?).

    The entry is read as everywhere else (:func:`uwprior.io.pinhole_from_meta`): ``fx, fy, cx,
    cy`` in pixels, rescaled to frames of ``shape`` (H, W) when it states the ``width`` and
    ``height`` it was given for; an entry that is not of that form is an :class:`InputError`.
    """
    from ..io import pinhole_or_error

    h, w = shape
    if meta_intrinsics:
        fx, fy, cx, cy = pinhole_or_error(meta_intrinsics, (h, w), where="dataset.json")
        return Camera(width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy), False
    return Camera.from_fov((h, w), ASSUMED_FOV_DEG), True


def render_rgbd(rgb_srgb: np.ndarray, depth_m: np.ndarray, rng: np.random.Generator, *,
                camera: Camera, size=None, water="random", effects="random",
                crop: str = "centre") -> dict:
    """Render an in-air RGB-D frame in water.

    Parameters
    ----------
    rgb_srgb : float32 HxWx3
        In-air image, sRGB-encoded, [0, 1] (as :func:`uwprior.io.read_rgb` returns it).
    depth_m : float32 HxW
        In-air z-depth in metres, 0 = invalid.
    camera : Camera
        Intrinsics of the frame at its own size.
    size : (H, W), optional
        Output size (crop to its aspect, then resize); None keeps the frame's size.
    crop : {"centre", "random"}
        The largest centred window, or a random 60-100 % window, mirrored half of the time
        (for drawing several different renderings from one frame).

    Returns
    -------
    dict with ``rgb`` (linear), ``rgb_unrounded`` (before the 8-bit rounding), ``depth`` (mapped z-depth, m, 0 = invalid), ``range``,
    ``transmission``, ``J`` and ``B`` (both times the exposure gain), ``exposure_gain``,
    ``camera``, ``water``, ``effects``, ``depth_scale_a``,
    ``depth_offset_b_m``.
    """
    rgb, depth, cam = _fit(np.asarray(rgb_srgb, np.float32), np.asarray(depth_m, np.float32), camera, size,
                           rng=rng, crop=crop)
    valid = depth > 0
    if not valid.any():
        raise InputError("depth map has no valid pixel")
    a, b = depth_mapping(rng, depth)
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    filled = depth[idx[0], idx[1]] * a + b  # holes filled for rendering only
    w = sample_water(rng, water)
    fx = get_effects(effects, rng)
    J = srgb_to_linear(rgb) * fx.daylight * daylight_colour(w, fx.daylight_tint)
    rays = cam.rays()
    if fx.light_power > 0:
        pos = rays * filled[..., None]
        gy, gx = np.gradient(pos, axis=(0, 1))
        nrm = np.cross(gx, gy)
        nrm /= np.linalg.norm(nrm, axis=2, keepdims=True) + 1e-12
        nrm[(nrm * pos).sum(2) > 0] *= -1  # facing the camera
        J = J + srgb_to_linear(rgb) * artificial_light(pos, nrm, np.eye(4), w.beta, power=fx.light_power,
                                                       spot_power=fx.light_spot_power,
                                                       offset_m=fx.light_offset_m)
    J = np.clip(J, 0, 1).astype(np.float32)
    rng_m = (filled * cam.range_per_z()).astype(np.float32)
    out = water_image(J, rng_m, w, model=fx.model, forward_scatter=fx.forward_scatter)
    out, J, gain = expose(out, J, w, fx.exposure)
    sensor = sensor_output(out["image"], cam, fx, rng)
    depth_out = np.where(valid, depth * a + b, 0.0).astype(np.float32)
    t = out["transmission"]
    return {**sensor, "depth": depth_out, "range": np.where(valid, rng_m, 0).astype(np.float32),
            "transmission": np.where(valid[..., None], t, 0).astype(np.float32), "J": J, "B": out["B"],
            "exposure_gain": gain, "camera": cam, "water": w, "effects": fx, "depth_scale_a": a,
            "depth_offset_b_m": b}


class RGBDSource:
    """In-air frames of one dataset folder, loaded lazily and cycled through."""

    def __init__(self, root):
        from ..io import pinhole_or_error

        self.dataset = open_dataset(root, require_depth=True)
        self.root = self.dataset.root
        if self.dataset.intrinsics:  # refused before any frame is rendered
            pinhole_or_error(self.dataset.intrinsics, where=f"{self.root}/dataset.json")

    def __len__(self) -> int:
        return len(self.dataset)

    def load(self, index: int) -> tuple[Sample, Camera, bool]:
        s = self.dataset.load(index % len(self.dataset))
        cam, assumed = camera_for(self.dataset.intrinsics, s.depth.shape)
        return s, cam, assumed
