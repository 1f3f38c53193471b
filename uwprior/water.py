"""Named water types: per-channel attenuation beta (1/m) and background light B_inf for a camera.

The ten Jerlov (1976) water types -- oceanic I, IA, IB, II, III and coastal 1C, 3C, 5C, 7C, 9C --
are given by their spectral diffuse attenuation coefficient K_d(lambda) in Jerlov, *Marine Optics*
(2nd ed., Elsevier 1976), Table XXVII. A camera channel is represented, as in UWCNN (Li, Anwar &
Porikli, "Underwater scene prior inspired deep underwater image and video enhancement", Pattern
Recognition 98, 2020, Sec. 3), by the wavelength where its sensitivity peaks: R = 650 nm,
G = 525 nm, B = 450 nm. UWCNN's per-metre "normalized residual energy ratio" is
N(lambda) = exp(-K_d(lambda)); here we keep the coefficient itself, beta_c = K_d(lambda_c) in 1/m,
so that t_c = exp(-beta_c d) = N(lambda_c)^d.

Note that in the ocean types red is attenuated most (beta_R > beta_G, beta_B) while in the turbid
coastal types 5C-9C yellow substance makes blue the most attenuated channel.

Background light. Jerlov gives no B_inf; we model it (a modelling choice, stated, not a measured
value) as the daylight left at the camera's depth below the surface, B_inf,c proportional to
E_c = exp(-beta_c * z_light) (the ambient light that backscatter redistributes, B_inf = b E / c in
Akkaynak & Treibitz, "A Revised Underwater Image Formation Model", CVPR 2018, with the
spectral shape of b/c taken flat), scaled so that its largest channel equals ``brightness``.

Revised model. Akkaynak & Treibitz (2018) separate the coefficient of the direct signal (beta_D)
from that of the backscatter (beta_B), which is spectrally flatter. We take beta_D = the Jerlov
beta and beta_B = (1 - s) beta_D + s mean(beta_D) with a flattening ``s`` (default 0.3); again a
stated modelling choice, not a published per-type value.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import InputError

#: The ten Jerlov water types, clearest first.
JERLOV_TYPES = ("I", "IA", "IB", "II", "III", "1C", "3C", "5C", "7C", "9C")
#: Oceanic types (open ocean), where red is attenuated most.
OCEANIC_TYPES = JERLOV_TYPES[:5]
#: Wavelength (nm) standing for each camera channel R, G, B (UWCNN, Li et al. 2020).
CHANNEL_WAVELENGTHS_NM = (650, 525, 450)

# K_d (1/m) at 650, 525, 450 nm (R, G, B): Jerlov 1976, Marine Optics, Table XXVII.
_JERLOV_KD = {
    "I": (0.360, 0.043, 0.019),
    "IA": (0.370, 0.048, 0.026),
    "IB": (0.375, 0.054, 0.036),
    "II": (0.400, 0.076, 0.068),
    "III": (0.445, 0.116, 0.135),
    "1C": (0.450, 0.130, 0.250),
    "3C": (0.460, 0.200, 0.390),
    "5C": (0.540, 0.310, 0.560),
    "7C": (0.630, 0.490, 0.890),
    "9C": (0.760, 0.780, 1.600),
}

# Default depth of the camera below the surface for the daylight that makes B_inf (m), and the
# brightness of B_inf's largest channel: mid-range values of the random sampler below.
DEFAULT_LIGHT_DEPTH_M = 5.0
DEFAULT_BRIGHTNESS = 0.5
DEFAULT_FLATTEN = 0.3
#: Probability of each Jerlov type (in JERLOV_TYPES order) when a water is drawn at random.
RANDOM_WEIGHTS = (0.12, 0.12, 0.12, 0.12, 0.12, 0.12, 0.12, 0.08, 0.05, 0.03)


def _vec3(x, name: str, *, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.size == 1:
        v = np.repeat(v, 3)
    if v.size != 3 or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be a finite scalar or 3 values (R, G, B), got {x!r}")
    if lo is not None and (v < lo).any():
        raise InputError(f"{name} must be >= {lo}, got {v.tolist()}")
    if hi is not None and (v > hi).any():
        raise InputError(f"{name} must be <= {hi}, got {v.tolist()}")
    return v.astype(np.float32)


@dataclass(frozen=True)
class WaterType:
    """Optical properties of one body of water, per camera channel (R, G, B).

    Attributes
    ----------
    name : str
        A Jerlov type (``"I"`` ... ``"9C"``) or ``"custom"``.
    beta : (3,) float32
        Attenuation coefficient of the direct signal, 1/m (beta_D of the revised model).
    B_inf : (3,) float32
        Background (veiling) light at infinite range, linear RGB in [0, 1].
    beta_b : (3,) float32
        Backscatter coefficient beta_B, 1/m, used only by the revised model; equals ``beta``
        for the simplified model.
    source : str
        Where the numbers come from.
    """

    name: str
    beta: np.ndarray
    B_inf: np.ndarray
    beta_b: np.ndarray
    source: str = ""
    params: dict = field(default_factory=dict)

    def transmission(self, distance_m) -> np.ndarray:
        """t_c = exp(-beta_c d) for an array of distances (m) -> shape ``distance.shape + (3,)``."""
        d = np.asarray(distance_m, dtype=np.float64)
        return np.exp(-d[..., None] * self.beta.astype(np.float64)).astype(np.float32)

    def to_dict(self) -> dict:
        """JSON-ready description (units in the keys)."""
        return {"name": self.name, "beta_per_m": [round(float(v), 6) for v in self.beta],
                "beta_b_per_m": [round(float(v), 6) for v in self.beta_b],
                "B_inf": [round(float(v), 6) for v in self.B_inf], "source": self.source,
                "params": self.params}


def _background(beta: np.ndarray, light_depth_m: float, brightness: float) -> np.ndarray:
    e = np.exp(-beta.astype(np.float64) * light_depth_m)
    return (brightness * e / e.max()).astype(np.float32)


def _flatten(beta: np.ndarray, s: float) -> np.ndarray:
    return ((1.0 - s) * beta + s * beta.mean()).astype(np.float32)


def _key(name) -> str:
    key = str(name).strip().upper()
    if len(key) == 2 and key[0] == "C" and key[1].isdigit():
        key = key[1] + "C"
    if key not in _JERLOV_KD:
        raise InputError(f"unknown water type {name!r}; choose from {', '.join(JERLOV_TYPES)}, "
                         "'random' or give beta and B_inf")
    return key


def jerlov(name: str, *, light_depth_m: float = DEFAULT_LIGHT_DEPTH_M,
           brightness: float = DEFAULT_BRIGHTNESS, flatten: float = DEFAULT_FLATTEN,
           beta_scale: float = 1.0) -> WaterType:
    """A Jerlov water type with its Table XXVII attenuation and a modelled B_inf.

    Parameters
    ----------
    name : str
        One of :data:`JERLOV_TYPES` (case-insensitive; ``"C1"`` is accepted for ``"1C"``).
    light_depth_m : float
        Depth of the camera below the surface (m); sets the colour of B_inf.
    brightness : float
        Value of B_inf's largest channel, in (0, 1].
    flatten : float
        Flattening s in [0, 1] of beta_B towards the channel mean (revised model only).
    beta_scale : float
        Multiplies the table's beta (natural variation within a type); 1 = the table.
    """
    key = _key(name)
    if not light_depth_m >= 0:
        raise InputError(f"light_depth_m must be >= 0, got {light_depth_m}")
    if not 0 < brightness <= 1:
        raise InputError(f"brightness must be in (0, 1], got {brightness}")
    if not 0 <= flatten <= 1:
        raise InputError(f"flatten must be in [0, 1], got {flatten}")
    if not beta_scale > 0:
        raise InputError(f"beta_scale must be > 0, got {beta_scale}")
    beta = (np.array(_JERLOV_KD[key], np.float64) * beta_scale).astype(np.float32)
    source = "Jerlov 1976 Marine Optics Table XXVII, K_d at 650/525/450 nm"
    if beta_scale != 1.0:
        source += f" x {beta_scale:.3f}"
    return WaterType(name=key, beta=beta, B_inf=_background(beta, light_depth_m, brightness),
                     beta_b=_flatten(beta, flatten), source=source + "; B_inf modelled (uwprior.water)",
                     params={"light_depth_m": float(light_depth_m), "brightness": float(brightness),
                             "flatten": float(flatten), "beta_scale": float(beta_scale)})


def custom(beta, B_inf, *, beta_b=None) -> WaterType:
    """A user-given water: ``beta`` (1/m, > 0), ``B_inf`` in [0, 1], optional ``beta_b`` (1/m)."""
    b = _vec3(beta, "beta", lo=0.0)
    if (b <= 0).any():
        raise InputError(f"beta must be > 0 per channel, got {b.tolist()}")
    bb = b if beta_b is None else _vec3(beta_b, "beta_b", lo=0.0)
    return WaterType(name="custom", beta=b, B_inf=_vec3(B_inf, "B_inf", lo=0.0, hi=1.0),
                     beta_b=bb, source="user-given")


def get_water(spec) -> WaterType:
    """A :class:`WaterType` from a name (``"I"`` ... ``"9C"``), a WaterType, or a dict with
    ``beta`` and ``B_inf`` (and optional ``beta_b``)."""
    if isinstance(spec, WaterType):
        return spec
    if isinstance(spec, dict):
        if "beta" not in spec or "B_inf" not in spec:
            raise InputError("a custom water needs 'beta' and 'B_inf'")
        return custom(spec["beta"], spec["B_inf"], beta_b=spec.get("beta_b"))
    if isinstance(spec, str):
        return jerlov(spec)
    raise InputError(f"cannot make a water type from {spec!r}")


def sample_water(rng: np.random.Generator, spec="random", *,
                 median_range_m: float | None = None) -> WaterType:
    """Draw a water for one rendering.

    ``spec="random"`` picks a Jerlov type with :data:`RANDOM_WEIGHTS` (clear and moderately
    turbid water more often than the very turbid 5C-9C, in which little is visible beyond a few
    metres), a light depth of up to 20 m, a brightness of 0.2-0.8, a backscatter flattening 0-0.6,
    and scales beta by 0.6-1.3 (natural variation within a type). A name keeps that type's beta
    and draws B_inf the same way; a WaterType or dict is returned as it is.

    The light depth is at most 3 / max(beta) so that every channel of the daylight keeps >= e^-3 (5 %)
    (deeper, B_inf turns into an implausibly saturated single colour).

    With ``median_range_m`` (the median distance of the scene, m) a random water's beta scale is
    instead drawn so that the optical depth of the clearest channel at that distance,
    min(beta) * median_range_m, is uniform in [0.1, 1.6] (scale clipped to [0.25, 2]): the
    scene is then neither invisible nor unattenuated. The scale is recorded in ``params``.
    """
    if isinstance(spec, (WaterType, dict)):
        return get_water(spec)
    name = str(spec)
    scale = 1.0
    if name.lower() == "random":
        p = np.asarray(RANDOM_WEIGHTS, float)
        name = JERLOV_TYPES[int(rng.choice(len(JERLOV_TYPES), p=p / p.sum()))]
        scale = float(rng.uniform(0.6, 1.3))
        if median_range_m is not None and median_range_m > 0:
            tau = float(rng.uniform(0.1, 1.6))
            scale = float(np.clip(tau / (min(_JERLOV_KD[name]) * median_range_m), 0.25, 2.0))
    name = _key(name)
    max_depth = 3.0 / (max(_JERLOV_KD[name]) * scale)
    return jerlov(name, light_depth_m=float(rng.uniform(0.2, 1.0) * min(20.0, max_depth)),
                  brightness=float(rng.uniform(0.2, 0.8)), flatten=float(rng.uniform(0.0, 0.6)),
                  beta_scale=scale)
