"""``uniskill-data cache info|prune``: look at and trim the depth cache."""

from __future__ import annotations

import argparse
import json
import re
import time

from uniskill_data.errors import ConfigError

_UNITS = {"": 1, "k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def parse_size(text: str) -> int:
    """``500M``, ``10G``, ``1.5GB``, ``2048`` (bytes) -> bytes (binary units)."""
    m = re.fullmatch(r"\s*(\d+(?:\.\d+)?)\s*([kmgt]?)(?:i?b)?\s*", text.lower())
    if not m:
        raise ConfigError(f"--max-size {text!r}: expected a size such as 500M, 10G or 2048")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "cache",
        help="inspect or trim the depth cache",
        description="The depth cache holds one depth map per unique stored frame, per model and resolution "
        "(default ~/.cache/uniskill-data/depth; $UNISKILL_CACHE/depth when UNISKILL_CACHE is set).",
    )
    sub = parser.add_subparsers(dest="cache_command", required=True, metavar="ACTION")

    info = sub.add_parser("info", help="entries and size, per model / resolution")
    info.add_argument("--cache", metavar="DIR", help="cache directory (default: see `cache --help`)")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=run_info)

    prune = sub.add_parser("prune", help="remove entries (criteria combine)")
    prune.add_argument("--cache", metavar="DIR", help="cache directory (default: see `cache --help`)")
    prune.add_argument("--older-than", type=float, metavar="DAYS", help="entries not used for DAYS days")
    prune.add_argument("--max-size", metavar="SIZE", help="then least recently used until at most SIZE (e.g. 20G)")
    prune.add_argument("--model", metavar="FINGERPRINT", help="entries of this model (fingerprint or prefix)")
    prune.add_argument("--all", action="store_true", help="every entry")
    prune.add_argument("--dry-run", action="store_true", help="say what would be removed, remove nothing")
    prune.set_defaults(func=run_prune)


def _cache_file(args: argparse.Namespace):
    """The cache file ``--cache`` (or the default) points at; nothing is created."""
    from pathlib import Path

    from uniskill_data.depth_cache import CACHE_FILE, default_cache_dir

    directory = Path(args.cache).expanduser() if args.cache else default_cache_dir()
    return directory / CACHE_FILE


def _file_sizes(path) -> dict[str, int]:
    """Bytes of the cache's files as ``ls -l`` shows them: the database and, if SQLite left them,
    its write-ahead log and shared-memory index."""
    from pathlib import Path

    files = [Path(path), Path(f"{path}-wal"), Path(f"{path}-shm")]
    return {p.name: p.stat().st_size for p in files if p.exists()}


def run_info(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from uniskill_data.depth_cache import CacheInfo, DepthCache

    path = _cache_file(args)
    if not path.exists():  # say so; do not create a folder just to report it empty
        if args.json:
            print(json.dumps({**CacheInfo(str(path), 0, 0, 0).to_dict(), "files": {}}, indent=2))
        else:
            print(f"{path}: 0 depth maps; no depth cache here yet (nothing has been built with depth: into it)")
        return 0
    with DepthCache(path.parent) as cache:
        info = cache.info()
    # Measured after closing: SQLite folds its write-ahead log back into the file on close, so
    # these are the sizes `ls -l` shows afterwards (measured while open, they were not).
    files = _file_sizes(path)
    info = replace(info, file_bytes=sum(files.values()))
    if args.json:
        print(json.dumps({**info.to_dict(), "files": files}, indent=2))
        return 0
    listing = ", ".join(f"{name} {n} B" for name, n in files.items())
    print(f"{info.path}: {info.entries} depth maps; depth maps {human(info.bytes)} ({info.bytes} B), "
          f"files on disk {human(info.file_bytes)} ({listing})")
    for s in info.spaces:
        used = time.strftime("%Y-%m-%d %H:%M", time.localtime(s.last_used))
        print(f"  model {s.model[:12]}  resolution {s.resolution}  {s.variant}: "
              f"{s.entries} maps, {human(s.bytes)} ({s.bytes} B), last used {used}")
    return 0


def run_prune(args: argparse.Namespace) -> int:
    from uniskill_data.depth_cache import DepthCache

    if args.older_than is not None and args.older_than < 0:
        raise ConfigError(f"--older-than {args.older_than}: must be >= 0 days")
    max_bytes = parse_size(args.max_size) if args.max_size is not None else None
    if not (args.all or args.model or args.older_than is not None or max_bytes is not None):
        raise ConfigError("prune needs a criterion: --all, --model FP, --older-than DAYS or --max-size SIZE")
    path = _cache_file(args)
    if not path.exists():
        print(f"{path}: no depth cache here; nothing to remove")
        return 0
    with DepthCache(path.parent) as cache:
        result = cache.prune(
            older_than_s=args.older_than * 86400 if args.older_than is not None else None,
            max_bytes=max_bytes,
            model=args.model,
            everything=args.all,
            dry_run=args.dry_run,
        )
        path = cache.path
    verb = "would remove" if args.dry_run else "removed"
    print(f"{path}: {verb} {result.removed} depth maps ({human(result.freed_bytes)}); {result.remaining} left")
    return 0
