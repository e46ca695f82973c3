"""``uniskill-data validate DIR``"""

from __future__ import annotations

import argparse
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check every checksum and that every sample decodes")
    p.add_argument("dataset", help="dataset directory")
    p.add_argument("--no-decode", action="store_true", help="check sizes, checksums and structure only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.validate import validate_dataset

    res = validate_dataset(args.dataset, decode=not args.no_decode)
    if res.ok:
        print(f"ok: {res.shards} shards, {res.episodes} episodes, {res.frames} frames, {res.pairs} pairs")
        return 0
    for p in res.problems:
        print(f"bad: {p}", file=sys.stderr)
    print(f"{len(res.problems)} problem(s) in {args.dataset}", file=sys.stderr)
    return 1
