"""``PairDataset``: a torch IterableDataset of frame pairs read from built shards.

Work is split by pair, not by shard (``plan.Split``): each consumer (rank x DataLoader worker)
takes a stripe of every shard (few shards) or a contiguous run of at least ``max_open_shards``
shards in shuffled order (many shards), and interleaves its shards in a random order that keeps
their proportions, so every batch mixes the sources in proportion to the data, and every rank
yields the same number of pairs (``balance``).

``mode="fixed"`` replays the built pair list: every pair once per epoch. ``mode="random"``
redraws every pair as the paper does, with the law of ``stages.pairs.draw_pairs``: k uniform in
seconds from the range (the episode's own, or ``k_seconds``), then an anchor that fits it.

``state_dict()`` / ``load_state_dict()`` follow torchdata's ``StatefulDataLoader`` protocol:
a run stopped mid-epoch resumes exactly where it stopped, with nothing repeated or skipped.
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from uniskill_data.errors import ShardError, UniskillError
from uniskill_data.loader.plan import Balance, Split
from uniskill_data.loader.stream import PairRef, interleave, shard_refs
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import StoredEpisode
from uniskill_data.stages.pairs import can_pair, draw_pairs, episode_rng
from uniskill_data.stages.transforms import decode_frame
from uniskill_data.curation.mixture import SPLITS, composition, resolve_weights, source_sizes
from uniskill_data.stages.filters.mask import mask_from_meta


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
        with_latents: bool = True,
        balance: Balance = "drop",
        spans: bool = False,
        max_open_shards: int = 64,
        split: str | None = None,
        weights: dict[str, float] | None = None,
        temperature: float | None = None,
        num_samples: int | None = None,
    ):
        if mode not in ("fixed", "random"):
            raise UniskillError(f"PairDataset mode must be 'fixed' or 'random', got {mode!r}")
        if balance not in ("drop", "pad", "none"):
            raise UniskillError(f"PairDataset balance must be 'drop', 'pad' or 'none', got {balance!r}")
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
            if mode != "random":
                # Fixed mode serves the pairs stored at build time; a k here would be ignored.
                raise UniskillError(
                    f"PairDataset(k_seconds={k_seconds!r}) needs mode='random': mode='fixed' serves the pairs "
                    "stored at build time, with the k they were built with (see `uniskill-data info`)"
                )
            self._check_k_fits()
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
        self.with_latents = with_latents
        self.balance = balance
        self.spans = spans
        self.max_open_shards = max(1, max_open_shards)
        self._setup_curation(split, weights, temperature, num_samples)
        self._warn_if_unmixed()
        if not shuffle and len(self.manifest.shards) > self.max_open_shards:
            # Shuffled, a window of 64 shards is a random sample of them; in build order, it is
            # the shards of one or two sources.
            warnings.warn(
                f"PairDataset(shuffle=False): {len(self.manifest.shards)} shards read {self.max_open_shards} at a time "
                "in build order: batches hold the sources of neighbouring shards only; shuffle or raise max_open_shards",
                stacklevel=2,
            )
        self.epoch = 0
        self._progress: dict | None = None
        self._resume: dict | None = None

    # -- splits and mixture weights (README "Curation") ----------------------------------------
    def _setup_curation(self, split, weights, temperature, num_samples) -> None:
        if split is not None and split not in SPLITS:
            raise UniskillError(f"PairDataset split must be one of {SPLITS} or None, got {split!r}")
        self.data_split = split
        self.weights: dict[str, float] | None = None
        mixing = weights is not None or temperature is not None
        if split is None and not mixing:
            self._comps = None
            if num_samples is not None:
                raise UniskillError("PairDataset num_samples= defines an epoch only with weights= or temperature=")
            return
        self._comps = composition(self.manifest, "split=" if not mixing else "weights=")
        sizes = source_sizes(self._comps, split)
        if sum(sizes.values()) == 0:
            raise UniskillError(f"PairDataset split={split!r}: {self.root} has no pairs in this split")
        if mixing:
            self.weights = resolve_weights(sizes, weights, temperature)
            self.num_samples = sum(sizes.values()) if num_samples is None else int(num_samples)
            if self.num_samples < 1:
                raise UniskillError(f"PairDataset num_samples must be >= 1, got {num_samples}")
        elif num_samples is not None:
            raise UniskillError("PairDataset num_samples= defines an epoch only with weights= or temperature=")

    def _count(self, shard, source: str | None = None) -> int:
        """Pairs of a shard this loader reads: of its split (and one source), or all."""
        if self._comps is None:
            return shard.pairs
        comp = shard.composition
        items = comp.items() if source is None else [(source, comp.get(source, {}))]
        return sum((sum(b.values()) if self.data_split is None else b.get(self.data_split, 0)) for _, b in items)

    def _keep(self, source: str | None = None):
        if self.data_split is None and source is None:
            return None
        split = self.data_split
        return lambda meta: (split is None or meta.get("split", "train") == split) and (
            source is None or meta.get("source") == source
        )

    def _weighted(self, split: Split) -> Iterator[PairRef]:
        """``num_samples`` an epoch, split over ranks and workers; each sample's source drawn by
        weight, and taken from that source's own pairs (this consumer's stripe of them, cycled
        with a new order when they run out)."""
        per_rank = self.num_samples // self.world_size if self.balance != "none" else -(
            -(self.num_samples - split.rank) // self.world_size
        )
        mine = per_rank // split.workers + (split.worker < per_rank % split.workers)
        names = list(self.weights)
        p = np.asarray([self.weights[n] for n in names])
        streams = {n: self._source_cycle(n, split) for n in names}
        rng = episode_rng(self.seed, self.epoch, "mixture", split.rank, split.worker)
        for i in rng.choice(len(names), size=mine, p=p):
            yield next(streams[names[i]])

    def _source_cycle(self, source: str, split: Split) -> Iterator[PairRef]:
        for rnd in range(1 << 30):
            order = episode_rng(self.seed, self.epoch, "mixture-shards", source, rnd).permutation(len(self.manifest.shards))
            shards = [sh for sh in (self.manifest.shards[i] for i in order) if self._count(sh, source)]
            total = sum(self._count(sh, source) for sh in shards)
            sub = Split(split.rank, split.world, split.worker, split.workers, total, "none", len(shards), self.max_open_shards)
            if len(sub.own(0, total)) == 0:
                sub = Split(0, 1, 0, 1, total, "none", len(shards), self.max_open_shards)  # fewer pairs than consumers
            got = False
            refs = self._refs(sub, shards, lambda sh: self._count(sh, source), self._keep(source), ("mix", source, rnd))
            for ref in self._filled(refs, sub):
                got = True
                yield ref
            if not got:
                raise UniskillError(f"PairDataset weights: source {source} gave no pairs")

    # -- checks ------------------------------------------------------------------------------
    def _warn_if_unmixed(self) -> None:
        """Interleaving mixes shards, not the inside of one: with fewer shards than sources, a
        shard holds its sources one after another, and a worker's batches only mix them if the
        shuffle buffer spans a source's run."""
        sources = [s.name for s in self.manifest.sources if s.pairs]
        shards = self.manifest.shards
        if not shards or len(shards) >= len(sources):
            return
        per_rank = max(s.pairs for s in shards) / self.world_size
        if per_rank > self.shuffle_buffer:
            warnings.warn(
                f"PairDataset: {len(sources)} sources in {len(shards)} shard(s) of up to {int(per_rank)} pairs a rank, "
                f"more than the shuffle buffer ({self.shuffle_buffer}): batches will hold one source at a time. "
                "Rebuild with a smaller shards.max_bytes (at least one shard per source) or raise shuffle_buffer",
                stacklevel=3,
            )

    def _check_k_fits(self) -> None:
        """From the manifest's duration histograms: raise if no episode can give a pair as far
        apart as k_min, warn with counts if some cannot."""
        k_min = self.k_range[0]
        pipe = self.manifest.pipeline
        skip_default = float(pipe.get("pairs", {}).get("skip_front", 0.0))
        skip = {}
        for entry in pipe.get("sources", []):
            label = entry.get("name") or entry.get("kind")
            skip[label] = float((entry.get("pairs") or {}).get("skip_front", skip_default))
        total = certain = maybe = 0
        longest = 0.0
        for s in self.manifest.sources:
            if not s.duration_hist:
                continue
            keep = 1.0 - skip.get(s.name, skip_default)
            e, c = s.duration_hist.edges, s.duration_hist.counts
            for lo, hi, n in zip(e[:-1], e[1:], c):
                total += n
                if n and hi * keep < k_min:
                    certain += n
                elif n and lo * keep < k_min:
                    maybe += n
                if n:
                    longest = max(longest, hi * keep)
        if total and certain == total:
            raise UniskillError(
                f"k_seconds={self.k_range}: no episode of {self.root} can give a pair: all {total} are shorter than "
                f"{longest:g} s after skip_front (the manifest's duration histograms); lower k_seconds"
            )
        if certain or maybe:
            more = f", up to {maybe} more may not" if maybe else ""
            warnings.warn(
                f"PairDataset k_seconds={self.k_range}: {certain} of {total} episodes are too short to give a pair"
                f"{more}; their share of each epoch is redrawn from the other episodes' pairs",
                stacklevel=3,
            )

    # -- epochs and splitting ------------------------------------------------------------------
    def set_epoch(self, epoch: int) -> None:
        """Call before each epoch (as with DistributedSampler) for a fresh shard order and draws.
        With ``persistent_workers=True`` the workers keep the epoch they started with, so use
        non-persistent workers (the default) when you rely on this."""
        self.epoch = epoch

    def __len__(self) -> int:
        """Pairs this rank yields per epoch (all ranks yield the same unless balance="none")."""
        if self.weights is not None:
            return self.num_samples // self.world_size
        return self._split(0, 1).rank_count()

    def split(self) -> Split:
        info = get_worker_info()
        return self._split(*((info.id, info.num_workers) if info is not None else (0, 1)))

    def _split(self, worker: int, workers: int) -> Split:
        m = self.manifest
        total = m.totals.pairs if self._comps is None else sum(self._count(s) for s in m.shards)
        return Split(self.rank, self.world_size, worker, workers, total, self.balance, len(m.shards), self.max_open_shards)

    def shard_order(self) -> list:
        shards = list(self.manifest.shards)
        if self.shuffle:
            order = episode_rng(self.seed, self.epoch, "shards").permutation(len(shards))
            shards = [shards[i] for i in order]
        return shards

    # -- resume (torchdata Stateful) ----------------------------------------------------------
    def state_dict(self) -> dict:
        """Where this consumer is in its epoch; taken inside each worker by StatefulDataLoader."""
        if self._progress is not None:
            return dict(self._progress)
        return {"epoch": self.epoch, "seed": self.seed, "yielded": 0}

    def load_state_dict(self, state: dict) -> None:
        self.epoch = int(state["epoch"])
        self._resume = dict(state)

    # -- iteration -------------------------------------------------------------------------------
    def __iter__(self) -> Iterator[dict]:
        split = self.split()
        start = 0
        if self._resume is not None:
            state, self._resume = self._resume, None
            layout = {"rank": split.rank, "world": split.world, "worker": split.worker, "workers": split.workers}
            saved = {k: state[k] for k in layout if k in state}
            if state.get("seed", self.seed) != self.seed or any(saved[k] != layout[k] for k in saved):
                raise UniskillError(
                    f"PairDataset state is for seed {state.get('seed')} and {saved}; this loader is seed {self.seed} "
                    f"and {layout}: resume with the same seed, world size and num_workers"
                )
            start = int(state["yielded"])
        self._progress = {
            "epoch": self.epoch, "seed": self.seed, "yielded": start,
            "rank": split.rank, "world": split.world, "worker": split.worker, "workers": split.workers,
        }
        return self._generate(split, start)

    def _generate(self, split: Split, start: int) -> Iterator[dict]:
        if self.weights is not None:
            refs = self._shuffled(self._weighted(split), split)
        else:
            refs = self._shuffled(self._filled(self._refs(split), split), split)
        for n, ref in enumerate(refs, 1):
            if n <= start:  # resuming: the same draws, not decoded
                continue
            item = self._materialise(ref)
            self._progress["yielded"] = n
            yield item

    def _refs(self, split: Split, shards=None, count_of=None, keep=None, salt=()) -> Iterator[PairRef | None]:
        shards = self.shard_order() if shards is None else shards
        count_of = count_of or self._count
        keep = self._keep() if keep is None else keep
        counts = [count_of(s) for s in shards]
        starts = np.r_[0, np.cumsum(counts)]
        mine = [(s, c, own) for s, c, start in zip(shards, counts, starts) if len(own := split.own(int(start), c))]
        for w0 in range(0, len(mine), self.max_open_shards):  # windows of this consumer's shards
            window = mine[w0 : w0 + self.max_open_shards]
            streams = [
                shard_refs(self.root / s.path, s.path, own, c, self._pairs_of, with_depth=self.with_depth,
                           with_latents=self.with_latents, keep=keep)
                for s, c, own in window
            ]
            rng = episode_rng(self.seed, self.epoch, "interleave", split.rank, split.worker, w0, *salt)
            yield from interleave(streams, [len(own) for _, _, own in window], [s.path for s, _, _ in window], rng)

    def _filled(self, refs: Iterator[PairRef | None], split: Split) -> Iterator[PairRef]:
        """Keep the planned count when an episode cannot give a pair for the requested k: each
        missing pair is a repeat of one of the last real ones."""
        recent: deque[PairRef] = deque(maxlen=256)
        rng = episode_rng(self.seed, self.epoch, "fill", split.rank, split.worker)
        owed = 0
        for ref in refs:
            if ref is None:
                if recent:
                    yield recent[int(rng.integers(len(recent)))]
                else:
                    owed += 1
                continue
            recent.append(ref)
            yield ref
            for _ in range(owed):
                yield recent[int(rng.integers(len(recent)))]
            owed = 0
        if owed:
            raise UniskillError(
                f"PairDataset k_seconds={self.k_range}: none of the episodes this loader reads can give a pair; "
                "lower k_seconds"
            )

    def _shuffled(self, refs: Iterator[PairRef], split: Split) -> Iterator[PairRef]:
        rng = episode_rng(self.seed, self.epoch, "buffer", split.rank, split.worker)
        buffer: list[PairRef] = []
        for ref in refs:
            if len(buffer) < self.shuffle_buffer:
                buffer.append(ref)
                continue
            i = int(rng.integers(len(buffer)))
            buffer[i], ref = ref, buffer[i]
            yield ref
        if self.shuffle:
            rng.shuffle(buffer)
        yield from buffer

    def _pairs_of(self, ep: StoredEpisode, count: int) -> np.ndarray | None:
        meta = ep.meta
        if self.mode == "fixed":
            return np.asarray(meta["pairs"], dtype=np.int64).reshape(-1, 2)
        ts = ep.timestamps
        rng = episode_rng(self.seed, self.epoch, "redraw", meta["source"], meta["episode_id"])
        first = int(meta.get("first_anchor", 0))
        # The filters' verdicts, stored with the episode: a rejected pair is never redrawn.
        mask = mask_from_meta(meta, ep.arrays, f"shard {ep.shard}: sample {ep.key}")
        k_frames = meta.get("k_frames") if self.k_range is None else None
        if k_frames:  # built with a fixed k in frames: only the anchor is redrawn
            anchors = np.arange(first, len(ts) - k_frames)
            if mask is not None and len(anchors):
                anchors = anchors[mask(anchors, anchors + k_frames)]
            if len(anchors) == 0:
                return None
            t = rng.choice(anchors, size=count)
            return np.stack([t, t + k_frames], axis=1)
        k_range = self.k_range or tuple(meta.get("k_seconds") or self.manifest.k_range)
        if not can_pair(ts, first, k_range, mask):
            return None
        return draw_pairs(ts, first, k_range, count, rng, mask)

    def _materialise(self, ref: PairRef) -> dict:
        ctx, t, j = ref.ctx, ref.t, ref.j
        meta = ctx.meta
        try:
            f_t, f_tk = decode_frame(ctx.frames[t]), decode_frame(ctx.frames[j])
        except ShardError as exc:
            raise ShardError(f"shard {ctx.shard}: sample {ctx.key}: frame {t} or {j}: {exc}") from None
        src, ts = meta["source_indices"], meta["timestamps"]
        language = meta.get("language")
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
            "language": "; ".join(language) if isinstance(language, list) else (language or ""),
        }
        for name in ("actions", "state"):
            arr = ctx.arrays.get(name)
            if arr is None or len(arr) <= j:
                continue
            out[name] = torch.from_numpy(np.array(arr[t], dtype=np.float32))
            if self.spans:  # actions taken from I_t to I_{t+k}; states at both ends and between
                span = arr[t:j] if name == "actions" else arr[t : j + 1]
                out[f"{name}_span"] = torch.from_numpy(np.array(span, dtype=np.float32))
        if ctx.depth:
            from uniskill_data.stages.depth import decode_depth

            out["depth_t"] = torch.from_numpy(decode_depth(ctx.depth[t]))
            out["depth_tk"] = torch.from_numpy(decode_depth(ctx.depth[j]))
        if ctx.latents:  # the stored VAE latent: (C, h, w) scaled mean [+ log-variance] (stages/latents.py)
            from uniskill_data.stages.latents import decode_latent

            for name, i in (("t", t), ("tk", j)):
                arr = decode_latent(ctx.latents[i])
                if arr.ndim == 4:  # (2, C, h, w): mean and log-variance
                    out[f"latent_logvar_{name}"] = torch.from_numpy(np.array(arr[1]))
                    arr = arr[0]
                out[f"latent_{name}"] = torch.from_numpy(np.array(arr))
        return out
