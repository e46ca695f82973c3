"""Publish a finished build to an object store (``--out s3://bucket/prefix``, or any URI
``pyarrow.fs.FileSystem.from_uri`` opens: ``gs://``, ``hdfs://``, ``file://``).

The build itself runs in a local staging directory (journal, lock, resume: all of build.py, on a
POSIX file system where a rename is atomic), and ``publish`` mirrors it: every shard is uploaded
as ``NAME.tmp`` and then moved to its name, the manifest last, so a reader that finds
``manifest.json`` finds every shard it names complete. An object store has no rename; the move
is a server-side copy and delete, which readers never see half done. A publish killed midway is
resumed by the next build: a shard already there with the SHA-256 the manifest gives it (kept in
the object's metadata) is not sent again, and the old manifest is removed before any shard changes.

Credentials and the endpoint come from the URI's query (``?endpoint_override=HOST:PORT&scheme=http``)
or the usual AWS environment variables.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from uniskill_data.errors import BuildError
from uniskill_data.shards.layout import MANIFEST, TMP_SUFFIX


def is_remote(out: str | os.PathLike) -> bool:
    return "://" in str(out) and not str(out).startswith("file://")


def default_staging(url: str) -> Path:
    """Where a build for ``url`` is staged unless ``--staging`` says otherwise."""
    root = Path(os.environ.get("UNISKILL_CACHE", "~/.cache/uniskill-data")).expanduser()
    return root / "staging" / hashlib.sha256(url.encode()).hexdigest()[:16]


def open_remote(url: str):
    """(pyarrow FileSystem, base path inside it) for ``url``; the error names the URL."""
    import pyarrow.fs as pafs

    try:
        return pafs.FileSystem.from_uri(url)
    except Exception as exc:  # pyarrow raises ArrowInvalid, OSError, ... by scheme
        raise BuildError(f"--out {url}: cannot open it as an object store ({exc})") from None


SHA_KEY = "uniskill-sha256"


def _remote_sha(fs, path: str) -> str | None:
    try:
        with fs.open_input_stream(path) as f:
            meta = f.metadata() or {}
    except (FileNotFoundError, OSError):
        return None
    value = meta.get(SHA_KEY.encode(), meta.get(SHA_KEY))
    return value.decode() if isinstance(value, bytes) else value


def publish(local: Path, url: str, shards: list[tuple[str, str]]) -> None:
    """Mirror the shards of a finished build in ``local`` and then its manifest to ``url``."""
    fs, base = open_remote(url)
    base = base.rstrip("/")
    try:
        fs.delete_file(f"{base}/{MANIFEST}")  # no manifest may name shards that are changing
    except (FileNotFoundError, OSError):
        pass
    try:
        for rel, sha in [*shards, (MANIFEST, None)]:
            src = local / rel
            dst = f"{base}/{rel}"
            if sha is not None and _remote_sha(fs, dst) == sha:
                continue  # sent by an earlier, interrupted publish
            tmp = dst + TMP_SUFFIX
            meta = {SHA_KEY: sha} if sha else None
            with open(src, "rb") as f, fs.open_output_stream(tmp, metadata=meta) as o:
                while chunk := f.read(8 << 20):
                    o.write(chunk)
            fs.move(tmp, dst)
    except OSError as exc:
        raise BuildError(f"--out {url}: uploading the build from {local} failed ({exc}); "
                         "run the same build again to resume the upload") from None
