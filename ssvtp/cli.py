"""Entry point of the ``ssvtp`` command.

Each subcommand lives in :mod:`ssvtp.commands` as a module with ``register(subparsers)``; errors we
raise on purpose become a one-line message and exit status 2, never a traceback. A full disk,
which no user input causes and any long job can meet, is one line and status 1 as well: the
user frees space and runs the command again (a training run resumes from its last saved state).
"""

from __future__ import annotations

import argparse
import errno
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
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = f" writing {err.filename}" if err.filename else ""
        print(
            f"ssvtp: error: no space left on the device{where}; free some and run the same "
            "command again (a training run resumes from its last saved state)",
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print("ssvtp: interrupted", file=sys.stderr)
        return 130
    return status


if __name__ == "__main__":
    sys.exit(main())
