"""What the report shows, from the manifest and a bounded, seeded sample of stored episodes.

Counts, hours, split sizes, k histograms, filter reasons and depth ranges come from the manifest
(exact, nothing decoded). Pair motion and the thumbnail strips need pixels: they come from the
first ``episodes_per_source`` episodes of each source in shard order (shards are read one at a
time and reading stops once every source has its sample), so a report of a large dataset costs a
few shards, not the dataset. Reject thumbnails are the files of ``rejects/`` (write_rejects)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uniskill_data.shards.manifest import Manifest, load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.filters import signals
from uniskill_data.stages.filters.rejects import REJECT_THUMB, reject_thumbnails
from uniskill_data.stages.filters.static import pair_motion

STRIP = 8  # random pairs shown per source


@dataclass
class SourceSample:
    episodes: int = 0  # episodes read
    motion: list[float] = field(default_factory=list)  # per stored pair of those episodes
    strip: list[dict] = field(default_factory=list)  # {jpg, caption}


@dataclass
class Facts:
    root: Path
    manifest: Manifest
    samples: dict[str, SourceSample]
    rejects: dict[str, dict[str, list[dict]]]  # source -> reason -> [{jpg, caption}]
    episodes_per_source: int


def _motion(ep, size: int) -> np.ndarray:
    pairs = np.asarray(ep.meta["pairs"], dtype=np.int64).reshape(-1, 2)
    thumbs = ep.arrays.get("thumbs")
    if thumbs is None:  # built without the static filter: the same 16x16 grey thumbnails, made here
        thumbs = signals.motion_thumbs(signals.grey(signals.thumbnails(list(ep.frames), size)))
    return pair_motion(thumbs, pairs[:, 0], pairs[:, 1]) if len(pairs) else np.zeros(0)


def gather(dataset: str | Path, *, episodes_per_source: int = 16, seed: int = 0) -> Facts:
    manifest, root = load_manifest(dataset)
    names = [s.name for s in manifest.sources]
    samples = {n: SourceSample() for n in names}
    size = int(manifest.pipeline["frames"]["size"])
    rng = np.random.default_rng(seed)
    candidates: dict[str, list[tuple]] = {n: [] for n in names}
    for shard in manifest.shards:
        if all(samples[n].episodes >= episodes_per_source for n in names):
            break
        for ep in iter_shard(root / shard.path, shard.path):
            s = samples.setdefault(ep.meta["source"], SourceSample())
            if s.episodes >= episodes_per_source:
                continue
            s.episodes += 1
            s.motion.extend(float(m) for m in _motion(ep, size))
            pairs = ep.meta["pairs"]
            for i in rng.choice(len(pairs), size=min(2, len(pairs)), replace=False) if pairs else []:
                t, j = pairs[int(i)]
                th = reject_thumbnails(ep.frames, {"pair": [[t, j]]}, size)[0]
                ts = ep.meta["timestamps"]
                caption = f"{ep.meta['episode_id']} t={t} k={ts[j] - ts[t]:.2f}s"
                candidates.setdefault(ep.meta["source"], []).append((th["jpg"], caption))
    for name, cands in candidates.items():
        pick = rng.permutation(len(cands))[:STRIP]
        samples[name].strip = [{"jpg": cands[i][0], "caption": cands[i][1]} for i in sorted(pick)]
    return Facts(root, manifest, samples, _rejects(manifest, root), episodes_per_source)


def _rejects(manifest: Manifest, root: Path) -> dict[str, dict[str, list[dict]]]:
    out: dict[str, dict[str, list[dict]]] = {}
    for source, by in (manifest.report.rejects or {}).items():
        for reason, entries in by.items():
            for e in entries:
                path = root / e.file
                if path.is_file():  # a folder moved without its rejects/ still reports
                    frames = "-".join(map(str, e.frames))
                    out.setdefault(source, {}).setdefault(reason, []).append(
                        {"jpg": path.read_bytes(), "caption": f"{e.episode} [{frames}]"}
                    )
    return out


__all__ = ["Facts", "REJECT_THUMB", "gather"]
