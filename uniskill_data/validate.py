"""Check a built dataset end to end: every shard's size and checksum, every sample's members,
every frame decodes, every pair points at stored frames. Reports every problem, not just the first."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path

from uniskill_data.errors import ShardError
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.transforms import decode_frame


@dataclass
class ValidationResult:
    shards: int = 0
    episodes: int = 0
    frames: int = 0
    pairs: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def validate_dataset(directory: str | Path, decode: bool = True) -> ValidationResult:
    manifest, root = load_manifest(directory)
    res = ValidationResult()
    for entry in manifest.shards:
        path = root / entry.path
        res.shards += 1
        if not path.exists():
            res.problems.append(f"shard {entry.path}: missing")
            continue
        size = path.stat().st_size
        if size != entry.bytes:
            res.problems.append(f"shard {entry.path}: {size} bytes, manifest says {entry.bytes}")
        digest = _sha256(path)
        if digest != entry.sha256:
            res.problems.append(f"shard {entry.path}: sha256 {digest[:12]}… does not match the manifest's {entry.sha256[:12]}…")
        episodes = pairs = frames = 0
        try:
            for ep in iter_shard(path, entry.path):
                episodes += 1
                n = len(ep.frames)
                frames += n
                try:
                    pairs += len(ep.meta["pairs"])
                    if len(ep.meta["timestamps"]) != n:
                        res.problems.append(f"shard {entry.path}: sample {ep.key}: {len(ep.meta['timestamps'])} timestamps for {n} frames")
                    for t, j in ep.meta["pairs"]:
                        if not (0 <= t < n and 0 <= j < n):
                            res.problems.append(f"shard {entry.path}: sample {ep.key}: pair ({t}, {j}) outside {n} frames")
                            break
                except (KeyError, TypeError, ValueError) as exc:
                    res.problems.append(f"shard {entry.path}: sample {ep.key}: {ep.key}.json has no valid {exc}")
                if decode:
                    for i, blob in enumerate(ep.frames):
                        try:
                            decode_frame(blob)
                        except ShardError:
                            res.problems.append(f"shard {entry.path}: sample {ep.key}: frame {i} does not decode")
                    for suffix, blobs in ep.per_frame.items():
                        for i, blob in enumerate(blobs):
                            if _decode_extra(suffix, blob) is None:
                                res.problems.append(f"shard {entry.path}: sample {ep.key}: {i:06d}.{suffix} does not decode")
        except ShardError as exc:
            res.problems.append(str(exc))
        res.episodes += episodes
        res.frames += frames
        res.pairs += pairs
        for what, got, want in (("episodes", episodes, entry.episodes), ("pairs", pairs, entry.pairs), ("frames", frames, entry.frames)):
            if got != want:
                res.problems.append(f"shard {entry.path}: {got} {what}, manifest says {want}")
    return res


def _decode_extra(suffix: str, blob: bytes):
    import cv2
    import numpy as np

    if suffix.endswith(".png") or suffix.endswith(".jpg"):
        return cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    return blob
