"""Process-wide settings every subcommand gets, applied once in :func:`uwdepth.cli.main.main`.

Both are environment defaults read by native libraries when they start, so they must be set
before torch (OpenMP) or OpenCV's FFmpeg back end is first used; a value the user has already
set is kept.

``OMP_WAIT_POLICY=PASSIVE``
    With the default (active) policy, idle OpenMP threads spin. On a machine whose cores are
    busy with other work that slows torch down: a tiny ``uwdepth train`` run (README,
    "Threads") took 17.6 s active and 8.7 s passive; passive threads sleep instead.
``OPENCV_FFMPEG_LOGLEVEL=-8``
    FFmpeg's own log ("moov atom not found", ...) went to stderr before our one-line error for a
    file that is not a video; the reader's failure is reported by us instead.
"""

from __future__ import annotations

import os

DEFAULTS = {"OMP_WAIT_POLICY": "PASSIVE", "OPENCV_FFMPEG_LOGLEVEL": "-8"}


def configure_process(environ=os.environ) -> None:
    """Set :data:`DEFAULTS` in ``environ`` where the user has not set them."""
    for key, value in DEFAULTS.items():
        environ.setdefault(key, value)


def set_torch_threads(threads: int) -> int:
    """``threads > 0``: use that many torch CPU threads; 0: torch's default (one per core).

    Returns the number of threads torch now uses.
    """
    import torch

    if threads > 0:
        torch.set_num_threads(threads)
    return torch.get_num_threads()


def cpu_description() -> str:
    """The CPU's model name, clock and widest vector extension, from ``/proc/cpuinfo`` (Linux;
    else :func:`platform.processor`), for benchmark output: timings of torch's kernels depend on
    the CPU more than on anything else (one project machine ran the network 5x slower on an AVX2
    host than the numbers measured before on another)."""
    import platform

    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return platform.processor() or platform.machine()
    field = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        field.setdefault(key.strip(), value.strip())
    flags = field.get("flags", "").split()
    vec = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), "no AVX")
    mhz = field.get("cpu MHz")
    return ", ".join(x for x in (field.get("model name") or platform.machine(),
                                 f"{float(mhz):.0f} MHz" if mhz else "", vec, f"{os.cpu_count()} cores") if x)
