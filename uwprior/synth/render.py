"""From scene radiance J and geometry to an underwater camera image, with switchable effects.

Order of the pipeline (each step optional except the water):

1. illumination of the albedo (procedural scenes): downwelling daylight, Lambertian, from a
   direction near the zenith, optionally tinted by the water above and darkened by ambient
   occlusion (screen-space, from the depth buffer); plus an artificial light on
   the vehicle with inverse-square near-field falloff, a cos^p spot cone, Lambert's cosine and
   the attenuation exp(-beta r_L) on the way out (the way back is the image's own t);
2. the water: simplified model I = J t + B (1 - t) (ULAD-Depth Eq. 1-2, via
   :func:`uwprior.formation.render`) or the revised model with separate beta_D and beta_B
   (Akkaynak & Treibitz 2018, via :func:`uwprior.formation.render_revised`); t uses the
   **range along each ray** (metres), not the z-depth; pixels with no surface (open water) get
   t = 0 and show pure B_inf;
3. forward scatter: the direct signal J t is blurred by a Gaussian whose width grows with range
   (a common simplification of the small-angle scattering point spread function, Jaffe 1990);
4. auto-exposure (a global gain; J and B scale with it, so the model still holds);
6. sensor noise: signal-dependent shot noise plus read noise, variance = a I + b^2;
7. 8-bit quantisation (in linear light for linear files; an sRGB file is rounded after its
   encoding instead, once, as a camera does: :func:`sensor_output`).

All images are linear light in [0, 1]; encoding (linear or sRGB) happens when files are written.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from ..errors import InputError
from ..formation import render as _render_simplified
from ..formation import render_revised as _render_revised
from ..formation import transmission as _transmission
from ..water import WaterType
from .camera import Camera

MODELS = ("simplified", "revised")


@dataclass
class Effects:
    """Which camera and water effects to apply, and how strongly (see the module docstring).

    ``forward_scatter`` is the blur width in pixels per metre of range (0 = off);
    ``noise_shot`` and ``noise_read`` set the noise variance a I + b^2 (0 = off);
    ``vignetting`` the relative darkening at the image corner (0 = off); ``light_power`` the
    artificial light's irradiance at 1 m on axis (0 = off); ``daylight_tint`` how much the
    daylight reaching the scene is coloured by the water above (0 = white, 1 = the colour of
    B_inf); ``exposure`` is an auto-exposure target (0 = off): the whole image (hence J and B
    alike, so the model still holds with B scaled) is multiplied by a gain g in [0.5, 4] that
    brings its 97th percentile to ``exposure``; ``occlusion`` (0 = off, 1 = full) darkens the
    daylight in crevices, under overhangs and where rocks meet the ground by screen-space ambient
    occlusion over ``occlusion_radius_m`` (procedural scenes only: underwater daylight is
    diffuse, so occlusion rather than cast shadows is its main geometric cue); ``quantize``
    rounds to 8 bits.
    """

    model: str = "simplified"
    forward_scatter: float = 0.0
    noise_shot: float = 0.0
    noise_read: float = 0.0
    vignetting: float = 0.0
    light_power: float = 0.0
    light_spot_power: float = 4.0
    light_offset_m: tuple = (0.0, 0.25, 0.0)
    daylight: float = 1.0
    daylight_tint: float = 0.0
    exposure: float = 0.0
    occlusion: float = 0.0
    occlusion_radius_m: float = 0.5
    quantize: bool = True

    def __post_init__(self):
        if self.model not in MODELS:
            raise InputError(f"water model must be one of {MODELS}, got {self.model!r}")
        for name in ("forward_scatter", "noise_shot", "noise_read", "vignetting", "light_power",
                     "daylight", "daylight_tint", "exposure", "occlusion", "occlusion_radius_m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"effect {name} must be >= 0, got {v}")
        if self.vignetting >= 1 or self.daylight_tint > 1 or self.exposure > 1 or self.occlusion > 1:
            raise InputError("vignetting must be < 1; daylight_tint, exposure and occlusion <= 1")

    @classmethod
    def none(cls) -> "Effects":
        """Only the water (simplified model), no blur, noise, vignetting, light or rounding."""
        return cls(quantize=False)

    @classmethod
    def sample(cls, rng: np.random.Generator) -> "Effects":
        """Random effects for training data: each switched on with a fixed probability."""
        light = rng.random() < 0.25
        return cls(model="revised" if rng.random() < 0.5 else "simplified",
                   forward_scatter=float(rng.uniform(0.05, 0.6)) if rng.random() < 0.5 else 0.0,
                   noise_shot=float(rng.uniform(1e-4, 4e-3)) if rng.random() < 0.7 else 0.0,
                   noise_read=float(rng.uniform(1e-3, 1e-2)) if rng.random() < 0.7 else 0.0,
                   vignetting=float(rng.uniform(0.1, 0.6)) if rng.random() < 0.4 else 0.0,
                   light_power=float(rng.uniform(0.5, 3.0)) if light else 0.0,
                   light_spot_power=float(rng.uniform(1.0, 10.0)),
                   light_offset_m=tuple(float(v) for v in rng.uniform([-0.3, 0.0, 0.0], [0.3, 0.4, 0.1])),
                   daylight=float(rng.uniform(0.05, 0.5)) if light else float(rng.uniform(0.8, 1.6)),
                   daylight_tint=float(rng.uniform(0.0, 1.0)) if rng.random() < 0.5 else 0.0,
                   exposure=float(rng.uniform(0.55, 0.95)) if rng.random() < 0.9 else 0.0,
                   occlusion=float(rng.uniform(0.5, 1.0)) if rng.random() < 0.7 else 0.0,
                   occlusion_radius_m=float(rng.uniform(0.2, 1.0)),
                   quantize=True)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["light_offset_m"] = list(self.light_offset_m)
        return d


def get_effects(spec, rng: np.random.Generator) -> Effects:
    """``None``/"none" -> :meth:`Effects.none`, "random" -> :meth:`Effects.sample`, "default" ->
    ``Effects()``, a dict -> ``Effects(**dict)``, an Effects -> itself."""
    if isinstance(spec, Effects):
        return spec
    if spec is None or spec == "none":
        return Effects.none()
    if spec == "random":
        return Effects.sample(rng)
    if spec == "default":
        return Effects()
    if isinstance(spec, dict):
        try:
            return Effects(**spec)
        except TypeError as exc:
            raise InputError(f"bad effects {spec!r}: {exc}") from None
    raise InputError(f"effects must be 'none', 'default', 'random', a dict or Effects, got {spec!r}")


# ---------------------------------------------------------------------------- illumination
def daylight_colour(water: WaterType, tint: float) -> np.ndarray:
    """Colour of the daylight at the scene: white mixed with B_inf's hue (max channel 1)."""
    hue = water.B_inf / max(float(water.B_inf.max()), 1e-6)
    return ((1.0 - tint) + tint * hue).astype(np.float32)


