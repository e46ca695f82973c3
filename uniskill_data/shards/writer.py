"""Deterministic WebDataset tar writer that rolls over by size.

Every tar header is fixed (mtime 0, uid/gid 0, mode 0644), members are written in a fixed
order, so the same samples give byte-identical shards. Each shard is written as ``*.tar.tmp``
and renamed when complete, so a reader never sees half a shard.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uniskill_data.shards.layout import SHARD_TEMPLATE, TMP_SUFFIX, frame_part, member_name
from uniskill_data.shards.sample import EpisodeSample


@dataclass
class ShardInfo:
    path: str
    episodes: int = 0
    pairs: int = 0
    frames: int = 0
    bytes: int = 0
    sha256: str = ""


def npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def sample_members(sample: EpisodeSample) -> Iterator[tuple[str, bytes]]:
    """The tar members of one episode, in their fixed order, one at a time: frames and per-frame
    extras may be spooled on disk (shards/spool.py) and are read only as they are written."""
    yield member_name(sample.key, "json"), json.dumps(sample.meta, sort_keys=True).encode()
    suffixes = sorted(sample.per_frame)
    extras = [iter(sample.per_frame[s]) for s in suffixes]
    for i, blob in enumerate(sample.frames):
        yield member_name(sample.key, frame_part(i, sample.frame_ext)), blob
        for suffix, it in zip(suffixes, extras):
            yield member_name(sample.key, f"{i:06d}.{suffix}"), next(it)
    for name in sorted(sample.arrays):
        yield member_name(sample.key, f"{name}.npy"), npy_bytes(sample.arrays[name])


class _HashingFile(io.RawIOBase):
    def __init__(self, f):
        self.f, self.sha, self.size = f, hashlib.sha256(), 0

    def writable(self) -> bool:
        return True

    def write(self, b) -> int:
        self.sha.update(b)
        self.size += len(b)
        return self.f.write(b)


class ShardWriter:
    """Write samples into ``out/shards/shard-NNNNNN.tar``, starting a new shard once the current
    one holds ``max_bytes``. An episode never spans two shards."""

    def __init__(self, out: Path, max_bytes: int, first_index: int = 0):
        self.out = Path(out)
        self.max_bytes = max_bytes
        self.index = first_index
        self._tar: tarfile.TarFile | None = None
        self._file = None
        self._hash: _HashingFile | None = None
        self._info: ShardInfo | None = None

    def write(self, sample: EpisodeSample) -> None:
        """Add a sample to the current shard (opened on demand). The caller closes the shard once
        ``shard_is_full``, so rollover points depend only on the samples."""
        if self._tar is None:
            self._open()
        for name, data in sample_members(sample):
            ti = tarfile.TarInfo(name)
            ti.size, ti.mtime, ti.mode, ti.uid, ti.gid, ti.uname, ti.gname = len(data), 0, 0o644, 0, 0, "", ""
            self._tar.addfile(ti, io.BytesIO(data))
        self._info.episodes += 1
        self._info.pairs += sample.num_pairs
        self._info.frames += sample.num_frames

    @property
    def shard_is_full(self) -> bool:
        return self._info is not None and self._hash.size >= self.max_bytes

    def _open(self) -> None:
        rel = SHARD_TEMPLATE.format(self.index)
        path = self.out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(str(path) + TMP_SUFFIX, "wb")
        self._hash = _HashingFile(self._file)
        self._tar = tarfile.open(fileobj=self._hash, mode="w|", format=tarfile.GNU_FORMAT)
        self._info = ShardInfo(path=rel)

    def close_shard(self) -> ShardInfo | None:
        if self._tar is None:
            return None
        self._tar.close()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        info = self._info
        info.bytes, info.sha256 = self._hash.size, self._hash.sha.hexdigest()
        final = self.out / info.path
        os.replace(str(final) + TMP_SUFFIX, final)
        self._tar = self._file = self._hash = self._info = None
        self.index += 1
        return info

    def abort(self) -> None:
        """Drop the shard being written (its .tmp file); completed shards are untouched."""
        if self._file is not None:
            path = self._file.name
            self._file.close()
            Path(path).unlink(missing_ok=True)
        self._tar = self._file = self._hash = self._info = None
