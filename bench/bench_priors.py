"""Speed of the physics priors: ms per 480x640 frame, one thread, beside the NumPy/SciPy references.

Run by hand (prints a table; nothing is asserted)::

    python bench/bench_priors.py                    # 480x640, 1 thread, median of 7
    python bench/bench_priors.py --compile          # + first call with an empty Numba cache
    python bench/bench_priors.py --size 240x320 --threads 2 --smooth fast

The measuring code is ``uwdepth.cli.bench`` (the ``uwdepth bench`` subcommand); this script only
calls it, so both print the same numbers.
"""

import os
import sys


def _threads(argv: list[str]) -> str:
    for i, a in enumerate(argv):
        if a == "--threads" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--threads="):
            return a.split("=", 1)[1]
    return "1"


# BLAS threads (used by the references) must be fixed before NumPy starts its pool; Numba and
# OpenCV are set by uwdepth.cli.bench itself.
os.environ.setdefault("OMP_NUM_THREADS", _threads(sys.argv[1:]))

from uwdepth.cli import bench  # noqa: E402

if __name__ == "__main__":
    sys.exit(bench.main(sys.argv[1:]))
