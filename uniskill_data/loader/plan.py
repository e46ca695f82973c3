"""Which pairs of an epoch each consumer (rank x DataLoader worker) yields.

The epoch's pairs are numbered in one global sequence: shards in epoch order (shuffled), pairs
in shard order. The counts come from the manifest, so no shard is read to plan, and per-rank
counts are exact before anything is read. The sequence is split twice, over ranks and then over
each rank's workers, each time in one of two ways:

- **stripes** (few shards): part i takes every n-th pair of every shard. Every consumer reads
  every shard, so every batch (made by one worker) mixes all sources in proportion.
- **ranges** (many shards): part i takes one contiguous run of the sequence, which is a random
  sample of at least ``reach`` shards (the order is shuffled each epoch), so the sources still
  mix, and a consumer reads only its own shards instead of all of them.

Ranges are used at a level when every part of it still spans at least ``reach`` shards.

Equal samples per rank (DDP hangs when one rank runs out first):

- ``drop`` (default): the sequence is cut to ``world * (total // world)``; at most
  ``world - 1`` pairs an epoch are left out, different ones each epoch.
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
    shards: int = 1  # shards in the epoch
    reach: int = 64  # ranges only when every part spans at least this many shards

    @property
    def limit(self) -> int:
        """Length of the (cut or wrapped) global sequence."""
        if self.balance == "drop":
            return self.world * (self.total // self.world)
        if self.balance == "pad":
            return self.world * -(-self.total // self.world)
        return self.total

    @property
    def rank_ranges(self) -> bool:
        return self.shards >= self.reach * self.world

    @property
    def worker_ranges(self) -> bool:
        return self.rank_ranges and self.shards >= self.reach * self.world * self.workers

    def _rank_bounds(self, rank: int) -> tuple[int, int]:
        return rank * self.limit // self.world, (rank + 1) * self.limit // self.world

    def rank_count(self, rank: int | None = None) -> int:
        r = self.rank if rank is None else rank
        if self.rank_ranges:
            lo, hi = self._rank_bounds(r)
            return hi - lo
        return max(0, -(-(self.limit - r) // self.world))

    def _mine(self, v: np.ndarray) -> np.ndarray:
        """Which virtual ordinals v (0 <= v < limit) are this consumer's."""
        inside = v < self.limit
        if self.rank_ranges:
            lo, hi = self._rank_bounds(self.rank)
            ok, q = inside & (v >= lo) & (v < hi), v - lo
        else:
            ok, q = inside & (v % self.world == self.rank), v // self.world
        if self.worker_ranges:
            n = self.rank_count()
            return ok & (q * self.workers // max(n, 1) == self.worker)
        return ok & (q % self.workers == self.worker)

    def own(self, start: int, count: int) -> np.ndarray:
        """Sorted local ordinals (0..count-1, a repeat allowed) of a shard whose pairs are global
        ordinals start..start+count-1 that this consumer yields."""
        g = start + np.arange(count, dtype=np.int64)
        local = np.flatnonzero(self._mine(g))
        if self.balance == "pad" and self.limit > self.total:
            local = np.sort(np.r_[local, np.flatnonzero(self._mine(g + self.total))])
        return local