def lambert(normal: np.ndarray, light_dir, *, ambient: float = 0.35) -> np.ndarray:
    """Diffuse shading ambient + (1 - ambient) max(0, n . l) for unit normals HxWx3 and a unit
    direction ``light_dir`` towards the light -> float32 HxW."""
    l = np.asarray(light_dir, np.float32)
    l = l / np.linalg.norm(l)
    return (ambient + (1.0 - ambient) * np.clip(normal @ l, 0.0, None)).astype(np.float32)


def artificial_light(position: np.ndarray, normal: np.ndarray, cam_to_world: np.ndarray,
                     beta, *, power: float, spot_power: float = 4.0,
                     offset_m=(0.0, 0.25, 0.0)) -> np.ndarray:
    """Irradiance (per channel, HxWx3) from a spot light on the vehicle.

    The light sits at ``offset_m`` in the camera frame (x right, y down, z forward) and points
    along the optical axis. E_c = power cos^p(angle off axis) max(0, n . l) exp(-beta_c r) / r^2
    with r the light-to-surface distance (m): the near-field falloff that makes lit scenes
    bright in the middle and dark at range.
    """
    T = np.asarray(cam_to_world, np.float64)
    lp = (T[:3, :3] @ np.asarray(offset_m, np.float64) + T[:3, 3]).astype(np.float32)
    axis = T[:3, 2].astype(np.float32)
    v = np.asarray(position, np.float32) - lp
    r = np.sqrt(np.einsum("ijk,ijk->ij", v, v)) + np.float32(1e-6)
    cos_axis = np.clip((v @ axis) / r, 0.0, 1.0)
    cos_surf = np.clip(-np.einsum("ijk,ijk->ij", v, np.asarray(normal, np.float32)) / r, 0.0, 1.0)
    e = np.float32(power) * cos_axis ** np.float32(spot_power) * cos_surf / (r * r)
    t = np.exp(-r[..., None] * np.asarray(beta, np.float32)[None, None])
    return (e[..., None] * t).astype(np.float32)


