"""The training scaffold shared by the supervised loop (:mod:`uwdepth.refine.train`) and the
self-supervised one (:mod:`uwdepth.refine.ssl.train`): checkpoint header, safe loading, run
folders, ``log.jsonl`` and learning-rate schedules.

Checkpoints
    Every checkpoint is a dict with the header ``format`` (:data:`FORMAT`), ``version``
    (:data:`VERSION`) and ``kind`` (:data:`KINDS`: ``"refine-depthnet"`` for the supervised
    network, ``"ssl-depthnet"`` for a self-supervised run), plus tensors and plain values only, so
    that it loads with ``torch.load(weights_only=True)``: reading a checkpoint never runs code from
    the file. :func:`read_checkpoint` is the only loader; files written before the header existed
    (the shipped ``weights/*.pt``: ``format`` without ``kind``; early SSL runs: ``kind`` without
    ``format``) are recognised.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import torch

from uwprior.errors import InputError
from uwprior.io import atomic_write

FORMAT = "uwdepth-refine"
VERSION = 1
#: checkpoint kinds: the supervised network of :mod:`uwdepth.refine.model`, the self-supervised
#: DepthNet (+ PoseNet) of :mod:`uwdepth.refine.ssl`, the sparse-completion network of
#: :mod:`uwdepth.refine.completion`
KINDS = ("refine-depthnet", "ssl-depthnet", "completion")
#: learning-rate schedules (factor of the peak lr): ``warmup-cosine`` (linear warm-up, then cosine
#: from 1 to 0.01; the supervised loop), ``constant``, ``step`` (x0.1 for the last quarter,
#: Monodepth2's 15 of 20 epochs), ``cosine`` (half-cosine from 1 to 0.01)
LR_SCHEDULES = ("warmup-cosine", "constant", "step", "cosine")


def header(kind: str) -> dict:
    """The header every checkpoint starts with."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return {"format": FORMAT, "version": VERSION, "kind": kind}


def save_checkpoint_file(path: str | os.PathLike, obj: dict) -> Path:
    """Write a checkpoint dict (which must carry :func:`header`) atomically."""
    if obj.get("format") != FORMAT or obj.get("kind") not in KINDS:
        raise ValueError("a checkpoint must start with header(kind)")
    return atomic_write(path, lambda tmp: torch.save(obj, tmp), overwrite=True)


def checkpoint_kind(obj) -> str | None:
    """The kind of a loaded checkpoint dict, also for files older than the header; else None."""
    if not isinstance(obj, dict):
        return None
    kind = obj.get("kind")
    if obj.get("format") == FORMAT:
        return kind if kind in KINDS else ("refine-depthnet" if kind is None else None)
    return "ssl-depthnet" if kind == "ssl-depthnet" else None  # SSL runs before the header


def read_checkpoint(path: str | os.PathLike, *, kinds: tuple | None = None) -> dict:
    """Load a checkpoint safely (``weights_only=True``) and check its header.

    Missing, corrupt, foreign (another format, or a pickle that needs code to load), another
    version or a kind outside ``kinds`` raise :class:`InputError`. The returned dict has ``kind``
    set (also for files older than the header).
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: a folder, not a checkpoint file (a run folder's network is "
                         f"{path / 'model.pt'})")
    if not path.is_file():
        raise InputError(f"{path}: no such checkpoint file")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickles before refusing them
            warnings.simplefilter("ignore")
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated, foreign or unsafe files
        raise InputError(f"{path}: not a readable checkpoint ({type(exc).__name__})") from None
    kind = checkpoint_kind(obj)
    if kind is None:
        want = f" (expected {' or '.join(kinds)})" if kinds else ""
        raise InputError(f"{path}: not a uwdepth refine checkpoint{want}")
    if obj.get("version") != VERSION:
        raise InputError(f"{path}: checkpoint version {obj.get('version')} is not supported "
                         f"(expected {VERSION})")
    if kinds is not None and kind not in kinds:
        raise InputError(f"{path}: a {kind} checkpoint, expected {' or '.join(kinds)}")
    return {**obj, "kind": kind}


# ----------------------------------------------------------------------------------- run folder
#: A run folder's lock file: the process id of the run writing there (one writer per folder).
LOCK = ".uwdepth-run.lock"
#: The files a run writes at the top of its folder (what ``--overwrite`` clears before starting).
RUN_FILES = ("*.pt", "log.jsonl", "options.json", "config.json")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def lock_holder(path) -> int | None:
    """The id of a live process other than this one that holds ``path``'s run lock, else None."""
    try:
        pid = int((Path(path) / LOCK).read_text().strip() or 0)
    except (OSError, ValueError):
        return None
    return pid if pid > 0 and pid != os.getpid() and _alive(pid) else None


