"""Archive jobs: one per-frame function, mapped by a local process pool or by Dask distributed,
with a manifest that lets a rerun resume exactly.

A command says what it does to one image with a :class:`FrameJob` (``prior``: :class:`PriorJob
<uwdepth.cli.prior.PriorJob>`, ``predict``: :class:`PredictJob <uwdepth.cli.predict.PredictJob>`, ``restore``:
:class:`RestoreJob <uwdepth.cli.restore.RestoreJob>`). :func:`run_frame` is the per-frame function, the same
wherever it runs; :func:`run_job` plans, maps it and reports. Schedulers:

* ``--workers 1`` (default): in this process.
* ``--workers N``: a local pool of N processes (spawned, so torch and Numba start clean).
* ``--scheduler tcp://HOST:PORT``: an existing Dask cluster. Workers must see the inputs and the
  output folder under the same paths as this machine (a shared filesystem) and have uwdepth
  installed. ``--scheduler local:N``: a Dask ``LocalCluster`` of N one-thread worker processes.

A job's state (the network of ``predict``) is loaded once per worker process
(:meth:`FrameJob.load`), not per frame.

The manifest ``<out>/manifest.jsonl`` has one JSON object per processed frame: ``input`` (the
absolute path the workers read), ``size`` (bytes) and ``mtime`` (seconds since the epoch) of the
input when it was read, ``outputs`` (paths relative to ``<out>``), ``status`` (``done`` or
``failed``), ``error`` (the one-line reason, or null), ``warnings`` (only where the job
returned some: its one-line warnings), ``seconds`` (time spent on the frame,
not counting the worker's set-up), ``worker`` (host:pid) and ``run`` (UTC start time of the run). Only the process that runs the
command writes it, one line per finished frame, flushed at once, so a killed run keeps the
records of what it finished. When a run stops early (Ctrl-C: status 130; ``--fail-fast`` after
a frame failed; a worker that cannot set up), the frames in flight end their set and are
recorded too before the command exits: with ``--threads``, with ``--workers N``, whose worker
processes never see the terminal's SIGINT and each end the frame they are on, and on Dask, whose
workers end the frame they are on and start no other of the run. (On Dask after Ctrl-C only the
results already taken are; ``--skip-existing`` still skips the others whose outputs exist.) The
file is only appended to: the **last** record of an input is its state (:func:`read_manifest`).
It is created with the first frame written, so a run that wrote nothing leaves nothing behind.

``--skip-existing`` skips a frame whose outputs all exist, unless the manifest's last record of it
was ``done`` with another size or mtime than the input has now (the input changed: done again).
Frames that failed have no outputs and are tried again.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from uwprior.errors import InputError

from ._args import positive_int

MANIFEST = "manifest.jsonl"
#: an input with one of these suffixes is a text file listing image paths, one per line
LIST_EXTS = (".txt", ".lst")
#: how long to try to reach a Dask scheduler before giving up
CONNECT_TIMEOUT_S = 30
#: how many failures (and skipped / redone inputs) are listed one by one on stderr
LIST_LIMIT = 20


# ------------------------------------------------------------------------------ arguments
def scheduler_address(text: str) -> str:
    """``local:N`` (N >= 1) or a Dask scheduler address ``tcp://HOST:PORT`` / ``tls://HOST:PORT``."""
    import argparse

    if text.startswith("local:"):
        positive_int(text[len("local:"):])
        return text
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls") or not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected local:N or tcp://HOST:PORT, got {text!r}")
    return text


