"""uwdepth: monocular depth in water.

The physics lives in the top-level package :mod:`uwprior` (NumPy, Numba, OpenCV; no torch).
The learned part is :mod:`uwdepth.refine` (PyTorch) and the command line is :mod:`uwdepth.cli`.
"""

__version__ = "0.1.0"
