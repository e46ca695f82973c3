"""``uniskill-data report DIR --out report.html [--episodes N] [--seed S]``"""

from __future__ import annotations

import argparse

from uniskill_data.cli._args import output_file


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write a self-contained HTML report of a built dataset")
    p.add_argument("dataset", help="dataset directory (or its manifest.json)")
    p.add_argument("--out", required=True, metavar="FILE.html", type=output_file(".html", ".htm"),
                   help="the page to write (its folder must exist)")
    p.add_argument("--episodes", type=_positive, default=16, metavar="N",
                   help="episodes read per source for the motion histogram and the pair strips (default 16)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random pairs shown (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.report import write_report

    print(f"report    {write_report(args.dataset, args.out, episodes=args.episodes, seed=args.seed)}")
    return 0
