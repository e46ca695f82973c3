"""The `uniskill-data` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``; argparse dispatches
through ``set_defaults(func=...)``. Adding a command means adding a module and one line in
``COMMANDS``. Arguments are checked by argparse types (``_args``) before a command imports
anything heavy, so a bad value answers at once; every failure we expect exits 2 with one line.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from uniskill_data import __version__
from uniskill_data.errors import UniskillError

# Module names under uniskill_data.cli, in the order `--help` lists them.
COMMANDS = ["build", "validate", "info", "report", "inspect", "cache", "robosuite", "train", "skills", "eval"]


class Parser(argparse.ArgumentParser):
    """argparse, with a usage error on one line (argparse prints the usage block first)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="uniskill-data",
        description="Build, check and inspect UniSkill frame-pair datasets; record scripted robosuite demos.",
    )
    parser.add_argument("--version", action="version", version=f"uniskill-data {__version__}")
    _add_loudness(parser, argparse.SUPPRESS)
    parser.set_defaults(verbose=False, quiet=False)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"uniskill_data.cli.{name}")
        except ModuleNotFoundError as exc:  # a command whose module is not in this checkout
            if exc.name == f"uniskill_data.cli.{name}":
                continue
            raise
        module.register(sub)
    _each_subcommand(sub, lambda p: _add_loudness(p, argparse.SUPPRESS))
    return parser


def _add_loudness(parser: argparse.ArgumentParser, default) -> None:
    # SUPPRESS: a subcommand that is not given -v/-q keeps what was given before the command.
    loud = parser.add_mutually_exclusive_group()
    loud.add_argument("-v", "--verbose", action="store_true", default=default,
                      help="debug messages of uniskill-data, and every skipped input as it happens")
    loud.add_argument("-q", "--quiet", action="store_true", default=default,
                      help="print only errors and the final summary")


def _each_subcommand(sub: argparse._SubParsersAction, fn) -> None:
    """-v/-q work after the command name too (``uniskill-data build p.yaml -q``)."""
    for p in set(sub.choices.values()):
        fn(p)
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                _each_subcommand(action, fn)


def main(argv: list[str] | None = None) -> int:
    from uniskill_data.cli._logging import setup_logging

    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(verbose=args.verbose, quiet=args.quiet)
    try:
        return int(args.func(args) or 0)
    except UniskillError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `uniskill-data info --json | head`: the reader left; not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        return 0
    except OSError as exc:  # a file or folder we were pointed at cannot be used: say which, no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
