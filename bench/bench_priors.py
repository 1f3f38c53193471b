"""Speed of the physics priors: ms per 480x640 frame, one thread, beside the NumPy/SciPy references.

Run by hand (prints a table; nothing is asserted)::

    python bench/bench_priors.py                    # 480x640, 1 thread, median of 7
    python bench/bench_priors.py --compile          # + first call with an empty Numba cache
    python bench/bench_priors.py --size 240x320 --threads 2 --refine fast

The measuring code is ``uwdepth.cli.bench`` (the ``uwdepth bench`` subcommand); this script only
calls it, so both print the same numbers.
"""

import os
import sys

# One thread unless told otherwise, before NumPy/Numba/OpenCV start their pools.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from uwdepth.cli import bench  # noqa: E402

if __name__ == "__main__":
    sys.exit(bench.main(sys.argv[1:]))
