"""``uniskill-data info DIR [--json] [--plot FILE.png]``"""

from __future__ import annotations

import argparse
import json

from uniskill_data.cli._args import output_file

PLOT_FORMATS = (".png", ".svg", ".pdf")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a built dataset")
    p.add_argument("dataset", help="dataset directory (or its manifest.json)")
    p.add_argument("--json", action="store_true", help="print the whole manifest as JSON")
    p.add_argument("--plot", metavar="FILE.png", type=output_file(*PLOT_FORMATS),
                   help=f"also plot per-source statistics to this file ({', '.join(PLOT_FORMATS)}; its folder must exist)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.summary import summarize

    manifest, root = load_manifest(args.dataset)
    if args.json:
        print(json.dumps(manifest.model_dump(mode="json"), indent=1))
    else:
        print(summarize(manifest, root))
    if args.plot:
        from uniskill_data.stats import plot_stats

        print(f"plot      {plot_stats(manifest.sources, args.plot)}")
    return 0