def claim(path) -> None:
    """Take ``path``'s run lock for this process (released at exit), or refuse in one line when a
    live run holds it: two runs writing into one folder mix their checkpoints and logs. A lock left
    by a killed run (its process gone) is taken over."""
    import atexit

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    lock = path / LOCK
    try:
        if int(lock.read_text().strip() or 0) == os.getpid():
            return  # this process holds it already (the command claims before the run folder does)
    except (OSError, ValueError):
        pass
    for _ in range(3):
        holder = lock_holder(path)
        if holder is not None:
            raise InputError(f"{path}: another run (process {holder}) is writing to this folder; wait "
                             "for it to end or give another --out")
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            if lock_holder(path) is None:  # stale: replace it
                lock.unlink(missing_ok=True)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        atexit.register(_release, lock, os.getpid())
        return
    raise InputError(f"{path}: cannot take the run lock {lock}")


def _release(lock: Path, pid: int) -> None:
    try:
        if int(lock.read_text().strip() or 0) == pid:
            lock.unlink()
    except (OSError, ValueError):
        pass


def clear_run_files(path) -> list:
    """Remove the files an earlier run left at the top of ``path`` (:data:`RUN_FILES`: checkpoints,
    log, options), for ``--overwrite``: a new run must not sit beside an old one's ``last.pt``,
    ``epoch_*.pt`` or weight averages. Other files are left alone. Returns the names removed."""
    path = Path(path)
    gone = []
    if path.is_dir():
        for pattern in RUN_FILES:
            for f in sorted(path.glob(pattern)):
                if f.is_file():
                    f.unlink()
                    gone.append(f.name)
    return gone


