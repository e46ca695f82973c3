"""The depth cache: content-addressed, one SQLite file in a local directory.

An entry is keyed on ``(frame, model, resolution, variant)``:

- ``frame``: blake2b-128 of the exact stored-frame pixels (decoded RGB bytes plus their shape),
  so a frame is found again whatever episode, source or build it comes from;
- ``model``: the fingerprint of the checkpoint (a hash of its weights and config files);
- ``resolution``: the model input size;
- ``variant``: the normalisation, the storage format and the compute precision.

Change any of them and the key changes, so a stale entry can never be returned.

Why SQLite and not one file per entry: a build caches every stored frame (hundreds of thousands
of small blobs); SQLite keeps them in one file, makes each write batch one atomic transaction
(a build killed mid-write loses that batch and nothing else, and never leaves a half entry), and
lets several processes share the cache (WAL mode, a busy timeout, ``INSERT OR IGNORE`` so two
builds computing the same frame agree). Keep the directory on a local disk: SQLite's locking is
unreliable on network filesystems.
"""

from __future__ import annotations

import hashlib
import os
import sqlite3
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uniskill_data.errors import UniskillError

CACHE_FILE = "depth.sqlite"
SCHEMA_VERSION = 1
_TOUCH_BATCH = 1024  # last-used updates are written in batches: a warm build stays nearly read-only

_SCHEMA = """
CREATE TABLE IF NOT EXISTS depth (
    frame BLOB NOT NULL,
    model TEXT NOT NULL,
    resolution INTEGER NOT NULL,
    variant TEXT NOT NULL,
    blob BLOB NOT NULL,
    raw_min REAL NOT NULL,
    raw_max REAL NOT NULL,
    mean REAL NOT NULL,
    nbytes INTEGER NOT NULL,
    created REAL NOT NULL,
    used REAL NOT NULL,
    PRIMARY KEY (frame, model, resolution, variant)
);
CREATE INDEX IF NOT EXISTS depth_used ON depth (used);
"""


def _create_schema(db: sqlite3.Connection) -> None:
    # In one transaction with the version stamp, so two processes creating it at once agree.
    for statement in filter(str.strip, _SCHEMA.split(";")):
        db.execute(statement)
    db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")


class DepthCacheError(UniskillError):
    """The depth cache cannot be opened, read or written; the message names the file."""


def default_cache_dir() -> Path:
    """``$UNISKILL_CACHE/depth`` if set, else ``$XDG_CACHE_HOME/uniskill-data/depth``, else
    ``~/.cache/uniskill-data/depth``."""
    root = os.environ.get("UNISKILL_CACHE")
    if root:
        return Path(root).expanduser() / "depth"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "uniskill-data" / "depth"


def frame_key(rgb: np.ndarray) -> bytes:
    """The content address of a stored frame: its shape and its exact decoded pixels."""
    h = hashlib.blake2b(digest_size=16)
    h.update(np.asarray(rgb.shape, dtype=np.int64).tobytes())
    h.update(str(rgb.dtype).encode())
    h.update(np.ascontiguousarray(rgb).data)
    return h.digest()


@dataclass(frozen=True)
class CacheSpace:
    """Everything besides the frame that the stored depth depends on."""

    model: str
    resolution: int
    variant: str


@dataclass(frozen=True)
class CachedDepth:
    """One stored depth map (the shard blob) and its pre-normalisation range."""

    blob: bytes
    raw_min: float
    raw_max: float
    mean: float


@dataclass(frozen=True)
class SpaceInfo:
    model: str
    resolution: int
    variant: str
    entries: int
    bytes: int
    last_used: float


@dataclass(frozen=True)
class CacheInfo:
    path: str
    entries: int
    bytes: int  # payload (depth blobs)
    file_bytes: int  # on disk, including the SQLite write-ahead log
    spaces: list[SpaceInfo] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "entries": self.entries,
            "bytes": self.bytes,
            "file_bytes": self.file_bytes,
            "spaces": [s.__dict__ for s in self.spaces],
        }


@dataclass(frozen=True)
class PruneResult:
    removed: int
    freed_bytes: int
    remaining: int


