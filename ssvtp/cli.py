"""Entry point of the ``ssvtp`` command.

Each subcommand lives in :mod:`ssvtp.commands` as a module with ``register(subparsers)``; errors we
raise on purpose become a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from schemas.errors import SsvtpError
from ssvtp import __version__

# Subcommand modules, in the order ``ssvtp --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "ssvtp.commands.collect",
    "ssvtp.commands.sim",
    "ssvtp.commands.dataset",
    "ssvtp.commands.train",
    "ssvtp.commands.serve",
    "ssvtp.commands.checkpoints",
    "ssvtp.commands.task",
    "ssvtp.commands.eval",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ssvtp",
        description="Self-supervised visuo-tactile pretraining: collect, train, run tasks.",
    )
    parser.add_argument("--version", action="version", version=f"ssvtp {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module_name in COMMAND_MODULES:
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        status: int = args.handler(args)
    except SsvtpError as err:
        print(f"ssvtp: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ssvtp: interrupted", file=sys.stderr)
        return 130
    return status


if __name__ == "__main__":
    sys.exit(main())
