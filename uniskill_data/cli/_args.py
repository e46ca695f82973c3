"""argparse value types shared by the subcommands: a bad value is rejected by argparse itself
(exit 2, one line naming the option), before any heavy import runs."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path


def positive_int(text: str) -> int:
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {value}")
    return value


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def output_file(*suffixes: str) -> Callable[[str], str]:
    """A file to be written: one of ``suffixes``, in a folder that exists (nothing is created)."""

    def check(text: str) -> str:
        path = Path(text).expanduser()
        if path.suffix.lower() not in suffixes:
            allowed = ", ".join(suffixes)
            raise argparse.ArgumentTypeError(f"{text}: unsupported format {path.suffix or '(none)'!r}; use {allowed}")
        parent = path.parent
        if not parent.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: folder {parent} does not exist")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
        return str(path)

    check.__name__ = "file"  # argparse names the type in some messages
    return check
