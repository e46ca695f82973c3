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

LATENT_SUFFIX = "latent.npy"  # stages/latents.py (not imported: it pulls in the VAE's libraries)
_DTYPES = {"fp16": "float16", "fp32": "float32"}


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
                _check_latents(res, entry.path, ep, manifest.latents)
                if decode:
                    for i, blob in enumerate(ep.frames):
                        try:
                            decode_frame(blob)
                        except ShardError:
                            res.problems.append(f"shard {entry.path}: sample {ep.key}: frame {i} does not decode")
                    for suffix, blobs in ep.per_frame.items():
                        if suffix == LATENT_SUFFIX:
                            continue  # parsed by _check_latents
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


def _check_latents(res: ValidationResult, shard: str, ep, info) -> None:
    """Every stored latent parses as .npy with the manifest's shape and dtype; latents in the
    shard without ``latents`` in the manifest (or the reverse) are a problem too."""
    import io

    import numpy as np

    blobs = ep.per_frame.get(LATENT_SUFFIX)
    where = f"shard {shard}: sample {ep.key}"
    if info is None:
        if blobs is not None:
            res.problems.append(f"{where}: has {LATENT_SUFFIX} members but the manifest has no `latents`")
        return
    if blobs is None:
        res.problems.append(f"{where}: no {LATENT_SUFFIX} members, but the manifest says the dataset has latents")
        return
    want_shape, want_dtype = tuple(info.shape), np.dtype(_DTYPES.get(info.dtype, info.dtype))
    for i, blob in enumerate(blobs):
        try:
            arr = np.load(io.BytesIO(blob), allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            res.problems.append(f"{where}: {i:06d}.{LATENT_SUFFIX} is not a valid .npy ({exc})")
            continue
        if arr.shape != want_shape or arr.dtype != want_dtype:
            res.problems.append(f"{where}: {i:06d}.{LATENT_SUFFIX} is {arr.dtype} {list(arr.shape)}, "
                                f"the manifest says {want_dtype} {list(want_shape)}")
            break  # one line per sample: the other frames were written the same way
        elif not np.isfinite(arr).all():
            res.problems.append(f"{where}: {i:06d}.{LATENT_SUFFIX} holds non-finite values")


def _decode_extra(suffix: str, blob: bytes):
    import cv2
    import numpy as np

    if suffix.endswith(".png") or suffix.endswith(".jpg"):
        return cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    return blob