# ------------------------------------------------------------------------------------ water
def water_image(J: np.ndarray, range_m: np.ndarray, water: WaterType, *,
                model: str = "simplified", forward_scatter: float = 0.0) -> dict:
    """Apply the water to scene radiance.

    Parameters
    ----------
    J : float32 HxWx3
        Scene radiance in [0, 1] (linear).
    range_m : float32 HxW
        Distance along each pixel's ray (m); 0 = no surface (open water, t = 0, I = B_inf).
    water : WaterType
    model : {"simplified", "revised"}
    forward_scatter : float
        Blur sigma in pixels per metre of range (0 = off).

    Returns
    -------
    dict with ``image`` (float32 HxWx3 linear, [0, 1]) and ``transmission`` (float32 HxWx3 of the
    direct signal, exp(-beta r); 0 where no surface).
    """
    r = np.asarray(range_m, np.float32)
    if r.ndim != 2 or J.shape[:2] != r.shape:
        raise ValueError(f"range {r.shape} and J {J.shape} disagree")
    if model not in MODELS:
        raise InputError(f"water model must be one of {MODELS}, got {model!r}")
    valid = r > 0
    J = np.clip(J, 0, 1)
    J[~valid] = 0.0

    def model_image(radiance, B):
        if model == "simplified":
            return _render_simplified(radiance, r, water.beta, B)
        return _render_revised(radiance, r, water.beta, water.beta_b, B)

    if forward_scatter > 0:
        # the direct signal alone is blurred; the backscatter (J = 0) is smooth already
        direct = _forward_scatter(model_image(J, 0.0), r, forward_scatter)
        image = direct + model_image(np.zeros_like(J), water.B_inf)
    else:
        image = model_image(J, water.B_inf)
    image[~valid] = water.B_inf  # open water: infinite range, t = 0, the pixel is B_inf exactly
    t = _transmission(r, water.beta)
    t[~valid] = 0.0
    return {"image": np.clip(image, 0.0, 1.0, out=image), "transmission": t}


def expose(result: dict, J: np.ndarray, water: WaterType, target: float) -> tuple[dict, np.ndarray, float]:
    """Auto-exposure: scale the image of :func:`water_image` (and J and B_inf with it) by g in
    [0.5, 4] so that its 97th percentile becomes ``target``. Returns (result with ``B`` = g B_inf
    added, g J, g). ``target`` 0 = off (g = 1)."""
    g = 1.0
    img = result["image"]
    if target > 0:
        sub = img[::2, ::2]  # the percentile of a 2x2-subsampled image is plenty for exposure
        g = float(np.clip(target / max(float(np.percentile(sub, 97)), 1e-6), 0.5, 4.0))
    out = dict(result)
    if g != 1.0:
        out["image"] = np.clip(img * np.float32(g), 0, 1)
        J = J * np.float32(g)
    out["B"] = (water.B_inf * g).astype(np.float32)
    return out, J, g


_SCATTER_LEVELS = (0.0, 0.75, 1.5, 3.0, 6.0)


