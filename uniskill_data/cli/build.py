"""``uniskill-data build PIPELINE.yaml --out DIR``"""

from __future__ import annotations

import argparse
import os


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build shards + manifest from a pipeline YAML")
    p.add_argument("pipeline", help="pipeline YAML (see pipelines/)")
    p.add_argument("--out", required=True, help="output dataset directory")
    p.add_argument("--workers", type=int, default=os.cpu_count(), help="parallel episode workers (default: cores)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a pipeline key, e.g. --set pairs.per_episode=4 --set sources.0.path=/data")
    p.add_argument("--overwrite", action="store_true", help="replace an existing build in --out (deletes only files uniskill-data wrote)")
    p.add_argument("--cache", default=None, help="depth cache directory (default: $UNISKILL_CACHE/depth, else ~/.cache/uniskill-data/depth)")
    p.add_argument("--engine", default="embedded", choices=["embedded"], help="execution engine")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.summary import summarize

    cfg = load_pipeline(args.pipeline, args.overrides)
    manifest = run_build(
        cfg, args.out, workers=args.workers, engine=args.engine, overwrite=args.overwrite,
        progress=False if args.no_progress else None, depth_cache=args.cache,
    )
    print(summarize(manifest, args.out))
    return 0
