"""Read episodes back from WebDataset shards, one sequential pass per shard."""

from __future__ import annotations

import io
import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uniskill_data.errors import ShardError
from uniskill_data.shards.layout import split_member


@dataclass
class StoredEpisode:
    """An episode as read from a shard: metadata plus the encoded members."""

    key: str
    meta: dict
    frames: list[bytes] = field(default_factory=list)
    per_frame: dict[str, list[bytes]] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    shard: str = ""

    @property
    def timestamps(self) -> np.ndarray:
        return np.asarray(self.meta["timestamps"], dtype=np.float64)


def _finish(key: str, parts: dict[str, bytes], shard: str) -> StoredEpisode:
    if "json" not in parts:
        raise ShardError(f"shard {shard}: sample {key} has no {key}.json")
    try:
        meta = json.loads(parts.pop("json"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ShardError(f"shard {shard}: sample {key}: {key}.json is not valid JSON: {exc}") from None
    ep = StoredEpisode(key=key, meta=meta, shard=shard)
    try:
        n, ext = int(meta["num_frames"]), meta["frame_format"]
    except (KeyError, TypeError, ValueError) as exc:
        raise ShardError(f"shard {shard}: sample {key}: {key}.json lacks a valid {exc}") from None
    try:
        ep.frames = [parts.pop(f"{i:06d}.{ext}") for i in range(n)]
    except KeyError as exc:
        raise ShardError(f"shard {shard}: sample {key}: missing frame member {key}.{exc.args[0]}") from None
    for part in list(parts):
        # Episode arrays ("actions.npy"); a per-frame one ("000012.latent.npy") is an extra.
        if part.endswith(".npy") and not part.partition(".")[0].isdigit():
            try:
                ep.arrays[part[:-4]] = np.load(io.BytesIO(parts.pop(part)), allow_pickle=False)
            except (ValueError, OSError) as exc:
                raise ShardError(f"shard {shard}: sample {key}: {key}.{part} is not a valid .npy: {exc}") from None
    # Whatever is left is per-frame extras: "000012.depth.png" -> suffix "depth.png".
    extras: dict[str, dict[int, bytes]] = {}
    for part, blob in parts.items():
        idx, _, suffix = part.partition(".")
        if not idx.isdigit() or not suffix:
            raise ShardError(f"shard {shard}: sample {key}: unexpected member {key}.{part}")
        extras.setdefault(suffix, {})[int(idx)] = blob
    for suffix, by_index in extras.items():
        if len(by_index) != n:
            raise ShardError(f"shard {shard}: sample {key}: {len(by_index)} {suffix} members for {n} frames")
        ep.per_frame[suffix] = [by_index[i] for i in range(n)]
    return ep


_ZERO_BLOCK = bytes(512)
_REGULAR = (b"0", b"\0")  # what ShardWriter writes, plus "L" (GNU long name) for long names
_GNU_LONGNAME = b"L"
_USTAR_MAGIC = b"ustar\x0000"  # POSIX ustar: 345:500 is a name prefix. GNU ("ustar  \0") keeps
# atime/ctime/sparse data there, so reading it as a prefix would invent a directory.


# Byte sum of a 512-byte block with a handful of big-int operations instead of 512 additions
# (3x faster than sum(); the checksum is the reader's main per-member cost): widen the bytes to
# 16-bit lanes, then 32-bit lanes, then fold halves onto each other until one lane is left.
_M8 = int.from_bytes(b"\xff\x00" * 256, "little")
_M16 = int.from_bytes(b"\xff\xff\x00\x00" * 128, "little")
_FOLDS = [(bits, (1 << bits) - 1) for bits in (2048, 1024, 512, 256, 128, 64, 32)]


def _block_sum(block: bytes) -> int:
    x = int.from_bytes(block, "little")
    x = (x & _M8) + ((x >> 8) & _M8)
    x = (x & _M16) + ((x >> 16) & _M16)
    for bits, mask in _FOLDS:
        x = (x & mask) + (x >> bits)
    return x


def _number(field: bytes, what: str, shard: str, at: int) -> int:
    """A tar numeric field: NUL/space-terminated octal, or GNU base-256 (high bit set)."""
    if field[0] & 0x80:
        if field[0] == 0xFF:
            raise ShardError(f"shard {shard}: tar header at byte {at}: negative {what} (base-256)")
        return int.from_bytes(bytes([field[0] & 0x7F]) + field[1:], "big")
    digits = field.split(b"\0", 1)[0].strip()
    try:
        return int(digits, 8) if digits else 0
    except ValueError:
        raise ShardError(f"shard {shard}: tar header at byte {at}: {what} field {field!r} is not octal") from None


def _check_name(member: str, shard: str, at: int) -> str:
    # A member name becomes a path for anyone who extracts the shard: no absolute names, no
    # climbing out, no empty components (WebDataset keys would collide).
    parts = member.split("/")
    if member.startswith("/") or ".." in parts or "" in parts or "\\" in member:
        raise ShardError(f"shard {shard}: tar member at byte {at}: unsafe member name {member!r}")
    return member


def _tar_members(f, name: str) -> Iterator[tuple[str, bytes]]:
    """(member name, bytes) of the regular files of a tar, parsed directly from the 512-byte
    headers: several times less overhead than ``tarfile`` for shards of many small members
    (``bench/shard_parse.py``). Every header's checksum is verified; only the member types
    ShardWriter writes are accepted (regular files, GNU long names), anything else (pax headers,
    links, devices, directories) is a ShardError, as is a member larger than what is left of the
    file or a missing end-of-archive block. Whole-file integrity stays the manifest checksum's job
    (``validate``)."""
    remaining = os.fstat(f.fileno()).st_size
    at = 0  # offset of the current header, for messages
    long_name = None
    while True:
        hdr = f.read(512)
        if not hdr:
            raise ShardError(f"shard {name}: ends at byte {at} without the end-of-archive block (truncated?)")
        if len(hdr) < 512:
            raise ShardError(f"shard {name}: truncated tar header at byte {at}")
        if hdr == _ZERO_BLOCK:
            if long_name is not None:
                raise ShardError(f"shard {name}: GNU long name at the end of the archive names no member")
            return
        stored = _number(hdr[148:156], "checksum", name, at)
        # The checksum counts its own field as 8 spaces (256); old tars summed signed bytes.
        unsigned = _block_sum(hdr) - sum(hdr[148:156]) + 256
        if stored != unsigned and stored != unsigned - 256 * sum(b > 127 for b in hdr[:148] + hdr[156:]):
            raise ShardError(f"shard {name}: tar header at byte {at}: checksum {stored} does not match "
                             f"the header's {unsigned} (corrupt header)")
        size = _number(hdr[124:136], "size", name, at)
        remaining -= 512
        if size > remaining:
            raise ShardError(f"shard {name}: tar member at byte {at} claims {size} bytes, "
                             f"only {max(remaining, 0)} left in the file (truncated or corrupt)")
        data = f.read(size)
        if len(data) < size:
            raise ShardError(f"shard {name}: truncated tar member ({len(data)} of {size} bytes)")
        pad = -size % 512
        f.read(pad)
        remaining -= size + pad
        kind = hdr[156:157]
        here, at = at, at + 512 + size + pad
        if kind == _GNU_LONGNAME:  # GNU long name: the next header's real name
            long_name = data.split(b"\0", 1)[0].decode()
            continue
        if kind not in _REGULAR:
            raise ShardError(f"shard {name}: tar member at byte {here} has type {kind.decode('latin1')!r}; "
                             "shards hold only regular files (and GNU long names)")
        if long_name is not None:
            member = long_name
        else:
            member = hdr[0:100].split(b"\0", 1)[0].decode()
            if hdr[257:265] == _USTAR_MAGIC and hdr[345]:
                member = hdr[345:500].split(b"\0", 1)[0].decode() + "/" + member
        long_name = None
        yield _check_name(member, name, here), data


def iter_shard(path: str | Path, name: str | None = None) -> Iterator[StoredEpisode]:
    """Every episode of one shard, in order. Members of a sample are contiguous (the writer
    guarantees it), so one streaming pass with O(episode) memory suffices."""
    name = name or str(path)
    key, parts = None, {}
    try:
        with open(path, "rb", buffering=1 << 20) as f:
            for member, data in _tar_members(f, name):
                k, part = split_member(member)
                if k != key:
                    if key is not None:
                        yield _finish(key, parts, name)
                    key, parts = k, {}
                parts[part] = data
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ShardError(f"shard {name}: unreadable tar after sample {key}: {exc}") from None
    if key is not None:
        yield _finish(key, parts, name)
