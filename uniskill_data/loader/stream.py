"""Light pair references read from shards, and their interleaving across shards.

A reference keeps only what its pair needs: the encoded bytes of its two frames (and their
depth when asked), shared with the other pairs of the episode, plus the episode's small
metadata. The stored episode itself (every frame, every depth map) is dropped as soon as its
references are made, so a shuffle buffer of N pairs holds at most 2N encoded frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uniskill_data.errors import ShardError
from uniskill_data.shards.reader import StoredEpisode, iter_shard

_META_KEYS = ("episode_id", "camera", "source", "embodiment", "language", "source_indices", "timestamps")


@dataclass
class EpisodeContext:
    """What the references of one episode share."""

    shard: str
    key: str
    meta: dict
    frames: dict[int, bytes]
    depth: dict[int, bytes] = field(default_factory=dict)
    latents: dict[int, bytes] = field(default_factory=dict)
    arrays: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PairRef:
    ctx: EpisodeContext
    t: int
    j: int


def episode_refs(ep: StoredEpisode, pairs: np.ndarray, *, with_depth: bool, with_latents: bool = True) -> list[PairRef]:
    """References for ``pairs`` (rows t, j) of a stored episode; keeps only their frames."""
    used = sorted({int(i) for i in pairs.reshape(-1)})
    n = len(ep.frames)
    if used and (used[0] < 0 or used[-1] >= n):
        raise ShardError(f"shard {ep.shard}: sample {ep.key}: pair index outside its {n} frames")
    depth = ep.per_frame.get("depth.png") if with_depth else None
    latents = ep.per_frame.get("latent.npy") if with_latents else None
    ctx = EpisodeContext(
        shard=ep.shard,
        key=ep.key,
        meta={k: ep.meta.get(k) for k in _META_KEYS},
        frames={i: ep.frames[i] for i in used},
        depth={i: depth[i] for i in used} if depth else {},
        latents={i: latents[i] for i in used} if latents else {},
        arrays={k: v for k, v in ep.arrays.items() if k in ("actions", "state")},
    )
    return [PairRef(ctx, int(t), int(j)) for t, j in pairs]


def shard_refs(
    path: Path,
    rel: str,
    own: np.ndarray,
    expected_pairs: int,
    pairs_of: Callable[[StoredEpisode, int], np.ndarray | None],
    *,
    with_depth: bool,
    with_latents: bool = True,
    keep: Callable[[dict], bool] | None = None,
) -> Iterator[PairRef | None]:
    """The references of one shard at the local ordinals ``own`` (sorted; a repeat allowed).
    ``pairs_of(ep, count)`` gives an episode's ``count`` pairs, or None when it cannot give
    any (a requested k the episode is too short for): its ordinals then yield None. ``keep``
    selects episodes by their metadata (a split, a source); ordinals count only theirs."""
    pos = idx = 0
    for ep in iter_shard(path, rel):
        if keep is not None and not keep(ep.meta):
            continue
        count = len(ep.meta.get("pairs") or [])
        hi = int(np.searchsorted(own, pos + count, side="left"))
        mine = own[idx:hi] - pos
        idx, pos = hi, pos + count
        if len(mine) == 0:
            continue
        pairs = pairs_of(ep, count)
        if pairs is None:
            yield from (None for _ in mine)
            continue
        refs = episode_refs(ep, pairs[np.unique(mine)], with_depth=with_depth, with_latents=with_latents)
        by_ordinal = dict(zip(np.unique(mine).tolist(), refs))
        yield from (by_ordinal[int(o)] for o in mine)
    if pos != expected_pairs:
        raise ShardError(f"shard {rel}: holds {pos} pairs, the manifest says {expected_pairs}")


def interleave(streams: list[Iterator], counts: list[int], names: list[str], rng: np.random.Generator) -> Iterator:
    """Merge streams in a uniformly random order that keeps each stream's own order: every
    prefix of the output holds the streams in proportion to their counts."""
    order = np.repeat(np.arange(len(streams)), counts)
    rng.shuffle(order)
    for s in order:
        try:
            yield next(streams[s])
        except StopIteration:
            raise ShardError(f"shard {names[s]}: holds fewer pairs than the manifest says") from None
