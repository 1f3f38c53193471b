"""Per-frame jobs for tests/test_batch.py that misbehave on purpose. They live in a module of their
own (not in the test file) so that worker processes, spawned by the local pool or by Dask, import
them by name."""

from __future__ import annotations

import os
from dataclasses import dataclass

from uwdepth.cli.prior import PriorJob


@dataclass(frozen=True)
class DyingPriorJob(PriorJob):
    """``prior``, except that the worker process dies (as if killed or out of memory) at the
    frame named ``die_on``."""

    die_on: str = ""

    def write(self, state, frame, *, overwrite: bool) -> None:
        if frame.name == self.die_on:
            os._exit(1)
        super().write(state, frame, overwrite=overwrite)


@dataclass(frozen=True)
class CountingPriorJob(PriorJob):
    """``prior`` whose per-worker state load appends the worker's pid to ``log``."""

    log: str = ""

    def load(self):
        with open(self.log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        return "loaded"


@dataclass(frozen=True)
class TimingPriorJob(PriorJob):
    """``prior`` that appends ``name thread start end`` of each frame to ``log`` (the in-process
    threads of :func:`uwdepth.cli.batch._in_process`)."""

    log: str = ""

    def write(self, state, frame, *, overwrite: bool) -> None:
        import threading
        import time

        t0 = time.perf_counter()
        super().write(state, frame, overwrite=overwrite)
        time.sleep(0.05)  # long enough for the frames of two threads to overlap
        with open(self.log, "a") as fh:
            fh.write(f"{frame.name} {threading.current_thread().name} {t0} {time.perf_counter()}\n")
