"""Entry point of the ``uwdepth`` console script.

Each subcommand lives in its own module of this package with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Modules import their heavy dependencies
(torch, matplotlib) inside ``run`` so that ``uwdepth --help`` and the physics commands start fast.

Bad input (:class:`uwprior.errors.InputError`, a missing file, ...) becomes one line on stderr and
exit code 2; never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# subcommand -> module name in this package
SUBCOMMANDS = {
    "prior": "prior",
    "inspect": "inspect_cmd",
    "evaluate": "evaluate",
    "bench": "bench",
    "simulate": "simulate",
    "train": "train",
    "predict": "predict",
    "train-ssl": "train_ssl",
    "restore": "restore",
}


def _load(name: str):
    try:
        return importlib.import_module(f"{__package__}.{SUBCOMMANDS[name]}")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.endswith(SUBCOMMANDS[name]):
            return None  # subcommand not built yet
        raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uwdepth",
        description="Monocular depth in water: physics priors, synthetic water, learned refinement.",
    )
    parser.add_argument("--version", action="version", version="uwdepth 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        mod = _load(name)
        if mod is None:
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from uwprior.errors import InputError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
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