class RunFolder:
    """One training run's folder: ``log.jsonl``, JSON side files and checkpoints.

    Parameters
    ----------
    path : path
        The folder (created on the first write).
    resume : bool
        Continue the run: ``resume_file`` must exist; ``log.jsonl`` is appended to.
    overwrite : bool
        Start afresh in a folder that holds files (``log.jsonl`` is truncated). Without it, a
        non-empty folder is refused unless ``resume``.
    resume_file : str
        The checkpoint a resume starts from.
    check : bool
        Do the checks above (only one process of a distributed run needs to).
    """

    def __init__(self, path, *, resume: bool = False, overwrite: bool = False,
                 resume_file: str = "last.pt", check: bool = True):
        self.path = Path(path)
        self.resume = resume
        self.resume_file = resume_file
        if (check and not resume and self.path.exists() and not overwrite
                and any(p.name != LOCK for p in self.path.iterdir())):
            raise InputError(f"{self.path}: run folder exists and is not empty (pass --resume to continue "
                             "it or --overwrite to start over)")
        if resume and not (self.path / resume_file).is_file():
            raise InputError(f"{self.path / resume_file}: nothing to resume")
        # one writer per folder: an existing one is claimed now, a new one when it is created
        self._claim = check
        if check and self.path.is_dir():
            claim(self.path)
            self._claim = False
        self._log_started = resume

    def mkdir(self) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        if self._claim:
            claim(self.path)
            self._claim = False
        return self.path

    def log(self, record: dict) -> None:
        """Append one JSON line to ``log.jsonl`` (the first line of a fresh run truncates it)."""
        self.mkdir()
        with open(self.path / "log.jsonl", "a" if self._log_started else "w") as f:
            f.write(json.dumps(record) + "\n")
        self._log_started = True

    def resume_log(self, key: str, upto: int, *, missing: dict | None = None) -> int:
        """Make ``log.jsonl`` agree with the checkpoint a resume starts from.

        A kill can leave the log ahead of the checkpoint (lines of steps the resumed run will do
        again, and a half-written last line) or behind it (a kill between the checkpoint and its
        log line). Lines whose ``key`` is above ``upto`` and unreadable lines are dropped;
        ``missing`` (the checkpoint's own record, its ``key`` = ``upto``) is appended when the log
        does not reach ``upto``. The file is rewritten atomically. Returns the lines dropped.
        """
        from uwprior.io import atomic_write

        path = self.path / "log.jsonl"
        lines = path.read_text().splitlines() if path.is_file() else []
        kept, reached = [], None
        for line in lines:
            try:
                rec = json.loads(line)
                k = int(rec[key])
            except (ValueError, KeyError, TypeError):
                continue
            if k <= upto:
                kept.append(json.dumps(rec))
                reached = k if reached is None else max(reached, k)
        dropped = len(lines) - len(kept)
        restore = missing is not None and (reached is None or reached < upto)
        if restore:
            kept.append(json.dumps(missing))
        if dropped or restore:
            text = "".join(s + "\n" for s in kept)
            self.mkdir()
            atomic_write(path, lambda tmp: Path(tmp).write_text(text), overwrite=True)
        return dropped

    def save_json(self, name: str, obj) -> Path:
        from uwprior.io import save_json

        self.mkdir()
        return save_json(self.path / name, obj, overwrite=True)

    def save(self, name: str, obj: dict) -> Path:
        """Write a checkpoint (with its header) atomically."""
        self.mkdir()
        return save_checkpoint_file(self.path / name, obj)

    def load_resume(self, *, kinds: tuple | None = None, needs: tuple = ()) -> dict:
        """Read ``resume_file`` (:func:`read_checkpoint`); a file of the right kind that lacks one
        of the keys ``needs`` (a model file copied over it: no optimiser or step) raises
        :class:`InputError`."""
        path = self.path / self.resume_file
        obj = read_checkpoint(path, kinds=kinds)
        missing = [k for k in needs if k not in obj]
        if missing:
            raise InputError(f"{path}: holds no training state to resume (no {', '.join(missing)}): a "
                             f"model file, not the {self.resume_file} a run writes; start a new run instead")
        return obj


# -------------------------------------------------------------------------------- lr schedules
def warmup_cosine(step: int, total: int, warmup: int) -> float:
    """Factor of the peak lr: linear warm-up over ``warmup`` steps, then cosine from 1 to 0.01."""
    if step < warmup:
        return (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, total - warmup))
    return 0.01 + 0.99 * 0.5 * (1.0 + math.cos(math.pi * p))


def learning_rate(schedule: str, lr: float, step: int, total: int, *, warmup: int = 0) -> float:
    """Learning rate at ``step`` (0-based) of ``total`` with peak ``lr`` (see :data:`LR_SCHEDULES`)."""
    if schedule == "warmup-cosine":
        return lr * warmup_cosine(step, total, warmup)
    if schedule == "step":
        return lr * (0.1 if step >= 0.75 * total else 1.0)
    if schedule == "cosine":
        lo = lr / 100.0
        return lo + 0.5 * (lr - lo) * (1.0 + math.cos(math.pi * min(step, total) / total))
    if schedule == "constant":
        return lr
    raise ValueError(f"lr schedule must be one of {LR_SCHEDULES}, got {schedule!r}")


__all__ = ["FORMAT", "VERSION", "KINDS", "LR_SCHEDULES", "header", "save_checkpoint_file", "checkpoint_kind",
           "read_checkpoint", "RunFolder", "warmup_cosine", "learning_rate"]


def optimizer_step(loss, model, opt, sched, *, clip: float = 1.0) -> None:
    """One update: backward, gradient-norm clip, optimiser and lr-schedule step."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    opt.step()
    sched.step()
