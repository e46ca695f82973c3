"""``PairDataset``: a torch IterableDataset of frame pairs read from built shards.

Work is split by shard: the shard list (shuffled per epoch when ``shuffle``) is dealt round-robin
to the ``world_size x num_workers`` consumers, so across DataLoader workers and distributed
ranks every shard is read by exactly one consumer: no duplicates, nothing lost. (With fewer
shards than consumers some consumers get none: build with a smaller ``shards.max_bytes``.)

``mode="fixed"`` replays the built pair list: every pair exactly once per epoch.
``mode="random"`` redraws k every time, as the paper does: for each built pair of an episode it
draws an anchor among the episodes' valid anchors and k uniformly in seconds from the range
(the manifest's, or ``k_seconds``), converted to frames with that episode's timestamps.

``t`` and ``k_frames`` count frames of the source stream as recorded, so ``t + k_frames`` is the
source index of ``frame_tk``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from uniskill_data.errors import ShardError, UniskillError
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import StoredEpisode, iter_shard
from uniskill_data.stages.pairs import draw_partner, episode_rng, partner_window
from uniskill_data.stages.transforms import decode_frame


def _dist_rank_world() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


class PairDataset(IterableDataset):
    def __init__(
        self,
        manifest_path: str | Path,
        mode: Literal["fixed", "random"] = "fixed",
        seed: int = 0,
        k_seconds: tuple[float, float] | float | None = None,
        *,
        shuffle: bool = True,
        shuffle_buffer: int = 1000,
        rank: int | None = None,
        world_size: int | None = None,
        with_depth: bool = True,
    ):
        if mode not in ("fixed", "random"):
            raise UniskillError(f"PairDataset mode must be 'fixed' or 'random', got {mode!r}")
        self.manifest, self.root = load_manifest(manifest_path)
        self.mode = mode
        self.seed = seed
        if k_seconds is None:
            self.k_range = self.manifest.k_range
        elif isinstance(k_seconds, int | float):
            self.k_range = (float(k_seconds), float(k_seconds))
        else:
            self.k_range = (float(k_seconds[0]), float(k_seconds[1]))
        if not (0 < self.k_range[0] <= self.k_range[1]):
            raise UniskillError(f"k_seconds must satisfy 0 < min <= max, got {self.k_range}")
        self.shuffle = shuffle
        self.shuffle_buffer = max(1, shuffle_buffer) if shuffle else 1
        self._rank, self._world = rank, world_size
        self.with_depth = with_depth
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Call before each epoch (as with DistributedSampler) for a fresh shard order and draws."""
        self.epoch = epoch

    def __len__(self) -> int:
        """Pairs per epoch over all consumers (random mode yields the same count as fixed)."""
        return self.manifest.totals.pairs

    # -- splitting -------------------------------------------------------------------------
    def consumer(self) -> tuple[int, int]:
        rank, world = _dist_rank_world()
        rank = self._rank if self._rank is not None else rank
        world = self._world if self._world is not None else world
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info is not None else (0, 1)
        return rank * nworkers + wid, world * nworkers

    def shards_for(self, consumer: int, consumers: int) -> list[str]:
        paths = [s.path for s in self.manifest.shards]
        if self.shuffle:
            order = episode_rng(self.seed, self.epoch, "shards").permutation(len(paths))
            paths = [paths[i] for i in order]
        return paths[consumer::consumers]

    # -- iteration ---------------------------------------------------------------------------
    def __iter__(self) -> Iterator[dict]:
        cid, n = self.consumer()
        rng = episode_rng(self.seed, self.epoch, "buffer", cid)
        buffer: list[tuple] = []
        for item in self._pairs(self.shards_for(cid, n)):
            if len(buffer) < self.shuffle_buffer:
                buffer.append(item)
                continue
            i = int(rng.integers(len(buffer)))
            buffer[i], item = item, buffer[i]
            yield self._materialise(*item)
        rng.shuffle(buffer) if self.shuffle else None
        for item in buffer:
            yield self._materialise(*item)

    def _pairs(self, shards: list[str]) -> Iterator[tuple[StoredEpisode, int, int]]:
        for rel in shards:
            for ep in iter_shard(self.root / rel, rel):
                pairs = ep.meta["pairs"]
                if self.mode == "fixed":
                    for t, j in pairs:
                        yield ep, t, j
                else:
                    yield from ((ep, t, j) for t, j in self._redraw(ep, len(pairs)))

    def _redraw(self, ep: StoredEpisode, count: int) -> Iterator[tuple[int, int]]:
        ts = ep.timestamps
        lo, hi = partner_window(ts, self.k_range)
        anchors = np.flatnonzero(lo <= hi)
        anchors = anchors[anchors >= ep.meta.get("first_anchor", 0)]
        if len(anchors) == 0:
            return  # no pair of this episode fits the requested k range
        rng = episode_rng(self.seed, self.epoch, "redraw", ep.meta["source"], ep.meta["episode_id"])
        ts_anchor = rng.choice(anchors, size=count)
        ks = rng.uniform(self.k_range[0], self.k_range[1], size=count)
        for t, k in zip(ts_anchor, ks):
            yield int(t), draw_partner(ts, int(t), int(lo[t]), int(hi[t]), float(k))

    def _materialise(self, ep: StoredEpisode, t: int, j: int) -> dict:
        meta = ep.meta
        try:
            f_t, f_tk = decode_frame(ep.frames[t]), decode_frame(ep.frames[j])
        except ShardError as exc:
            raise ShardError(f"shard {ep.shard}: sample {ep.key}: frame {t} or {j}: {exc}") from None
        src = meta["source_indices"]
        ts = meta["timestamps"]
        out = {
            "frame_t": torch.from_numpy(f_t),
            "frame_tk": torch.from_numpy(f_tk),
            "t": src[t],
            "k_frames": src[j] - src[t],
            "k_seconds": ts[j] - ts[t],
            "episode_id": meta["episode_id"],
            "camera": meta["camera"],
            "source": meta["source"],
            "embodiment": meta["embodiment"],
        }
        if self.with_depth and "depth.png" in ep.per_frame:
            from uniskill_data.stages.depth import decode_depth

            out["depth_t"] = torch.from_numpy(decode_depth(ep.per_frame["depth.png"][t]))
            out["depth_tk"] = torch.from_numpy(decode_depth(ep.per_frame["depth.png"][j]))
        return out