def add_arguments(p, *, threads: str | None = None, progress: bool = True,
                  threads_help: str | None = None) -> None:
    """The options every archive command shares: ``--threads`` (when ``threads``, the help's
    subject, or ``threads_help``, the whole help, is given), the scheduling options,
    ``--overwrite``, ``--skip-existing`` and (``progress``) ``--no-progress``."""
    from ._args import nonneg_int

    if threads is not None or threads_help is not None:
        p.add_argument("--threads", type=nonneg_int, default=0,
                       help=threads_help or f"torch CPU threads per process{threads} (default 0: "
                                            "torch's default, one per core; with --workers N, cores / N)")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="local worker processes (default 1: this process)")
    p.add_argument("--scheduler", type=scheduler_address, default=None, metavar="ADDR",
                   help="run on Dask: tcp://HOST:PORT of an existing scheduler (workers must see "
                        "the same paths), or local:N for a local cluster of N workers; needs "
                        "pip install 'uwdepth[cluster]'")
    p.add_argument("--recursive", action="store_true",
                   help="walk folders into subfolders; outputs mirror the folder tree under --out")
    p.add_argument("--fail-fast", action="store_true",
                   help="stop at the first frame that fails (default: do the others, list failures)")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    p.add_argument("--skip-existing", action="store_true",
                   help="keep inputs whose outputs all exist, do the rest (resume an interrupted run)")
    if progress:
        p.add_argument("--no-progress", action="store_true", help="no progress bar")


# ---------------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class Frame:
    """One input image: ``path`` absolute; ``name`` its outputs' name relative to ``--out``
    without suffix (``0001``, or ``dive3/cam/0001`` from ``--recursive``); ``data`` what the
    command needs besides the image (``predict``: the sparse ranges)."""

    path: str
    name: str
    data: Any = field(default=None, compare=False, hash=False)


def _read_list(path: Path, exts: tuple) -> list[tuple[Path, str]]:
    base = path.parent.resolve()
    found = []
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text list of image paths (a {path.suffix} input is one path a "
                         "line, UTF-8)") from None
    for n, line in enumerate(text.splitlines(), 1):
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        p = Path(entry) if Path(entry).is_absolute() else path.parent / entry
        if not p.is_file():
            raise InputError(f"{path} line {n}: {entry}: no such file (a {path.suffix} input is a list "
                             "of image paths, one a line, relative to the list's folder)")
        if p.suffix.lower() not in exts:
            raise InputError(f"{path} line {n}: {entry}: not an image file (expected one of {', '.join(exts)})")
        rel = p.resolve()
        name = rel.relative_to(base).with_suffix("").as_posix() if rel.is_relative_to(base) else p.stem
        found.append((p, name))
    if not found:
        raise InputError(f"{path}: the list names no images")
    return found


def collect_inputs(inputs: Iterable[str | os.PathLike], *, recursive: bool = False,
                   allow_video: bool = False, exclude: str | os.PathLike | None = None) -> list[tuple[Path, str]]:
    """Expand files, folders and list files into ``(path, name)`` pairs in a stable order.

    ``name`` is the input's path relative to the folder or list file that named it, without the
    suffix; a file named directly is its stem. Folders give their images (and subfolders' with
    ``recursive``); a ``.txt``/``.lst`` file lists image paths, one a line (relative to the list's
    folder; blank lines and ``# ...`` skipped). Videos count only when named directly. Two inputs
    with one name (their outputs would collide) are refused. ``exclude`` is the command's output
    folder: images inside it are left out of ``recursive`` scans, and a folder input that is the
    output folder itself is refused, so that a rerun never reads the command's own outputs back in
    as inputs.
    """
    from uwprior.io import IMAGE_EXTS, list_images

    skip = Path(exclude).resolve() if exclude is not None else None

    def outside(q: Path) -> bool:
        return skip is None or not q.resolve().is_relative_to(skip)

    found: list[tuple[Path, str]] = []
    for item in inputs:
        p = Path(item)
        if p.is_dir() and skip is not None and p.resolve() == skip:
            raise InputError(f"{p}: is also the output folder; its outputs would be read as inputs on a "
                             "rerun: give --out another folder (a subfolder is fine)")
        if p.is_file() and p.suffix.lower() in LIST_EXTS:
            found += _read_list(p, IMAGE_EXTS)
        elif p.is_dir() and recursive:
            imgs = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in IMAGE_EXTS
                          and not any(part.startswith(".") for part in q.relative_to(p).parts) and outside(q))
            if not imgs:
                raise InputError(f"{p}: folder tree holds no images ({', '.join(IMAGE_EXTS)})")
            found += [(q, q.relative_to(p).with_suffix("").as_posix()) for q in imgs]
        else:  # list_images leaves out hidden files (macOS ._name, editors' .name), as recursive scans do
            found += [(q, q.stem) for q in list_images([p], allow_video=allow_video)]
    seen: dict[str, Path] = {}
    for path, name in found:
        if name in seen:
            same_folder = seen[name].parent.resolve() == path.parent.resolve()  # a.png beside a.mp4
            hint = ("rename one" if recursive or same_folder else
                    "name their common parent folder with --recursive, which mirrors subfolders, or rename one")
            raise InputError(f"{seen[name]} and {path} share the output name {name!r}; their outputs "
                             f"would collide ({hint})")
        seen[name] = path
    return found


