"""Which pairs of an epoch each consumer (rank x DataLoader worker) yields.

The epoch's pairs are numbered in one global sequence: shards in epoch order, pairs in shard
order (the counts come from the manifest, so no shard is read to plan). Pair g belongs to rank
``g % world`` and, within the rank, to worker ``(g // world) % workers``: every consumer takes a
stripe of *every* shard, so a batch (made by one worker) mixes all sources in proportion, and
per-rank counts are known exactly before anything is read.

Equal samples per rank (DDP hangs when one rank runs out first):

- ``drop`` (default): the global sequence is cut to ``world * (total // world)``; at most
  ``world - 1`` pairs an epoch are left out, different ones each epoch (the shard order changes).
- ``pad``: it is extended to ``world * ceil(total / world)`` by wrapping to its start; at most
  ``world - 1`` pairs an epoch are repeated, on another rank.
- ``none``: every pair exactly once; ranks may differ by one pair (evaluation on one rank).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Balance = Literal["drop", "pad", "none"]


@dataclass(frozen=True)
class Split:
    rank: int
    world: int
    worker: int
    workers: int
    total: int  # real pairs in the epoch
    balance: Balance = "drop"

    @property
    def limit(self) -> int:
        """Length of the (cut or wrapped) global sequence."""
        if self.balance == "drop":
            return self.world * (self.total // self.world)
        if self.balance == "pad":
            return self.world * -(-self.total // self.world)
        return self.total

    def _mine(self, g: np.ndarray) -> np.ndarray:
        return (g < self.limit) & (g % self.world == self.rank) & ((g // self.world) % self.workers == self.worker)

    def own(self, start: int, count: int) -> np.ndarray:
        """Sorted local ordinals (0..count-1, a repeat allowed) of a shard whose pairs are global
        ordinals start..start+count-1 that this consumer yields."""
        g = start + np.arange(count, dtype=np.int64)
        local = np.flatnonzero(self._mine(g))
        if self.balance == "pad" and self.limit > self.total:
            local = np.sort(np.r_[local, np.flatnonzero(self._mine(g + self.total))])
        return local

    def rank_count(self, rank: int | None = None) -> int:
        r = self.rank if rank is None else rank
        return max(0, -(-(self.limit - r) // self.world))

    def count(self) -> int:
        """Pairs this consumer yields in the epoch."""
        n = self.rank_count()
        return max(0, -(-(n - self.worker) // self.workers))
