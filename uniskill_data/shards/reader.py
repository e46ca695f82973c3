"""Read episodes back from WebDataset shards, one sequential pass per shard."""

from __future__ import annotations

import io
import json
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
        if part.endswith(".npy"):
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


def _tar_members(f, name: str) -> Iterator[tuple[str, bytes]]:
    """(member name, bytes) of the regular files of a tar, parsed directly from the 512-byte
    headers: ~3x less overhead than ``tarfile`` for shards of many small members. Handles ustar
    prefixes and GNU long names; integrity is the manifest checksum's job (``validate``)."""
    long_name = None
    while True:
        hdr = f.read(512)
        if not hdr or hdr == _ZERO_BLOCK:
            return
        if len(hdr) < 512:
            raise ShardError(f"shard {name}: truncated tar header")
        raw_size = hdr[124:136]
        if raw_size[0] & 0x80:  # base-256 encoding for members >= 8 GiB
            size = int.from_bytes(raw_size[1:], "big")
        else:
            size = int(raw_size.split(b"\0", 1)[0].strip() or b"0", 8)
        data = f.read(size)
        if len(data) < size:
            raise ShardError(f"shard {name}: truncated tar member ({len(data)} of {size} bytes)")
        f.read(-size % 512)
        kind = hdr[156:157]
        if kind == b"L":  # GNU long name: the next header's real name
            long_name = data.rstrip(b"\0").decode()
            continue
        member = long_name or hdr[0:100].split(b"\0", 1)[0].decode()
        if hdr[257:262] == b"ustar" and hdr[345] and not long_name:
            member = hdr[345:500].split(b"\0", 1)[0].decode() + "/" + member
        long_name = None
        if kind in (b"0", b"\0", b"7"):
            yield member, data


_ZERO_BLOCK = bytes(512)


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
