"""The build's output directory: whose it is, who may write it, and what a rebuild changes.

Rules (the README's "Output directory" states them for users):

- A directory is *ours* when it holds a uniskill-data ``manifest.json`` or a ``.build/`` with our
  journal, lock or build record. Only ours is ever cleaned up.
- A non-empty directory that is not ours is refused. ``--overwrite`` lets a build write beside its
  files, but never over one: a foreign file at a path we write (``manifest.json``,
  ``report.json``, ``shards/shard-NNNNNN.tar``) is still refused, by name.
- Cleaning up (``--overwrite``, or a resume dropping an unjournaled tail) deletes only the names we
  write; anything else in ``shards/`` or the directory is left alone.
- One build at a time: an exclusive ``fcntl`` lock on ``.build/lock``, held for the whole build and
  released by the kernel when the process dies, so a killed build never blocks the next one.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

from uniskill_data.errors import BuildError
from uniskill_data.shards.layout import MANIFEST, SHARD_DIR

BUILD_DIR = ".build"
LOCK = f"{BUILD_DIR}/lock"
RECORD = f"{BUILD_DIR}/build.json"  # what this directory was built from: pipeline, version, inputs
REPORT = "report.json"  # written only when every input failed
SPOOL = f"{BUILD_DIR}/spool"  # per-episode spool files in flight (see shards/spool.py)
_OUR_SHARD = re.compile(r"shard-\d{6}\.tar(\.tmp)?")
_OUR_MARKERS = ("journal.jsonl", "lock", "build.json")


def our_shard_files(out: Path) -> list[Path]:
    """The files in ``shards/`` whose names a build of ours writes (complete or in progress)."""
    d = out / SHARD_DIR
    return sorted(p for p in d.iterdir() if p.is_file() and _OUR_SHARD.fullmatch(p.name)) if d.is_dir() else []


def is_our_build(out: Path) -> bool:
    if (out / BUILD_DIR).is_dir() and any((out / BUILD_DIR / m).exists() for m in _OUR_MARKERS):
        return True
    try:
        data = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and isinstance(data.get("tool"), dict) and data["tool"].get("name") == "uniskill-data"


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an ``--out`` we must not write into, before anything is listed or written."""
    if out.exists() and not out.is_dir():
        raise BuildError(f"--out {out} is an existing file, not a directory; choose a directory")
    if not out.exists() or is_our_build(out):
        return
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return
    if not overwrite:
        shown = ", ".join(entries[:3]) + (f" and {len(entries) - 3} more" if len(entries) > 3 else "")
        raise BuildError(
            f"--out {out} is not empty ({shown}) and holds no uniskill-data build; refusing to write into "
            "it. Choose a new or empty directory, or pass --overwrite to build beside those files "
            "(none of them is deleted)"
        )
    # .build/ too: our lock, journal and spool go there, and an overwrite clears it.
    ours = [out / MANIFEST, out / REPORT, out / BUILD_DIR, *our_shard_files(out)]
    taken = [p for p in ours if p.exists()]
    if taken:
        raise BuildError(
            f"--out {out} holds no uniskill-data build, and {taken[0]} is in the way of a file this "
            "build writes; --overwrite deletes only what uniskill-data wrote, so move it or choose another --out"
        )


class OutDirLock:
    """Exclusive lock on ``DIR/.build/lock`` for the duration of a build (a context manager)."""

    def __init__(self, out: Path):
        self.path = out / LOCK
        self._fd: int | None = None

    def __enter__(self) -> OutDirLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise BuildError(
                f"another build is writing into {self.path.parent.parent} (pid {holder} holds {self.path}); "
                "wait for it to finish or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the lock; the file stays (deleting it would race)
            self._fd = None


def discard_our_build(out: Path) -> None:
    """``--overwrite``: delete what a build of ours wrote, and nothing else. The lock stays."""
    (out / MANIFEST).unlink(missing_ok=True)
    (out / REPORT).unlink(missing_ok=True)
    for p in our_shard_files(out):
        p.unlink()
    build_dir = out / BUILD_DIR
    if build_dir.is_dir():
        for p in build_dir.iterdir():
            if p.name != "lock":
                shutil.rmtree(p) if p.is_dir() else p.unlink()


# --- what a rebuild changes ----------------------------------------------------------------------


def inputs_digest(keys: list[str]) -> str:
    h = hashlib.sha256()
    for k in keys:
        h.update(k.encode() + b"\0")
    return h.hexdigest()


def build_record(pipeline: dict, version: str, input_keys: list[str]) -> dict[str, Any]:
    return {"pipeline": pipeline, "version": version,
            "inputs": {"count": len(input_keys), "sha256": inputs_digest(input_keys)}}


def write_record(out: Path, record: dict) -> None:
    path = out / RECORD
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(record, sort_keys=True, indent=1) + "\n")
    os.replace(tmp, path)


def read_record(out: Path) -> dict | None:
    """The record of the build in ``out``: ``.build/build.json``, else what its manifest says."""
    try:
        return json.loads((out / RECORD).read_text())
    except (OSError, ValueError):
        pass
    try:
        data = json.loads((out / MANIFEST).read_text())
        return {"pipeline": data["pipeline"], "version": data["tool"]["version"], "inputs": None}
    except (OSError, ValueError, KeyError, TypeError):
        return None


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(d, list) and d and all(isinstance(x, dict) for x in d):  # sources: by index
        out = {}
        for i, v in enumerate(d):
            out.update(_flatten(v, f"{prefix}{i}."))
        return out
    return {prefix[:-1]: d}


def describe_difference(old: dict | None, new: dict) -> str:
    """What differs between two build records, for the refusal message."""
    if old is None:
        return "its build record is missing, so what differs is unknown"
    parts = []
    a, b = _flatten(old.get("pipeline") or {}), _flatten(new["pipeline"])
    keys = sorted(k for k in a.keys() | b.keys() if a.get(k, "<unset>") != b.get(k, "<unset>"))
    if keys:
        shown = "; ".join(f"{k}: {a.get(k, '<unset>')!r} -> {b.get(k, '<unset>')!r}" for k in keys[:5])
        parts.append(f"pipeline keys differ ({shown}{f'; and {len(keys) - 5} more' if len(keys) > 5 else ''})")
    oi, ni = old.get("inputs"), new["inputs"]
    if oi is None:
        parts.append("its input list is not recorded")
    elif oi != ni:
        parts.append(
            f"inputs differ ({oi['count']} -> {ni['count']} episodes listed)" if oi["count"] != ni["count"]
            else f"inputs differ (the same {ni['count']} episodes in number, but not the same files)"
        )
    if old.get("version") != new["version"]:
        parts.append(f"tool version differs ({old.get('version')} -> {new['version']})")
    return "; ".join(parts) or "nothing recorded differs"
