"""The `uniskill-data` command line.

Each subcommand lives in its own module exposing ``register(subparsers)``; argparse dispatches
through ``set_defaults(func=...)``. Adding a command means adding a module and one line in
``COMMANDS``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from uniskill_data import __version__
from uniskill_data.errors import UniskillError

# Module names under uniskill_data.cli, in the order `--help` lists them.
COMMANDS = ["build", "validate", "info", "inspect", "cache", "robosuite"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uniskill-data",
        description="Build, check, inspect and train from UniSkill frame-pair datasets.",
    )
    parser.add_argument("--version", action="version", version=f"uniskill-data {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"uniskill_data.cli.{name}")
        except ModuleNotFoundError as exc:  # a command whose module is not in this checkout
            if exc.name == f"uniskill_data.cli.{name}":
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except UniskillError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