def _blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur; sigmas of 3 px and more are done at half resolution (same result to within
    the interpolation, 4-8x cheaper)."""
    if sigma < 3.0:
        return cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    h, w = img.shape[:2]
    small = cv2.resize(img, ((w + 1) // 2, (h + 1) // 2), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma / 2, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _forward_scatter(direct: np.ndarray, range_m: np.ndarray, k: float) -> np.ndarray:
    """Range-dependent Gaussian blur, sigma = k * range pixels (capped at 6), by linear
    interpolation between copies blurred with sigma 0, 0.75, 1.5, 3 and 6 pixels."""
    levels = np.asarray(_SCATTER_LEVELS, np.float32)
    sig = np.minimum(np.float32(k) * range_m, levels[-1])
    a = np.clip(np.searchsorted(levels, sig, side="right") - 1, 0, len(levels) - 2)
    w = ((sig - levels[a]) / (levels[a + 1] - levels[a]))[..., None]
    need = int(a.max()) + 2
    stack = np.stack([direct] + [_blur(direct, float(s)) for s in levels[1:need]])
    ii, jj = np.indices(a.shape, sparse=True)
    return (stack[a, ii, jj] * (1 - w) + stack[a + 1, ii, jj] * w).astype(np.float32)


def vignette(image: np.ndarray, camera: Camera, strength: float) -> np.ndarray:
    """Multiply by a cos^4-like radial falloff, 1 at the principal point, 1 - strength at the
    image corner."""
    c4 = camera.range_per_z() ** -4  # cos^4 of the angle off axis
    corner = float(c4.min())
    g = 1.0 - np.float32(strength) * (1.0 - c4) / np.float32(max(1.0 - corner, 1e-6))
    return (image * g[..., None]).astype(np.float32)


def sensor_noise(image: np.ndarray, rng: np.random.Generator, *, shot: float, read: float) -> np.ndarray:
    """Add Gaussian noise of variance ``shot`` I + ``read``^2 (shot + read noise), clip to [0, 1]."""
    sd = np.sqrt(np.clip(image, 0, None) * np.float32(shot) + np.float32(read * read))
    noisy = image + sd * rng.standard_normal(image.shape, dtype=np.float32)
    return np.clip(noisy, 0, 1, out=noisy)


def quantize8(image: np.ndarray) -> np.ndarray:
    """Round to the 8-bit grid (k / 255)."""
    return (np.round(np.clip(image, 0, 1) * 255.0) / 255.0).astype(np.float32)


def sensor_effects(image: np.ndarray, camera: Camera, effects: Effects,
                   rng: np.random.Generator) -> np.ndarray:
    """Vignetting and noise, in that order, as switched on in ``effects`` (linear light, float,
    before the 8-bit rounding)."""
    if effects.vignetting > 0:
        image = vignette(image, camera, effects.vignetting)
    if effects.noise_shot > 0 or effects.noise_read > 0:
        image = sensor_noise(image, rng, shot=effects.noise_shot, read=effects.noise_read)
    return image


def camera_effects(image: np.ndarray, camera: Camera, effects: Effects,
                   rng: np.random.Generator) -> np.ndarray:
    """Vignetting, noise and quantisation, in that order, as switched on in ``effects``."""
    image = sensor_effects(image, camera, effects, rng)
    return quantize8(image) if effects.quantize else image


def sensor_output(image: np.ndarray, camera: Camera, effects: Effects,
                  rng: np.random.Generator) -> dict:
    """:func:`camera_effects` for the renderers: ``rgb`` (linear light, rounded to the 8-bit grid
    when ``effects.quantize``) and ``rgb_unrounded`` (the same before rounding). An sRGB-encoded
    file is encoded from the latter, so it is rounded once, after the encoding, as a camera does
    (rounding in linear light first leaves only 183 of the 256 sRGB codes reachable)."""
    raw = sensor_effects(image, camera, effects, rng)
    return {"rgb": quantize8(raw) if effects.quantize else raw, "rgb_unrounded": raw}