class DepthCache:
    """Open (creating if needed) the cache in ``directory``. Use as a context manager or call
    ``close()``; last-used times of hits are written then."""

    def __init__(self, directory: str | Path | None = None):
        self.directory = Path(directory).expanduser() if directory is not None else default_cache_dir()
        self.path = self.directory / CACHE_FILE
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DepthCacheError(f"cannot create the depth cache directory {self.directory}: {exc}; "
                                  "pass --cache DIR or set UNISKILL_CACHE") from None
        self._touched: list[tuple[float, bytes, str, int, str]] = []
        try:
            # isolation_level=None: no implicit transactions; writes use BEGIN IMMEDIATE so two
            # processes never deadlock upgrading a read lock.
            self._db = sqlite3.connect(self.path, timeout=120.0, isolation_level=None)
            self._db.execute("PRAGMA busy_timeout = 120000")
            self._db.execute("PRAGMA journal_mode = WAL")
            # NORMAL in WAL mode: a killed process never corrupts the file or loses a committed
            # batch; only a power cut can lose the last batches (they are recomputed next time).
            self._db.execute("PRAGMA synchronous = NORMAL")
            version = self._db.execute("PRAGMA user_version").fetchone()[0]
            if version not in (0, SCHEMA_VERSION):
                raise DepthCacheError(
                    f"{self.path}: written by another version of uniskill-data (schema {version}, "
                    f"this one reads {SCHEMA_VERSION}); use another --cache DIR or delete the file"
                )
            if version == 0:
                self._write(_create_schema)
        except sqlite3.DatabaseError as exc:
            raise DepthCacheError(
                f"{self.path}: not a readable depth cache ({exc}); delete it or pass another --cache DIR"
            ) from None

    # --- lookups and writes -------------------------------------------------------------------

    def get(self, space: CacheSpace, frame: bytes) -> CachedDepth | None:
        row = self._query(
            "SELECT blob, raw_min, raw_max, mean FROM depth "
            "WHERE frame = ? AND model = ? AND resolution = ? AND variant = ?",
            (frame, space.model, space.resolution, space.variant),
        ).fetchone()
        if row is None:
            return None
        self._touched.append((time.time(), frame, space.model, space.resolution, space.variant))
        if len(self._touched) >= _TOUCH_BATCH:
            self.flush()
        return CachedDepth(bytes(row[0]), row[1], row[2], row[3])

    def put_many(self, space: CacheSpace, entries: Iterable[tuple[bytes, CachedDepth]]) -> None:
        """Insert entries in one transaction: all of them are stored, or (if the process dies
        first) none. An entry already there (another process computed it) is kept."""
        now = time.time()
        rows = [
            (frame, space.model, space.resolution, space.variant, d.blob, d.raw_min, d.raw_max,
             d.mean, len(d.blob), now, now)
            for frame, d in entries
        ]
        if rows:
            self._write(lambda db: db.executemany(
                "INSERT OR IGNORE INTO depth VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows))

    def flush(self) -> None:
        """Write the buffered last-used times of cache hits."""
        touched, self._touched = self._touched, []
        if touched:
            self._write(lambda db: db.executemany(
                "UPDATE depth SET used = ? WHERE frame = ? AND model = ? AND resolution = ? AND variant = ?",
                touched))

    def close(self) -> None:
        if getattr(self, "_db", None) is None:
            return
        try:
            self.flush()
        finally:
            self._db.close()
            self._db = None

    def __enter__(self) -> DepthCache:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- info and prune -----------------------------------------------------------------------

    def info(self) -> CacheInfo:
        self.flush()
        rows = self._query(
            "SELECT model, resolution, variant, COUNT(*), COALESCE(SUM(nbytes), 0), MAX(used) FROM depth "
            "GROUP BY model, resolution, variant ORDER BY model, resolution, variant"
        ).fetchall()
        spaces = [SpaceInfo(m, r, v, n, b, u) for m, r, v, n, b, u in rows]
        file_bytes = sum(
            p.stat().st_size for p in (self.path, Path(f"{self.path}-wal"), Path(f"{self.path}-shm")) if p.exists()
        )
        return CacheInfo(
            path=str(self.path),
            entries=sum(s.entries for s in spaces),
            bytes=sum(s.bytes for s in spaces),
            file_bytes=file_bytes,
            spaces=spaces,
        )

    def prune(
        self,
        *,
        older_than_s: float | None = None,
        max_bytes: int | None = None,
        model: str | None = None,
        everything: bool = False,
        dry_run: bool = False,
    ) -> PruneResult:
        """Remove entries: all of them; those of a model (fingerprint or its prefix); those not
        used for ``older_than_s`` seconds; then the least recently used until the payload is at
        most ``max_bytes``. Criteria combine (each removes more). Space is given back to the
        filesystem (VACUUM) unless ``dry_run``."""
        if not (everything or model or older_than_s is not None or max_bytes is not None):
            raise DepthCacheError("prune needs a criterion: --all, --model FP, --older-than DAYS or --max-size SIZE")
        self.flush()
        doomed: set[tuple] = set()
        cols = "frame, model, resolution, variant, nbytes"
        if everything:
            doomed.update(self._query(f"SELECT {cols} FROM depth").fetchall())
        if model:
            doomed.update(self._query(f"SELECT {cols} FROM depth WHERE model LIKE ? || '%'", (model,)).fetchall())
        if older_than_s is not None:
            cutoff = time.time() - older_than_s
            doomed.update(self._query(f"SELECT {cols} FROM depth WHERE used < ?", (cutoff,)).fetchall())
        if max_bytes is not None:
            total = self._query("SELECT COALESCE(SUM(nbytes), 0) FROM depth").fetchone()[0]
            total -= sum(r[4] for r in doomed)
            for row in self._query(f"SELECT {cols} FROM depth ORDER BY used, created"):
                if total <= max_bytes:
                    break
                if row not in doomed:
                    doomed.add(row)
                    total -= row[4]
        freed = sum(r[4] for r in doomed)
        remaining = self._query("SELECT COUNT(*) FROM depth").fetchone()[0] - len(doomed)
        if not dry_run and doomed:
            keys = [r[:4] for r in doomed]
            self._write(lambda db: db.executemany(
                "DELETE FROM depth WHERE frame = ? AND model = ? AND resolution = ? AND variant = ?", keys))
            try:
                self._db.execute("VACUUM")
                self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            except sqlite3.OperationalError:
                pass  # another process holds the file open in a transaction; space is reused later
        return PruneResult(removed=len(doomed), freed_bytes=freed, remaining=remaining)

    # --- sqlite plumbing ----------------------------------------------------------------------

    def _query(self, sql: str, params: tuple = ()) -> sqlite3.Cursor:
        try:
            return self._db.execute(sql, params)
        except sqlite3.DatabaseError as exc:
            raise DepthCacheError(f"{self.path}: cannot read the depth cache ({exc})") from None

    def _write(self, fn) -> None:
        try:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                fn(self._db)
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._db.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            raise DepthCacheError(
                f"{self.path}: cannot write the depth cache ({exc}); is the disk full or the directory read-only?"
            ) from None
