"""Spool files: an episode's encoded members on disk while it is in flight, so no process ever
holds a whole episode in memory.

A build worker appends each frame's JPEG/PNG to a spool file as it is encoded and hands back a
``SpooledBlobs`` (the file's path plus one (offset, length) per blob: a few bytes a frame, cheap
to pickle). The depth stage spools its maps the same way, in whatever order batches finish. The
shard writer then reads the blobs back one at a time, in member order, and deletes the files once
the episode is in the shard. A 20-minute clip thus costs its metadata in memory, not its frames.

Spool files live in ``DIR/.build/spool/<run>/``; a killed build's leftovers are removed when the
next build of that directory starts.
"""

from __future__ import annotations

import os
from array import array
from collections.abc import Iterator, Sequence
from pathlib import Path


class SpooledBlobs(Sequence):
    """A read-only sequence of blobs stored in one spool file (picklable; opens the file lazily)."""

    def __init__(self, path: str | Path, offsets: array, lengths: array):
        self.path = str(path)
        self.offsets, self.lengths = offsets, lengths

    def __len__(self) -> int:
        return len(self.lengths)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        with open(self.path, "rb") as f:
            return os.pread(f.fileno(), self.lengths[i], self.offsets[i])

    def __iter__(self) -> Iterator[bytes]:
        with open(self.path, "rb", buffering=0) as f:
            fd = f.fileno()
            for off, n in zip(self.offsets, self.lengths):
                yield os.pread(fd, n, off)

    @property
    def total_bytes(self) -> int:
        return sum(self.lengths)

    def delete(self) -> None:
        Path(self.path).unlink(missing_ok=True)


class SpoolWriter:
    """Append blobs to a new spool file; ``put(i, blob)`` fills slot ``i`` in any order,
    ``append(blob)`` the next one. ``finish()`` closes it and returns the ``SpooledBlobs``."""

    def __init__(self, path: str | Path, size: int = 0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._pos = 0
        self.offsets = array("q", [-1] * size)
        self.lengths = array("q", [0] * size)

    def __len__(self) -> int:
        return len(self.lengths)

    def append(self, blob: bytes) -> None:
        self.offsets.append(-1)
        self.lengths.append(0)
        self.put(len(self.lengths) - 1, blob)

    def put(self, i: int, blob: bytes) -> None:
        self._f.write(blob)
        self.offsets[i], self.lengths[i] = self._pos, len(blob)
        self._pos += len(blob)

    @property
    def bytes_written(self) -> int:
        return self._pos

    def finish(self) -> SpooledBlobs:
        self._f.close()
        missing = [i for i, off in enumerate(self.offsets) if off < 0]
        if missing:
            raise RuntimeError(f"spool {self.path}: slots {missing[:5]} were never filled")
        return SpooledBlobs(self.path, self.offsets, self.lengths)

    def discard(self) -> None:
        self._f.close()
        self.path.unlink(missing_ok=True)


def release(sample) -> None:
    """Delete the spool files behind a sample once it is written (in-memory blobs: nothing)."""
    for blobs in (sample.frames, *sample.per_frame.values()):
        if isinstance(blobs, SpooledBlobs):
            blobs.delete()
