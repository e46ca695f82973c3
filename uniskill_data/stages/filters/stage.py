"""The filter stage of one episode: signals from its stored frames, the pair mask, the pairs
redrawn under it, and every rejection counted under its reason.

Runs in the worker that built the episode, right after its frames are encoded; the duplicate
check, which needs every earlier episode, runs in the build's main process (duplicates.py)."""

from __future__ import annotations

import numpy as np

from uniskill_data.config import PairsConfig
from uniskill_data.errors import SourceError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.stages.filters import signals
from uniskill_data.stages.filters.config import FiltersConfig
from uniskill_data.stages.filters.duplicates import episode_hashes
from uniskill_data.stages.filters.exposure import bad_exposure
from uniskill_data.stages.filters.frozen import frozen_frames
from uniskill_data.stages.filters.mask import PairMask
from uniskill_data.stages.filters.scene_cut import find_cuts, segments
from uniskill_data.stages.filters.rejects import reject_thumbnails
from uniskill_data.stages.filters.split import plan_segments
from uniskill_data.stages.pairs import PairSampler, candidate_pairs

_REJECTS_PER_REASON = 3  # examples kept per reason and episode with write_rejects


def _candidates(ts: np.ndarray, first: int, pairs: PairsConfig) -> tuple[np.ndarray, np.ndarray]:
    if pairs.k_frames is not None:
        t = np.arange(first, max(first, len(ts) - pairs.k_frames))
        return t, t + pairs.k_frames
    if pairs.mode == "sliding":  # the pairs it gives are the candidates
        return np.arange(0), np.arange(0)
    return candidate_pairs(ts, first, pairs.k_range)


def _examples(idx: np.ndarray) -> list[int]:
    """A few evenly spread positions of a sorted index list, deterministic."""
    if len(idx) <= _REJECTS_PER_REASON:
        return [int(i) for i in idx]
    pick = np.linspace(0, len(idx) - 1, _REJECTS_PER_REASON).round().astype(int)
    return [int(idx[i]) for i in pick]


def _pick_rejects(frame_reason, frame_counts, pair_counts, why, t, j) -> dict[str, list]:
    """{reason: frame indices (frame-level) or [t, j] pairs}, a few evenly spread per reason."""
    rej: dict[str, list] = {}
    for r in sorted(frame_counts):
        rej[r] = _examples(np.flatnonzero(frame_reason == r))
    for r in sorted(set(pair_counts) - set(frame_counts)):
        rows = np.flatnonzero(why == r)
        rej[r] = [[int(t[i]), int(j[i])] for i in _examples(rows)]
    return rej


def filter_sample(sample: EpisodeSample, filters: FiltersConfig, pairs: PairsConfig, frame_size: int) -> EpisodeSample:
    """Apply the frame- and pair-level filters to an encoded sample (in place) and return it.
    Raises SourceError ("filtered (<reason>): ...") when no pair of the episode is left."""
    meta = sample.meta
    n = sample.num_frames
    ts = np.asarray(meta["timestamps"], dtype=np.float64)
    thumbs = signals.thumbnails(sample.frames, frame_size)
    grey = signals.grey(thumbs)

    frame_reason = np.full(n, "", dtype=object)
    if filters.exposure is not None:
        frame_reason[bad_exposure(grey, filters.exposure)] = "exposure"
    if filters.frozen is not None:
        frozen = frozen_frames(grey, filters.frozen)
        frame_reason[frozen & (frame_reason == "")] = "frozen"
    cuts = find_cuts(thumbs, grey, filters.scene_cut) if filters.scene_cut is not None else np.zeros(0, np.int64)
    motion = signals.motion_thumbs(grey) if filters.static is not None else None
    mask = PairMask(
        bad=frame_reason != "",
        segment=segments(cuts, n),
        thumbs=motion,
        min_motion=filters.static.min_motion if filters.static is not None else None,
    )

    # Count against every pair a draw could give, so a share kept is a share of the clip's pairs.
    first = int(meta.get("first_anchor", 0))
    t, j = _candidates(ts, first, pairs)
    if pairs.mode == "sliding":
        built = np.asarray(meta["pairs"], dtype=np.int64).reshape(-1, 2)
        t, j = built[:, 0], built[:, 1]
    why = mask.reasons(t, j, frame_reason) if len(t) else np.zeros(0, dtype=object)
    pair_counts = {str(r): int(c) for r, c in zip(*np.unique(why[why != ""].astype(str), return_counts=True))}
    frame_counts = {str(r): int(c) for r, c in zip(*np.unique(frame_reason[frame_reason != ""].astype(str), return_counts=True))}
    kept = int(len(t) - sum(pair_counts.values()))
    rejects = None
    if filters.write_rejects:
        rejects = _pick_rejects(frame_reason, frame_counts, pair_counts, why, t, j)
    if len(t) and kept == 0:
        worst = max(pair_counts, key=lambda r: (pair_counts[r], r))
        detail = ", ".join(f"{r} {c}" for r, c in sorted(pair_counts.items()))
        exc = SourceError(
            f"filtered ({worst}): every one of its {len(t)} candidate pairs is rejected ({detail})", episode=meta["episode_id"]
        )
        if rejects is not None:  # a wholly rejected episode is the reject most worth seeing
            exc.aside = {"rejects": reject_thumbnails(sample.frames, rejects, frame_size)}
        raise exc

    split = filters.scene_cut is not None and filters.scene_cut.split_episodes and len(cuts) > 0
    if split:  # each shot becomes an episode with its own pairs (split.py; cut apart by the build)
        plan = plan_segments(meta, cuts, mask, pairs)
        meta["pairs"] = []
    else:
        meta["pairs"] = PairSampler(pairs).sample(ts, source=meta["source"], episode_id=meta["episode_id"], ok=mask).tolist()
    info = {
        "bad": np.flatnonzero(mask.bad).tolist(),
        "cuts": [int(c) for c in cuts],
        "static": mask.min_motion,
        "counts": {"frames": frame_counts, "pairs": pair_counts, "candidate_pairs": int(len(t)), "kept_pairs": kept},
    }
    if filters.duplicates is not None:
        info["phash"] = episode_hashes(grey, filters.duplicates)
    if rejects is not None:
        info["rejects"] = rejects
        sample.aside["rejects"] = reject_thumbnails(sample.frames, rejects, frame_size)
    if split:
        info["segments"] = plan
    meta["filters"] = info
    if motion is not None:
        sample.arrays["thumbs"] = motion
    return sample
