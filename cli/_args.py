"""Argument types shared by the subcommands: a bad value is refused by argparse (exit 2, one
``error:`` line naming the option) before any work starts."""

from __future__ import annotations

import argparse
import math


def _number(kind, text: str):
    try:
        value = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                         f"got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _bounded(kind, text: str, low, *, strict: bool):
    value = _number(kind, text)
    if value < low or (strict and value == low):
        raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {low}, got {text}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    return _bounded(int, text, 1, strict=False)


def positive_odd_int(text: str) -> int:
    """An odd integer >= 1 (a prior's square patch has a centre pixel)."""
    value = _number(int, text)
    if value < 1 or value % 2 == 0:
        raise argparse.ArgumentTypeError(f"must be a positive odd integer, got {text}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    return _bounded(int, text, 0, strict=False)


def positive_float(text: str) -> float:
    """A finite number > 0."""
    return _bounded(float, text, 0, strict=True)


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    return _bounded(float, text, 0, strict=False)


def finite_float(text: str) -> float:
    """Any finite number."""
    return _number(float, text)


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are the CLI's one line on stderr (exit 2), without the
    usage block argparse prints first (``--help`` still shows it)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def size_hw(text: str) -> tuple[int, int]:
    """argparse type: ``"HxW"`` -> ``(H, W)`` through the one size parser, :func:`uwprior.io.parse_size`."""
    import argparse

    from uwprior.errors import InputError
    from uwprior.io import parse_size

    try:
        return parse_size(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_frames_source(p, *, intrinsics_help: str) -> None:
    """The video-input options of the self-supervised commands (``train-ssl``, ``adapt``):
    ``--video FILE`` or ``--frames DIR`` (one required), ``--intrinsics fx,fy,cx,cy``, ``--out RUN``."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--video", metavar="FILE", help="a video file (mp4, avi, ...)")
    src.add_argument("--frames", metavar="DIR",
                     help="a folder of frames, a dataset folder (rgb/ + dataset.json) or a folder of dataset folders")
    p.add_argument("--intrinsics", metavar="fx,fy,cx,cy",
                   help=f"pinhole intrinsics in pixels at the original frame size ({intrinsics_help})")
    p.add_argument("--out", required=True, metavar="RUN", help="run folder")
