"""``scene_cut: {split_episodes: true}``: an episode with cuts becomes one episode per shot.

Planned in the worker, right after the filters: each shot gets its own id (``<id>#seg<N>``, N
counting shots from 0 in frame order, so the id depends only on the episode and its cuts), its
own pairs drawn under the same law and mask as any episode (seeded by the segment's id), and its
own first anchor (the episode's ``skip_front`` still counts from the episode's first frame). A
shot with no pair left is listed as skipped, never dropped silently. The build's main process
then cuts the sample into its segments (``curation.segments``) before depth and the writer."""

from __future__ import annotations

import numpy as np

from uniskill_data.config import PairsConfig
from uniskill_data.errors import SourceError
from uniskill_data.stages.filters.mask import PairMask
from uniskill_data.stages.pairs import PairSampler


def segment_id(episode_id: str, index: int) -> str:
    return f"{episode_id}#seg{index}"


def plan_segments(meta: dict, cuts: np.ndarray, mask: PairMask, pairs: PairsConfig) -> list[dict]:
    """One entry per shot: {index, id, start, end (exclusive), first_anchor, pairs (local
    indices)} or, for a shot with no pair, {index, id, start, end, dropped: reason}."""
    n = len(mask.bad)
    ts = np.asarray(meta["timestamps"], dtype=np.float64)
    first = int(meta.get("first_anchor", 0))
    bounds = [0, *[int(c) for c in cuts], n]
    sampler = PairSampler(pairs.model_copy(update={"skip_front": 0.0}))
    out = []
    for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        sid = segment_id(meta["episode_id"], i)
        local_first = max(0, first - a)
        local = PairMask(
            bad=mask.bad[a:b],
            segment=np.zeros(b - a, dtype=np.int64),
            thumbs=None if mask.thumbs is None else mask.thumbs[a:b],
            min_motion=mask.min_motion,
        )
        entry = {"index": i, "id": sid, "start": a, "end": b, "first_anchor": local_first}

        def ok(t, j, local=local, local_first=local_first):
            return local(t, j) & (np.asarray(t) >= local_first)

        try:
            if local_first >= b - a:
                raise SourceError("lies entirely before the first anchor (pairs.skip_front)")
            drawn = sampler.sample(ts[a:b], source=meta["source"], episode_id=sid, ok=ok)
            entry["pairs"] = drawn.tolist()
        except SourceError as exc:
            entry["dropped"] = (
                f"filtered (scene_cut): shot {i} (frames {a}-{b - 1} of {n}), split off at a cut, has no pair: {exc.reason}"
            )
        out.append(entry)
    if not any("pairs" in e for e in out):
        raise SourceError(f"filtered (scene_cut): none of its {len(out)} shots (split at cuts {bounds[1:-1]}) has a pair")
    return out
