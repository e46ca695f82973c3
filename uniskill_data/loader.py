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
        # None: each episode's own k, as its source was built (per-source overrides, k_frames).
        self.k_range: tuple[float, float] | None = None
        if k_seconds is not None:
            k = (k_seconds, k_seconds) if isinstance(k_seconds, int | float) else k_seconds
            self.k_range = (float(k[0]), float(k[1]))
            if not (0 < self.k_range[0] <= self.k_range[1]):
                raise UniskillError(f"k_seconds must satisfy 0 < min <= max, got {self.k_range}")
        self.shuffle = shuffle
        self.shuffle_buffer = max(1, shuffle_buffer) if shuffle else 1
        # Resolved here, in the process that builds the loader: DataLoader workers started with
        # spawn/forkserver have no initialised process group of their own.
        dist_rank, dist_world = _dist_rank_world()
        self.rank = dist_rank if rank is None else rank
        self.world_size = (dist_world if rank is None else 1) if world_size is None else world_size
        if not (0 <= self.rank < self.world_size):
            raise UniskillError(f"rank {self.rank} is outside world_size {self.world_size}; pass both rank and world_size")
        self.with_depth = with_depth
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Call before each epoch (as with DistributedSampler) for a fresh shard order and draws.
        With ``persistent_workers=True`` the workers keep the epoch they started with, so use
        non-persistent workers (the default) when you rely on this."""
        self.epoch = epoch

    def __len__(self) -> int:
        """Pairs per epoch over all ranks together (random mode yields the same count as fixed);
        one rank sees about ``len / world_size``."""
        return self.manifest.totals.pairs

    # -- splitting -------------------------------------------------------------------------
    def consumer(self) -> tuple[int, int]:
        info = get_worker_info()
        wid, nworkers = (info.id, info.num_workers) if info is not None else (0, 1)
        return self.rank * nworkers + wid, self.world_size * nworkers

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
        ts, meta = ep.timestamps, ep.meta
        rng = episode_rng(self.seed, self.epoch, "redraw", meta["source"], meta["episode_id"])
        first = meta.get("first_anchor", 0)
        k_frames = meta.get("k_frames") if self.k_range is None else None
        if k_frames:  # built with a fixed k in frames: only the anchor is redrawn
            anchors = np.arange(first, len(ts) - k_frames)
            if len(anchors):
                yield from ((int(t), int(t) + k_frames) for t in rng.choice(anchors, size=count))
            return
        k_range = self.k_range or tuple(meta.get("k_seconds") or self.manifest.k_range)
        lo, hi = partner_window(ts, k_range)
        anchors = np.flatnonzero(lo <= hi)
        anchors = anchors[anchors >= first]
        if len(anchors) == 0:
            return  # no pair of this episode fits the requested k range
        ts_anchor = rng.choice(anchors, size=count)
        ks = rng.uniform(k_range[0], k_range[1], size=count)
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
