"""``uniskill-data build PIPELINE.yaml --out DIR``"""

from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

from uniskill_data.cli._args import positive_int

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build shards + manifest from a pipeline YAML")
    p.add_argument("pipeline", help="pipeline YAML (see pipelines/)")
    p.add_argument("--out", required=True, help="output dataset directory")
    p.add_argument("--workers", type=positive_int, default=os.cpu_count(), help="parallel episode workers, at least 1 (default: cores)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a pipeline key, e.g. --set pairs.per_episode=4 --set sources.0.path=/data "
                   "(relative paths resolve against the current directory)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing build in --out (deletes only files uniskill-data wrote)")
    p.add_argument("--cache", default=None, help="cache directory of depth maps and VAE latents (default: $UNISKILL_CACHE/depth, else ~/.cache/uniskill-data/depth)")
    p.add_argument("--engine", default="embedded", choices=["embedded"], help="execution engine")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--allow-empty-sources", action="store_true",
                   help="build even if a source's path, camera or topic does not exist (that source is then empty)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.errors import ConfigError
    from uniskill_data.overrides import check_overrides

    # Mistakes in the arguments answer before the schema imports every format (numpy, OpenCV).
    out = Path(args.out).expanduser()
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out}: is a file, not a directory; choose a directory")
    check_overrides(args.pipeline, args.overrides)

    from uniskill_data.config import load_pipeline
    from uniskill_data.preflight import check_pipeline, find_problems

    cfg = load_pipeline(args.pipeline, args.overrides)
    if args.allow_empty_sources:
        for problem in find_problems(cfg):
            log.warning("%s; building anyway (--allow-empty-sources)", problem)
    else:
        check_pipeline(cfg, args.pipeline)

    from uniskill_data.build import run_build
    from uniskill_data.summary import summarize

    manifest = run_build(
        cfg, out, workers=args.workers, engine=args.engine, overwrite=args.overwrite,
        progress=False if (args.no_progress or args.quiet) else None, depth_cache=args.cache,
    )
    print(summarize(manifest, out))
    return 0
