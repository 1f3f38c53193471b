"""Entry point of the ``uwdepth`` console script.

Each subcommand lives in its own module of this package with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Modules import their heavy dependencies
(torch, matplotlib) inside ``run`` so that ``uwdepth --help`` and the physics commands start fast.

Bad input (:class:`uwprior.errors.InputError`, a missing file, ...) becomes one line on stderr and
exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from . import adapt, bench, evaluate, inspect_cmd, predict, prior, restore, simulate, train, train_ssl

#: subcommand -> its module in this package
SUBCOMMANDS = {
    "prior": prior,
    "inspect": inspect_cmd,
    "evaluate": evaluate,
    "bench": bench,
    "simulate": simulate,
    "train": train,
    "predict": predict,
    "train-ssl": train_ssl,
    "adapt": adapt,
    "restore": restore,
}


def build_parser() -> argparse.ArgumentParser:
    from ._args import Parser

    parser = Parser(
        prog="uwdepth",
        description="Monocular depth in water: physics priors, synthetic water, learned refinement.",
    )
    parser.add_argument("--version", action="version", version="uwdepth 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, mod in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _one_line_warnings(command: str) -> None:
    """Warnings (e.g. sparse points outside the image) as one line each, without source lines."""
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"uwdepth {command}: warning: {message}", file=sys.stderr)
    warnings.showwarning = show


def main(argv: list[str] | None = None) -> int:
    from uwprior.errors import InputError

    from ._runtime import configure_process

    configure_process()  # before torch or OpenCV's FFmpeg start (see cli/_runtime.py)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a refused option (one line, exit 2)
        return int(exc.code or 0)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    _one_line_warnings(args.command)
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"uwdepth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError) as exc:
        print(f"uwdepth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uwdepth {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
