"""``uniskill-data build PIPELINE.yaml --out DIR``"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from uniskill_data.cli._args import positive_int

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build shards + manifest from a pipeline YAML")
    p.add_argument("pipeline", help="pipeline YAML (see pipelines/)")
    p.add_argument("--out", required=True, help="output dataset directory, or an object store: s3://bucket/prefix (see --staging)")
    p.add_argument("--staging", default=None, metavar="DIR",
                   help="--out s3://...: the local directory the build runs in before it is uploaded "
                   "(default: $UNISKILL_CACHE/staging/<hash of the URI>)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="parallel episode workers, at least 1 (default: cores; --engine ray: the cluster's CPUs)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a pipeline key, e.g. --set pairs.per_episode=4 --set sources.0.path=/data "
                   "(relative paths resolve against the current directory)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing build in --out (deletes only files uniskill-data wrote)")
    p.add_argument("--cache", default=None, help="cache directory of depth maps and VAE latents (default: $UNISKILL_CACHE/depth, else ~/.cache/uniskill-data/depth)")
    p.add_argument("--engine", default="embedded", choices=["embedded", "ray"],
                   help="execution engine: embedded (a local process pool) or ray (local, or a cluster with --ray-address)")
    p.add_argument("--ray-address", default=None, metavar="auto|HOST:PORT",
                   help="--engine ray: join this running Ray cluster (default: start a local runtime for the build)")
    p.add_argument("--ray-gpus-per-depth-actor", type=float, default=None, metavar="N",
                   help="--engine ray: GPUs per depth actor (default: 1 where the cluster has GPUs, else 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--allow-empty-sources", action="store_true",
                   help="build even if a source's path, camera or topic does not exist (that source is then empty)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_data.errors import ConfigError
    from uniskill_data.overrides import check_overrides

    # Mistakes in the arguments answer before the schema imports every format (numpy, OpenCV).
    from uniskill_data.shards.remote import is_remote

    out = args.out if is_remote(args.out) else Path(args.out).expanduser()
    if args.staging is not None and not is_remote(args.out):
        raise ConfigError("--staging is for an object-store --out (s3://...); a directory --out is built in place")
    if not is_remote(out) and out.exists() and not out.is_dir():
        raise ConfigError(f"--out {args.out}: is a file, not a directory; choose a directory")
    check_overrides(args.pipeline, args.overrides)
    if args.engine != "ray" and (args.ray_address or args.ray_gpus_per_depth_actor is not None):
        raise ConfigError("--ray-address and --ray-gpus-per-depth-actor need --engine ray")
    if args.ray_gpus_per_depth_actor is not None and args.ray_gpus_per_depth_actor < 0:
        raise ConfigError(f"--ray-gpus-per-depth-actor {args.ray_gpus_per_depth_actor}: must be at least 0")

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
        engine_options={"address": args.ray_address, "gpus_per_depth_actor": args.ray_gpus_per_depth_actor},
        staging=args.staging,
    )
    print(summarize(manifest, out))
    return 0