# ------------------------------------------------------------------------------- the job
class FrameJob:
    """What a command does to one frame. Subclasses are frozen dataclasses of plain options (they
    are pickled to the workers and are the key of the per-worker cache), with ``command`` (the
    subcommand's name) and ``out`` (the output folder)."""

    command = "batch"
    out: str

    def outputs(self, frame: Frame) -> list[Path]:
        """The files :meth:`write` makes for ``frame`` (known before any work)."""
        raise NotImplementedError

    def kind(self, frame: Frame) -> str:
        """A label the summary counts done frames by (``predict``: metric or relative)."""
        return "frame"

    def current(self, frame: Frame) -> bool:
        """Whether ``frame``'s existing outputs were written as this run would write them (for
        ``--skip-existing``; ``predict``: the same kind of depth). Default: yes."""
        return True

    def load(self) -> Any:
        """State loaded once per worker process (e.g. the network); ``None`` if there is none."""
        return None

    def write(self, state: Any, frame: Frame, *, overwrite: bool) -> list[str] | None:
        """Read ``frame``, compute, write :meth:`outputs` as one set (all or none). May return
        one-line warnings: they go into the frame's record (``warnings``) and onto stderr."""
        raise NotImplementedError


class SetupError(RuntimeError):
    """A worker could not load the job's state: no frame can be done there."""


_LOADED: dict = {}
_LOAD_LOCK = threading.Lock()


def _state(job: FrameJob) -> Any:
    with _LOAD_LOCK:  # a Dask worker may run several threads
        if job not in _LOADED:
            while len(_LOADED) >= 2:  # a long-lived worker serving another job: drop the oldest
                _LOADED.pop(next(iter(_LOADED)))
            try:
                _LOADED[job] = job.load()
            except Exception as exc:
                raise SetupError(f"{socket.gethostname()}: cannot set up {job.command}: "
                                 f"{one_line(exc)}") from None
        return _LOADED[job]


def preload(job: FrameJob, state: Any) -> None:
    """Give this process the state the command has already loaded (the in-process scheduler)."""
    with _LOAD_LOCK:
        _LOADED[job] = state


def one_line(exc: BaseException, path: str = "") -> str:
    """The one-line reason of a failure, naming ``path`` if the message does not."""
    msg = str(exc) if isinstance(exc, (InputError, OSError)) else f"{type(exc).__name__}: {exc}"
    msg = (msg.strip().splitlines() or [type(exc).__name__])[0]
    return msg if not path or path in msg or Path(path).name in msg else f"{path}: {msg}"


