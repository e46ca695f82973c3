"""Pair sampling: which (t, t+k) frame pairs an episode contributes.

k is given in seconds and turned into a frame offset with the episode's *real* timestamps, so
a 30000/1001 fps clip, a variable-frame-rate phone video and a 5 Hz robot log all get pairs
1-2 s apart.

The law (``draw_pairs``, shared by the build and the loader's random redraw): k is drawn
uniformly in seconds first; then the anchor is drawn uniformly among the anchors that have a
partner within half a (median) frame interval of that k, the partner being the frame nearest to
``ts[t] + k``. A k that no anchor fits is redrawn, so k is uniform over the offsets the clip can
give. Drawing the anchor first and clamping k into its window instead would pile late anchors
onto the last frame (43.5% of pairs on a 4 s, 12 fps clip with skip_front 0.4).

For a range, a partner's offset also lies in [k_min, k_max]; a single k (min == max) means the
frame nearest to it. k is always at least one frame: no pair has k = 0.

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
# Random anchor tries per k before an exact scan of every anchor (cheap when most anchors fit).
_ANCHOR_TRIES = 8
# k redraws allowed per wanted pair before giving up (only reachable when almost no k fits).
_K_TRIES = 1000


def episode_rng(*parts: object) -> np.random.Generator:
    """A generator seeded by a stable hash of ``parts`` (Python's hash() is salted per process)."""
    digest = hashlib.sha256("\0".join(map(str, parts)).encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def first_anchor(skip_front: float, n: int) -> int:
    """The first frame a pair may start at. Rounded first, so 0.07 * 100 skips 7, not 8."""
    return int(np.ceil(round(skip_front * n, 9))) if skip_front else 0


def half_interval(ts: np.ndarray) -> float:
    """Half the median frame interval: how far a partner may be from ts[t] + k."""
    return 0.5 * float(np.median(np.diff(ts))) if len(ts) > 1 else 0.0


def partner_window(ts: np.ndarray, k_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """For every anchor t, the inclusive index range [lo[t], hi[t]] of partners whose time offset
    lies in ``k_range``. Anchors with no valid partner have lo > hi.

    A single k (min == max) rarely lands exactly on a frame, so it means "the frame nearest to
    k", within half a (median) frame interval either side."""
    k_min, k_max = k_range
    if k_min == k_max and len(ts) > 1:
        half = half_interval(ts)
        k_min, k_max = k_min - half, k_max + half
    lo = np.searchsorted(ts, ts + k_min - _EPS, side="left")
    hi = np.searchsorted(ts, ts + k_max + _EPS, side="right") - 1
    lo = np.maximum(lo, np.arange(len(ts)) + 1)  # k is at least one frame
    return lo, hi


def fitting_partners(
    ts: np.ndarray, anchors: np.ndarray, ks: np.ndarray | float, k_range: tuple[float, float], half: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """For anchors t and draws k (broadcast together): the frame j nearest to ts[t] + k, and
    whether it fits: j > t, within half a frame interval of k and, for a range, with its offset
    inside the range."""
    n = len(ts)
    target = ts[anchors] + ks
    j = np.clip(np.searchsorted(ts, target), 1, max(n - 1, 1))
    earlier = j - 1
    j = np.where(np.abs(ts[earlier] - target) <= np.abs(ts[j] - target), earlier, j)
    half = half_interval(ts) if half is None else half
    ok = (j > anchors) & (np.abs(ts[j] - target) <= half + _EPS)
    if k_range[0] != k_range[1]:
        off = ts[j] - ts[anchors]
        ok &= (off >= k_range[0] - _EPS) & (off <= k_range[1] + _EPS)
    return j, ok


def can_pair(ts: np.ndarray, first: int, k_range: tuple[float, float]) -> bool:
    """Whether any anchor t >= first has a partner for some k in the range."""
    if len(ts) < 2 or first >= len(ts):
        return False
    lo, hi = partner_window(ts, k_range)
    return bool(np.any(lo[first:] <= hi[first:]))


def draw_pairs(
    ts: np.ndarray, first: int, k_range: tuple[float, float], count: int, rng: np.random.Generator
) -> np.ndarray:
    """``count`` pairs (t, j) under the law above, as an (count, 2) int64 array in draw order.
    The caller checks ``can_pair`` first; with no fitting pair at all this raises ValueError."""
    n = len(ts)
    if count <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    if not can_pair(ts, first, k_range):
        raise ValueError("no anchor has a partner in the k range")
    out = np.zeros((count, 2), dtype=np.int64)
    todo = np.arange(count)
    half = half_interval(ts)
    # No k beyond the episode's span (plus the half-interval tolerance) can fit, so drawing k
    # below that bound is the same law as rejecting those k, without a thousand futile
    # redraws when the range is far longer than the clip.
    k_lo, k_hi = k_range[0], min(k_range[1], max(k_range[0], float(ts[-1] - ts[first]) + half))
    ks = rng.uniform(k_lo, k_hi, size=count)
    all_anchors = np.arange(first, n)
    for _ in range(_K_TRIES):
        # Anchor uniform given k: random tries first (vectorised), an exact scan for the rest.
        for _try in range(_ANCHOR_TRIES):
            if len(todo) == 0:
                return out
            t = rng.integers(first, n, size=len(todo))
            j, ok = fitting_partners(ts, t, ks[todo], k_range, half)
            out[todo[ok], 0], out[todo[ok], 1] = t[ok], j[ok]
            todo = todo[~ok]
        redraw = []
        for i in todo:
            j, ok = fitting_partners(ts, all_anchors, ks[i], k_range, half)
            if ok.any():
                pick = int(rng.integers(int(ok.sum())))
                out[i] = all_anchors[ok][pick], j[ok][pick]
            else:  # no anchor fits this k: the law is uniform over the k that fit
                redraw.append(i)
        todo = np.asarray(redraw, dtype=np.int64)
        if len(todo) == 0:
            return out
        ks[todo] = rng.uniform(k_lo, k_hi, size=len(todo))
    raise ValueError("almost no k in the range fits this episode")  # pragma: no cover


def draw_partner_for(ts: np.ndarray, t: int, k_range: tuple[float, float], rng: np.random.Generator) -> int | None:
    """For a fixed anchor (stride mode): k uniform over the k that fit this anchor, by rejection;
    the nearest fitting partner. None when the anchor has no partner."""
    lo, hi = partner_window(ts, k_range)
    if lo[t] > hi[t]:
        return None
    for _ in range(64):
        j, ok = fitting_partners(ts, np.asarray([t]), rng.uniform(k_range[0], k_range[1]), k_range)
        if ok[0]:
            return int(j[0])
    return int(rng.integers(lo[t], hi[t] + 1))  # a sliver of the range fits: any valid partner


class PairSampler:
    """Turns an episode's timestamps into an (N, 2) array of stored-frame indices (t, t+k)."""

    def __init__(self, config: PairsConfig):
        self.config = config

    def sample(self, ts: np.ndarray, *, source: str, episode_id: str) -> np.ndarray:
        cfg = self.config
        ts = np.asarray(ts, dtype=np.float64)
        n = len(ts)
        first = first_anchor(cfg.skip_front, n)
        anchors = np.arange(first, n)
        if cfg.mode == "sliding":
            pairs = self._sliding(ts, anchors)
            if len(pairs) == 0:
                raise SourceError(self._too_short(ts), episode=episode_id)
            return pairs

        rng = episode_rng(cfg.seed, source, episode_id)
        if cfg.k_frames is not None:
            valid = anchors[anchors + cfg.k_frames < n]
            if len(valid) == 0:
                raise SourceError(self._too_short(ts), episode=episode_id)
            if cfg.mode == "stride":
                chosen = valid[(valid - first) % cfg.stride == 0]
                chosen = chosen if len(chosen) else valid[:1]
            else:
                want = cfg.n_per_episode
                chosen = np.sort(rng.choice(valid, size=want, replace=want > len(valid)))
            return np.stack([chosen, chosen + cfg.k_frames], axis=1).astype(np.int64)

        if not can_pair(ts, first, cfg.k_range):
            raise SourceError(self._too_short(ts), episode=episode_id)
        if cfg.mode == "stride":
            rows = []
            for t in anchors[:: cfg.stride]:
                j = draw_partner_for(ts, int(t), cfg.k_range, rng)
                if j is not None:
                    rows.append((int(t), j))
            if not rows:  # no stride anchor fits: the first anchor that does
                lo, hi = partner_window(ts, cfg.k_range)
                t = int(anchors[lo[anchors] <= hi[anchors]][0])
                rows.append((t, draw_partner_for(ts, t, cfg.k_range, rng)))
            return np.asarray(rows, dtype=np.int64).reshape(-1, 2)
        pairs = draw_pairs(ts, first, cfg.k_range, cfg.n_per_episode, rng)
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]

    def _sliding(self, ts: np.ndarray, anchors: np.ndarray) -> np.ndarray:
        """The paper's inference pairs: (t, min(t + k, last)) for every anchor that has a later
        frame (the last frame would pair with itself, k = 0)."""
        last = len(ts) - 1
        if self.config.k_frames is not None:
            partners = np.minimum(anchors + self.config.k_frames, last)
        else:  # the frame nearest to ts[t] + k, as for a single k elsewhere
            target = ts[anchors] + self.config.k_range[0]
            j = np.minimum(np.searchsorted(ts, target), last)
            earlier = np.maximum(j - 1, 0)
            j = np.where(np.abs(ts[earlier] - target) <= np.abs(ts[j] - target), earlier, j)
            partners = np.minimum(np.maximum(j, anchors + 1), last)
        keep = partners > anchors
        return np.stack([anchors[keep], partners[keep]], axis=1).astype(np.int64)

    def _too_short(self, ts: np.ndarray) -> str:
        dur = float(ts[-1] - ts[0]) if len(ts) else 0.0
        if self.config.mode == "sliding":
            need = "two frames to pair"
        elif self.config.k_frames is not None:
            need = f"more than k_frames={self.config.k_frames} frames"
        else:
            lo, hi = self.config.k_range
            need = f"frame pair {lo:g}-{hi:g} s apart" if lo != hi else f"frame pair {lo:g} s apart"
        front = f" after skipping the first {self.config.skip_front:.0%}" if self.config.skip_front else ""
        return (
            f"episode too short: {len(ts)} frames over {dur:.3f} s has no {need}{front} "
            "(lower pairs.k_seconds or filter such clips)"
        )
