"""Pair sampling: which (t, t+k) frame pairs an episode contributes.

k is given in seconds and turned into a frame offset with the episode's *real* timestamps, so
a 30000/1001 fps clip, a variable-frame-rate phone video and a 5 Hz robot log all get pairs
1-2 s apart. A partner j of anchor t is valid when ``ts[j] - ts[t]`` lies in [k_min, k_max]; of
the valid partners the one nearest ``ts[t] + k`` (k drawn uniformly) is taken.

Draws are seeded per (seed, source, episode id), so the pairs of an episode do not depend on
which worker builds it, on the worker count, or on which other episodes are in the build.
"""

from __future__ import annotations

import hashlib

import numpy as np

from uniskill_data.config import PairsConfig
from uniskill_data.errors import SourceError

# Timestamps come from rational time bases; allow for float rounding at the range ends.
_EPS = 1e-6


def episode_rng(*parts: object) -> np.random.Generator:
    """A generator seeded by a stable hash of ``parts`` (Python's hash() is salted per process)."""
    digest = hashlib.sha256("\0".join(map(str, parts)).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def first_anchor(skip_front: float, n: int) -> int:
    """The first frame a pair may start at. Rounded first, so 0.07 * 100 skips 7, not 8."""
    return int(np.ceil(round(skip_front * n, 9))) if skip_front else 0


def partner_window(ts: np.ndarray, k_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """For every anchor t, the inclusive index range [lo[t], hi[t]] of partners whose time offset
    lies in ``k_range``. Anchors with no valid partner have lo > hi.

    A single k (min == max) rarely lands exactly on a frame, so it means "the frame nearest to
    k", within half a (median) frame interval either side."""
    k_min, k_max = k_range
    if k_min == k_max and len(ts) > 1:
        half = 0.5 * float(np.median(np.diff(ts)))
        k_min, k_max = k_min - half, k_max + half
    lo = np.searchsorted(ts, ts + k_min - _EPS, side="left")
    hi = np.searchsorted(ts, ts + k_max + _EPS, side="right") - 1
    lo = np.maximum(lo, np.arange(len(ts)) + 1)  # k is at least one frame
    return lo, hi


def draw_partner(ts: np.ndarray, t: int, lo: int, hi: int, k_seconds: float) -> int:
    """The valid partner of anchor t nearest to ts[t] + k_seconds."""
    j = int(np.searchsorted(ts, ts[t] + k_seconds))
    j = min(max(j, lo), hi)
    if j > lo and abs(ts[j - 1] - ts[t] - k_seconds) <= abs(ts[j] - ts[t] - k_seconds):
        j -= 1
    return j


class PairSampler:
    """Turns an episode's timestamps into an (N, 2) array of stored-frame indices (t, t+k)."""

    def __init__(self, config: PairsConfig):
        self.config = config

    def sample(self, ts: np.ndarray, *, source: str, episode_id: str) -> np.ndarray:
        cfg = self.config
        n = len(ts)
        first = first_anchor(cfg.skip_front, n)
        anchors = np.arange(first, n)
        if cfg.mode == "sliding":
            return self._sliding(ts, anchors[:: cfg.stride or 1])

        rng = episode_rng(cfg.seed, source, episode_id)
        if cfg.k_frames is not None:
            valid = anchors[anchors + cfg.k_frames < n]
        else:
            lo, hi = partner_window(ts, cfg.k_range)
            valid = anchors[lo[anchors] <= hi[anchors]]
        if len(valid) == 0:
            raise SourceError(self._too_short(ts), episode=episode_id)

        if cfg.mode == "stride":
            chosen = valid[(valid - first) % cfg.stride == 0]
            if len(chosen) == 0:
                chosen = valid[:1]
        else:
            want = cfg.n_per_episode
            chosen = np.sort(rng.choice(valid, size=want, replace=want > len(valid)))

        if cfg.k_frames is not None:
            return np.stack([chosen, chosen + cfg.k_frames], axis=1).astype(np.int64)
        k = rng.uniform(cfg.k_range[0], cfg.k_range[1], size=len(chosen))
        partners = [draw_partner(ts, int(t), int(lo[t]), int(hi[t]), float(ks)) for t, ks in zip(chosen, k)]
        return np.stack([chosen, np.asarray(partners)], axis=1).astype(np.int64)

    def _sliding(self, ts: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """The paper's inference pairs: (t, min(t + k, last)) for every anchor."""
        last = len(ts) - 1
        if self.config.k_frames is not None:
            partners = np.minimum(anchors + self.config.k_frames, last)
        else:  # the frame nearest to ts[t] + k, as for a single k elsewhere
            target = ts[anchors] + self.config.k_range[0]
            j = np.minimum(np.searchsorted(ts, target), last)
            earlier = np.maximum(j - 1, 0)
            j = np.where(np.abs(ts[earlier] - target) <= np.abs(ts[j] - target), earlier, j)
            partners = np.minimum(np.maximum(j, anchors), last)
        return np.stack([anchors, partners], axis=1).astype(np.int64)

    def _too_short(self, ts: np.ndarray) -> str:
        dur = float(ts[-1] - ts[0]) if len(ts) else 0.0
        if self.config.k_frames is not None:
            need = f"more than k_frames={self.config.k_frames} frames"
        else:
            lo, hi = self.config.k_range
            need = f"frame pair {lo:g}-{hi:g} s apart" if lo != hi else f"frame pair {lo:g} s apart"
        front = f" after skipping the first {self.config.skip_front:.0%}" if self.config.skip_front else ""
        return (
            f"episode too short: {len(ts)} frames over {dur:.3f} s has no {need}{front} "
            "(lower pairs.k_seconds or filter such clips)"
        )