def run_frame(job: FrameJob, frame: Frame, overwrite: bool) -> dict:
    """The per-frame function: write one frame's outputs; returns its manifest record.

    A failure of this frame (bad image, ...) is returned as ``status: failed`` with its one-line
    reason; a failure to set the worker up raises :class:`SetupError`.
    """
    state = _state(job)
    t0 = time.perf_counter()
    rec = {"input": frame.path, "size": None, "mtime": None,
           "outputs": [Path(p).relative_to(job.out).as_posix() for p in job.outputs(frame)],
           "status": "done", "error": None}
    try:
        st = os.stat(frame.path)
        rec["size"], rec["mtime"] = st.st_size, st.st_mtime
        # the plan found none of these files (else overwrite or skipped): if they are all there,
        # this run wrote them already (Dask reruns a task whose result was lost with its worker)
        outputs = job.outputs(frame)
        if overwrite or not outputs or not all(p.exists() for p in outputs):
            notes = job.write(state, frame, overwrite=overwrite)
            if notes:
                rec["warnings"] = list(notes)
    except Exception as exc:
        rec.update(status="failed", error=one_line(exc, frame.path))
    rec["seconds"] = round(time.perf_counter() - t0, 4)
    rec["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return rec


# -------------------------------------------------------------------------------- manifest
def read_manifest(out: str | os.PathLike) -> dict[str, dict]:
    """The last record of each input in ``<out>/manifest.jsonl`` (``{}`` without one). A line cut
    short by a killed run is ignored."""
    path = Path(out) / MANIFEST
    records: dict[str, dict] = {}
    if not path.is_file():
        return records
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
                records[rec["input"]] = rec
            except (ValueError, KeyError, TypeError):
                continue
    return records


class Manifest:
    """Appends records to ``<out>/manifest.jsonl``; created with the first frame done (failures
    before it wait in memory, and are dropped if nothing is ever written to a new folder)."""

    def __init__(self, out: Path, run: str):
        self.path, self.run, self._fh, self._waiting = out / MANIFEST, run, None, []

    def add(self, rec: dict) -> None:
        rec = {**rec, "run": self.run}
        if self._fh is None and rec["status"] != "done" and not self.path.exists():
            self._waiting.append(rec)
            return
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = open(self.path, "a", encoding="utf-8")
            for w in self._waiting:
                self._fh.write(json.dumps(w) + "\n")
            self._waiting = []
        self._fh.write(json.dumps(rec) + "\n")
        self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


# -------------------------------------------------------------------------------- schedulers
#: frames the in-process scheduler runs at once at most: each holds its own full-resolution maps
#: (~50-60 bytes per pixel in ``predict``, 2.6 GiB for a 6000x8000 image; README, "Large images")
MAX_IN_FLIGHT = 4


def in_flight(threads: int) -> tuple[int, int]:
    """``(frames at once, threads per frame)`` for ``threads`` CPU threads (0: one per core):
    one thread per frame, at most :data:`MAX_IN_FLIGHT` frames, the other threads shared out."""
    n = threads or os.cpu_count() or 1
    frames = max(1, min(n, MAX_IN_FLIGHT))
    return frames, max(1, n // frames)


def _in_process(job, tasks, threads: int = 1, leftover: list | None = None):
    """:func:`run_frame` over ``tasks`` in this process, in order: one after another, or with
    ``threads > 1`` that many frames at once in threads sharing the loaded state (for work that
    releases the GIL: torch, OpenCV, ``nogil`` Numba kernels). The first frame runs alone, so
    that lazy set-up (imports, compiled kernels, the network's inference copy) happens once.

    When the run stops early (Ctrl-C, raised here or thrown in at a ``yield`` by :func:`run_job`;
    ``--fail-fast``, which closes this generator at a ``yield``) the frames in flight finish their
    set, their records go into ``leftover``, and the stop goes on."""
    it = iter(tasks)
    if threads <= 1:
        for frame, overwrite in it:
            yield run_frame(job, frame, overwrite)
        return
    first = next(it, None)
    if first is None:
        return
    yield run_frame(job, *first)
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads, thread_name_prefix=f"uwdepth-{job.command}") as ex:
        pending: deque = deque()  # a future leaves it once its record is handed over
        try:
            for frame, overwrite in it:
                pending.append(ex.submit(run_frame, job, frame, overwrite))
                if len(pending) >= _window(threads):
                    rec = pending[0].result()
                    pending.popleft()
                    yield rec
            while pending:
                rec = pending[0].result()
                pending.popleft()
                yield rec
        except BaseException:  # frames not started are dropped, started ones finish their set
            for fut in pending:
                fut.cancel()
            ex.shutdown(wait=True)
            if leftover is not None:  # their outputs are written: they must be in the manifest
                leftover += [fut.result() for fut in pending
                             if not fut.cancelled() and fut.exception() is None]
            raise


def _window(n: int) -> int:
    # tasks in flight: enough to keep every worker busy, few enough that a stop is quick and that
    # a million-frame archive never sits in the scheduler at once
    return 2 * n + 2


#: frames per task of the pool and of Dask at most: a task costs about 1.5 ms (pool) and 5 ms
#: (Dask, scheduler on the same 2 busy cores) of bookkeeping (bench/bench_archive.py)
CHUNK = 4


def chunks(tasks: list, n: int) -> list[list]:
    """Group ``tasks`` into lists of up to :data:`CHUNK`, keeping >= 4 tasks per worker."""
    k = max(1, min(CHUNK, len(tasks) // (4 * n)))
    return [tasks[i:i + k] for i in range(0, len(tasks), k)]


def run_frames(job: FrameJob, chunk: list, run: str | None = None) -> list[dict]:
    """:func:`run_frame` over ``(frame, overwrite)`` pairs: one task of the pool or of Dask. The
    frames not started yet are left out in a pool worker whose pool is stopping, and on a Dask
    worker told that the run ``run`` stops (:func:`_stop_run`)."""
    recs = []
    for frame, ow in chunk:
        if (_STOP is not None and _STOP.is_set()) or run in _STOPPED_RUNS:
            break
        recs.append(run_frame(job, frame, ow))
    return recs


#: in a pool worker: the pool's stop event (set by the parent when the run stops early)
_STOP = None
#: on a Dask worker: the runs that stop early (a worker may outlive many runs: a token each)
_STOPPED_RUNS: set = set()


def _stop_run(run: str) -> None:
    """Run on every Dask worker (``Client.run``): start no other frame of the run ``run``."""
    _STOPPED_RUNS.add(run)


def _pool_worker_start(stop) -> None:
    """Set-up of a pool worker: Ctrl-C is the parent's to handle (it sets ``stop``, and the worker
    ends the frame it is on), so a worker is never cut off mid-frame by the terminal's SIGINT."""
    global _STOP
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _STOP = stop


@contextmanager
def _sigint_held():
    """SIGINT blocked in this thread meanwhile. A worker process started here inherits the blocked
    signal (across exec), so the terminal's Ctrl-C, sent to the whole process group, cannot stop
    it while it starts up, before :func:`_pool_worker_start`; a Ctrl-C that arrives meanwhile is
    raised here on leaving."""
    if not hasattr(signal, "pthread_sigmask"):  # Windows
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _pool(job, tasks, n: int, leftover: list):
    """:func:`run_frames` over ``tasks`` in a local pool of ``n`` spawned processes, in chunks
    (:func:`chunks`); the records come in the order the chunks finish.

    A worker that dies fails only its own frame (see below). When the run stops early (Ctrl-C, raised
    here or thrown in at a ``yield`` by :func:`run_job`; ``--fail-fast``, which closes this generator
    at a ``yield``; a worker that cannot set up) every worker ends the frame it is on (workers never
    see SIGINT themselves: :func:`_pool_worker_start`, :func:`_sigint_held`) and starts no other;
    the records of the frames done meanwhile, and of those that had arrived but were not handed
    over yet, go into ``leftover``, and the stop goes on.
    """
    import multiprocessing
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    todo = deque(chunks(tasks, n))
    again: deque = deque()  # frames a dead pool took with it: run again, one at a time
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    while todo or again:
        pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_pool_worker_start,
                                   initargs=(stop,))
        pending: dict = {}  # future -> (chunk, is a retry)
        ready: deque = deque()  # records arrived, not handed over yet
        lost: list = []
        broken = False
        try:
            while todo or again or pending:
                while not broken:
                    src = todo or again
                    if not src or len(pending) >= (_window(n) if src is todo else 1):
                        break
                    try:
                        with _sigint_held():  # submit starts the worker processes
                            pending[pool.submit(run_frames, job, src[0])] = (src[0], src is again)
                            src.popleft()
                    except BrokenProcessPool:
                        broken = True
                        break
                if not pending:
                    break
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    chunk, retry = pending.pop(fut)
                    try:
                        ready += fut.result()
                    except BrokenProcessPool:
                        broken = True
                        lost += [(frame, ow, retry) for frame, ow in chunk]
                while ready:
                    yield ready.popleft()
        except BaseException:  # whatever stops the run: the frames written must all be recorded
            stop.set()
            pool.shutdown(wait=True, cancel_futures=True)
            for fut, (chunk, retry) in pending.items():
                if fut.cancelled() or not fut.done():
                    continue
                if fut.exception() is None:
                    ready += fut.result()
                elif isinstance(fut.exception(), BrokenProcessPool):
                    lost += [(frame, ow, retry) for frame, ow in chunk]
            pending.clear()
            for frame, ow, _ in lost:
                _remove_temporaries(job, frame)
                rec = _died(job, frame, ow, "a worker process died while this frame was in flight")
                if rec["status"] == "done":
                    ready.append(rec)
            leftover += ready
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        # A pool whose worker died is unusable, and the executor also cancels every task it had
        # been given, started or still queued. Only now that every worker is gone are those frames
        # judged: done where their whole set of outputs is there; else they are run again, one at a
        # time in the next pool (most were never started: only the dying worker's frame is at
        # fault), and a frame that kills the pool when it runs alone has failed. Their temporary
        # files are removed.
        for frame, ow, retry in lost:
            _remove_temporaries(job, frame)
            rec = _died(job, frame, ow, "a worker process died while this frame was in flight "
                                        "(killed or out of memory)")
            if rec["status"] == "done" or retry:
                yield rec
            else:
                again.append([(frame, ow)])


def _remove_temporaries(job, frame: Frame) -> None:
    """Delete the temporary files (``.<stem>.<random>.tmp<suffix>``, :func:`uwprior.io.atomic_write_set`)
    a killed worker left for ``frame``'s outputs."""
    for p in job.outputs(frame):
        p = Path(p)
        for tmp in p.parent.glob(f".{p.stem}.*.tmp{p.suffix}"):
            try:
                tmp.unlink()
            except OSError:
                pass


def _take(it, k: int) -> list:
    out = []
    for _ in range(k):
        nxt = next(it, None)
        if nxt is None:
            break
        out.append(nxt)
    return out


def _died(job, frame: Frame, overwrite: bool, why: str) -> dict:
    """The record of a frame whose worker died. Its outputs, written as a set, may all be there
    (the worker died after writing them, before its result came back): then it is done."""
    outputs = job.outputs(frame)
    rec = {"input": frame.path, "size": None, "mtime": None,
           "outputs": [Path(p).relative_to(job.out).as_posix() for p in outputs],
           "status": "failed", "error": f"{frame.path}: {why}", "seconds": None, "worker": None}
    if not overwrite and all(p.exists() for p in outputs):  # absent before the run: written by it
        st = os.stat(frame.path)
        rec.update(status="done", error=None, size=st.st_size, mtime=st.st_mtime)
    return rec


def dask_client(address: str):
    """A ``distributed.Client`` for ``local:N`` (a new ``LocalCluster`` on 127.0.0.1, closed with
    the client) or a scheduler address."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: pip install 'uwdepth[cluster]'") from None
    if address.startswith("local:"):
        cluster = LocalCluster(n_workers=int(address[len("local:"):]), threads_per_worker=1,
                               processes=True, host="127.0.0.1", dashboard_address=None)
        client = Client(cluster)
        client._uwdepth_cluster = cluster
        return client
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)
    except OSError as exc:
        raise InputError(f"--scheduler {address}: cannot reach the Dask scheduler ({one_line(exc)})") from None


def close_client(client) -> None:
    cluster = getattr(client, "_uwdepth_cluster", None)
    client.close()
    if cluster is not None:
        cluster.close()


def _dask(job, tasks, client, leftover: list):
    """:func:`run_frames` over ``tasks`` on the Dask cluster of ``client``, in chunks; the records
    come in the order the chunks finish.

    When the run stops early by ``--fail-fast`` (which closes this generator at a ``yield``) or
    because a worker cannot set up, the workers are told to start no other frame of this run
    (:func:`_stop_run`) and the tasks in flight are waited for: a task Dask cancels while it runs
    still writes its frames, so its records are taken, and go into ``leftover`` with those that had
    arrived but were not handed over yet. On Ctrl-C the tasks in flight are only cancelled.
    """
    import uuid
    from collections import deque

    from distributed import KilledWorker, as_completed, wait

    n = max(1, sum(client.nthreads().values()))
    todo = iter(chunks(tasks, n))
    run = uuid.uuid4().hex
    pending: dict = {}
    ac = as_completed()

    def submit(k):
        for chunk in _take(todo, k):
            fut = client.submit(run_frames, job, chunk, run, pure=False)
            pending[fut.key] = (fut, chunk)
            ac.add(fut)

    def records(fut, chunk) -> list[dict]:
        try:
            return fut.result()
        except KilledWorker:
            return [_died(job, frame, ow, "the Dask worker died while processing this frame, on "
                                          "every try (killed, out of memory, or a crash in native "
                                          "code)") for frame, ow in chunk]

    submit(_window(n))
    ready: deque = deque()  # records arrived, not handed over yet
    try:
        for fut in ac:
            _, chunk = pending.pop(fut.key)
            ready += records(fut, chunk)
            while ready:
                yield ready.popleft()
            submit(1)
    except (GeneratorExit, SetupError):
        client.run(_stop_run, run, on_error="ignore")
        wait([f for f, _ in pending.values()])
        for fut, chunk in pending.values():
            try:
                ready += records(fut, chunk)
            except Exception:  # cancelled, or failed to set up: no frame of it was written
                pass
        leftover += ready
        raise
    finally:
        client.cancel([f for f, _ in pending.values()])


# ---------------------------------------------------------------------------------- the run
@dataclass
class Summary:
    """What a run did: frames written, skipped (outputs existed) and failed (their records)."""

    done: int = 0
    skipped: int = 0
    kinds: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    warnings: int = 0
    stopped: str | None = None
    seconds: float = 0.0


def _say(command: str, lines: list[str]) -> None:
    for line in lines[:LIST_LIMIT]:
        print(f"uwdepth {command}: {line}", file=sys.stderr)
    if len(lines) > LIST_LIMIT:
        print(f"uwdepth {command}: ... and {len(lines) - LIST_LIMIT} more like this", file=sys.stderr)


def plan(job: FrameJob, frames: list[Frame], *, overwrite: bool, skip_existing: bool):
    """``(tasks, skipped)``: the ``(frame, overwrite)`` pairs to do, and the frames skipped.

    Refuses existing outputs without ``overwrite``/``skip_existing`` before any work (see
    :func:`uwdepth.cli.outputs.plan_outputs`); with ``skip_existing`` a frame whose input changed
    since the manifest recorded it done is done again.
    """
    from .outputs import plan_outputs

    by_path = {f.path: f for f in frames}
    p = plan_outputs({f.path: job.outputs(f) for f in frames}, overwrite=overwrite,
                     skip_existing=skip_existing)
    skipped, changed, other = [], [], []
    if p.skipped:
        seen = read_manifest(job.out)
        for path in p.skipped:
            if not job.current(by_path[path]):
                other.append(path)
                continue
            rec = seen.get(path)
            if rec is not None and rec.get("status") == "done" and rec.get("size") is not None:
                st = os.stat(path)
                if (st.st_size, st.st_mtime) != (rec["size"], rec["mtime"]):
                    changed.append(path)
                    continue
            skipped.append(path)
    _say(job.command, [f"{f}: outputs exist, skipped (--skip-existing)" for f in skipped])
    _say(job.command, [f"warning: {f}: only part of its outputs exist; writing them again" for f in p.redone])
    _say(job.command, [f"warning: {f}: changed since its outputs were written (manifest); writing "
                       "them again" for f in changed])
    _say(job.command, [f"warning: {f}: its outputs were written with other options (another kind of "
                       "depth); writing them again" for f in other])
    todo = {**p.todo, **{c: True for c in changed + other}}
    tasks = [(f, todo[f.path]) for f in frames if f.path in todo]
    return tasks, [by_path[s] for s in skipped]


def run_job(job: FrameJob, frames: list[Frame], *, overwrite: bool = False, skip_existing: bool = False,
            workers: int = 1, scheduler: str | None = None, fail_fast: bool = False,
            progress: bool = True, state: Any = None, threads: int = 1) -> Summary:
    """Plan, map :func:`run_frame` over ``frames``, write the manifest, report failures.

    ``state``: the job's state already loaded here (used by the in-process scheduler instead of
    loading it again). ``threads``: frames the in-process scheduler runs at once (threads sharing
    ``state``; see :func:`_in_process`). Failures are listed on stderr as ``uwdepth CMD: error: ...`` lines (the
    first :data:`LIST_LIMIT`; all are in the manifest). Returns the :class:`Summary`; the command
    prints its own last line and exits 2 when ``summary.failed``.
    """
    from .outputs import FolderProgress

    t0 = time.perf_counter()
    if scheduler and workers > 1:
        raise InputError("--workers is for the local pool; with --scheduler give the workers to "
                         "the Dask cluster (local:N, or start N dask workers)")
    tasks, skipped = plan(job, frames, overwrite=overwrite, skip_existing=skip_existing)
    summary = Summary(skipped=len(skipped))
    if not tasks:
        return summary
    client = dask_client(scheduler) if scheduler else None
    if state is not None:
        preload(job, state)
    out = Path(job.out)
    by_path = {f.path: f for f, _ in tasks}
    manifest = Manifest(out, datetime.now(timezone.utc).isoformat(timespec="seconds"))
    leftover: list = []  # on an early stop: the records of the frames that finished as the scheduler stopped
    n = min(workers, len(tasks), os.cpu_count() or 1)
    if client is not None:
        results = _dask(job, tasks, client, leftover)
        has_dashboard = "dashboard" in client.scheduler_info().get("services", {})
        dash = client.dashboard_link if has_dashboard and not address_is_local(scheduler) else None
        if dash and progress:
            print(f"uwdepth {job.command}: Dask dashboard: {dash}", file=sys.stderr)
    elif n > 1:
        results = _pool(job, tasks, n, leftover)
    else:
        results = _in_process(job, tasks, max(1, min(threads, len(tasks))), leftover)

    def take(rec: dict, bar) -> bool:
        """Record one frame (manifest, warnings, counts); False where the run stops (--fail-fast)."""
        manifest.add(rec)
        for w in rec.get("warnings", ()):
            print(f"uwdepth {job.command}: warning: {w}", file=sys.stderr)
        summary.warnings += len(rec.get("warnings", ()))
        if rec["status"] == "done":
            summary.done += 1
            kind = job.kind(by_path[rec["input"]])
            summary.kinds[kind] = summary.kinds.get(kind, 0) + 1
        else:
            summary.failed.append(rec)
            if fail_fast:
                summary.stopped = "--fail-fast"
                return False
        bar.update()
        return True

    try:
        with FolderProgress(job.command, len(tasks), disable=not progress or len(tasks) < 2) as bar:
            try:
                for rec in results:
                    if not take(rec, bar):
                        break
            except KeyboardInterrupt:
                try:  # where it came here, not from the scheduler's wait, the scheduler stops now
                    results.throw(KeyboardInterrupt())
                except KeyboardInterrupt:
                    pass
                raise
            finally:
                # however the loop ended (--fail-fast, Ctrl-C, an error), the scheduler has stopped or
                # stops now, and the frames that finished meanwhile, written, are recorded too
                results.close()
                for rec in leftover:
                    take(rec, bar)
    except SetupError as exc:
        raise InputError(str(exc)) from None
    except Exception as exc:  # the scheduler lost, a connection closed, ...
        if client is None:
            raise
        raise InputError(f"--scheduler {scheduler}: the job stopped ({one_line(exc)}); the frames done "
                         f"are in {out / MANIFEST}: rerun with --skip-existing") from None
    finally:
        results.close()
        manifest.close()
        if client is not None:
            close_client(client)
    for rec in summary.failed[:LIST_LIMIT]:  # at the end, after the bar, each on its own line
        print(f"uwdepth {job.command}: error: {rec['error']}", file=sys.stderr)
    if len(summary.failed) > LIST_LIMIT:
        print(f"uwdepth {job.command}: error: ... and {len(summary.failed) - LIST_LIMIT} more failed "
              f"frames (all in {out / MANIFEST})", file=sys.stderr)
    summary.seconds = time.perf_counter() - t0
    return summary


def address_is_local(scheduler: str | None) -> bool:
    return bool(scheduler) and scheduler.startswith("local:")


def describe(summary: Summary, total: int) -> str:
    """``"N done, M skipped, K failed"`` (and how many were not started after a stop)."""
    left = total - summary.done - summary.skipped - len(summary.failed)
    parts = [f"{summary.done} done", f"{summary.skipped} skipped (outputs exist)",
             f"{len(summary.failed)} failed"]
    if left > 0:
        parts.append(f"{left} not started ({summary.stopped or 'stopped'})")
    return ", ".join(parts)
