"""The epoch plan: every pair goes to exactly the consumers it should, ranks get equal counts,
and with many shards a consumer reads only a contiguous part of them."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from uniskill_data.loader.plan import Split


def plan(sizes, world, workers, balance, reach):
    """For every consumer: the global ordinals it yields and the shards it reads."""
    starts = np.r_[0, np.cumsum(sizes)]
    out = {}
    for r in range(world):
        for w in range(workers):
            sp = Split(r, world, w, workers, int(sum(sizes)), balance, len(sizes), reach)
            got, read = [], set()
            for i, (start, n) in enumerate(zip(starts, sizes)):
                own = sp.own(int(start), n)
                got += (start + own).tolist()
                read |= {i} if len(own) else set()
            out[r, w] = (got, read, sp)
    return out


@pytest.mark.parametrize("balance", ["drop", "pad", "none"])
@pytest.mark.parametrize("reach", [1, 2, 64])  # 1 and 2: ranges at both levels or one; 64: stripes
@pytest.mark.parametrize("world,workers", [(1, 1), (2, 2), (3, 2), (4, 3)])
def test_every_pair_exactly_where_it_belongs(world, workers, balance, reach):
    rng = np.random.default_rng(world * 10 + workers)
    sizes = rng.integers(0, 40, size=24).tolist()  # uneven shards, some empty
    total = sum(sizes)
    p = plan(sizes, world, workers, balance, reach)
    seen = Counter(g for got, _, _ in p.values() for g in got)
    per_rank = [sum(len(p[r, w][0]) for w in range(workers)) for r in range(world)]
    for r in range(world):
        assert per_rank[r] == p[r, 0][2].rank_count()
    if balance == "none":
        assert seen == Counter(range(total)) and max(per_rank) - min(per_rank) <= 1
    elif balance == "drop":
        assert seen == Counter(range(world * (total // world))) and len(set(per_rank)) == 1
    else:
        extra = world * -(-total // world) - total
        assert seen == Counter(list(range(total)) + list(range(extra))) and len(set(per_rank)) == 1


def test_many_shards_each_consumer_reads_only_its_part():
    sizes = [10] * 48
    stripes = plan(sizes, 2, 2, "drop", reach=64)
    assert all(len(read) == 48 for _, read, _ in stripes.values())  # few shards: stripes of all
    ranges = plan(sizes, 2, 2, "drop", reach=12)  # 48 >= 12 * 2 * 2: ranges at both levels
    assert all(len(read) <= 48 // 4 + 1 for _, read, _ in ranges.values())
    ranks_only = plan(sizes, 2, 3, "drop", reach=12)  # 48 < 12 * 2 * 3: ranges over ranks only
    assert all(len(read) <= 48 // 2 + 1 for _, read, _ in ranks_only.values())
