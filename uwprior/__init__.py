"""uwprior: physics priors for monocular depth in water (NumPy, Numba, OpenCV; no torch).

>>> import uwprior
>>> rgb = uwprior.read_rgb("data_samples/underwater/rgb/0000.png")    # doctest: +SKIP
>>> res = uwprior.estimate(rgb, "udcp", patch=15)                      # doctest: +SKIP
>>> res.depth        # float32 HxW relative depth, larger = farther     # doctest: +SKIP

Every method returns a :class:`PriorResult`; ``.depth`` is always **relative depth** (larger =
farther, arbitrary scale and offset), never metric and never disparity.
"""

from __future__ import annotations

import importlib

from .errors import InputError
from .io import as_float_rgb, open_dataset, read_depth, read_rgb
from .result import PriorResult

__version__ = "0.1.0"

#: method name -> (module under uwprior.priors, function name, one-line description)
METHODS = {
    "ulad": ("ulad", "ulad", "ULAD attenuation degree AD, ULAD-Depth Eq. 3"),
    "ais": ("ulad", "ais_prior", "Attenuation Information Space map (AD, L, gradient); depth = AD"),
    "dcp": ("dark", "dcp", "dark channel prior, He et al. 2009"),
    "udcp": ("dark", "udcp", "underwater dark channel prior (G, B), Drews et al. 2013"),
    "mip": ("mip", "mip", "maximum intensity prior, Carlevaris-Bianco et al. 2010"),
    "ulap": ("ulap", "ulap", "underwater light attenuation prior, Song et al. 2018"),
    "ibla": ("ibla", "ibla", "blurriness and light absorption, Peng & Cosman 2017"),
    "gdcp": ("gdcp", "gdcp", "generalized dark channel prior, Peng et al. 2018"),
    "rmi": ("rmi", "rmi", "UDepth RMI space and its linear depth projection, Yu et al. 2023"),
}


def get_method(method: str):
    """Return the public function implementing ``method`` (see :data:`METHODS`)."""
    try:
        mod, fn, _ = METHODS[method]
    except KeyError:
        raise InputError(f"unknown method {method!r}; choose from {', '.join(METHODS)}") from None
    return getattr(importlib.import_module(f"uwprior.priors.{mod}"), fn)


def estimate(rgb, method: str, **options) -> PriorResult:
    """Run one physics prior on an RGB image.

    Parameters
    ----------
    rgb : ndarray
        HxWx3 RGB, float in [0, 1] or uint8/uint16 (converted once here).
    method : str
        A key of :data:`METHODS`.
    **options
        Keyword options of that method (e.g. ``patch=15``, ``smooth="fast"``).

    Returns
    -------
    PriorResult
        ``.depth`` float32 HxW relative depth (larger = farther), plus the method's transmission,
        background light and intermediate maps where it defines them.
    """
    fn = get_method(method)
    res = fn(as_float_rgb(rgb), **options)
    res.method = method
    return res


__all__ = ["estimate", "get_method", "METHODS", "PriorResult", "InputError", "read_rgb",
           "read_depth", "open_dataset", "as_float_rgb"]
