"""Episode-level ``duplicates`` filter: the same clip twice in one build.

Each episode gets a perceptual hash (dHash, 64 bits) of ``frames`` evenly sampled frames in the
worker that builds it; the build's main process, which sees episodes in build order whatever
the worker count, keeps the first of a set of near-duplicates and skips the others, naming the
one they duplicate. Re-encoding, resizing and small colour shifts keep a dHash within a few
bits; different clips differ by about half of them (32)."""

from __future__ import annotations

import cv2
import numpy as np

from uniskill_data.stages.filters.config import DuplicatesFilter


def dhash(grey: np.ndarray) -> int:
    """64-bit difference hash of one grey image: is each pixel of a 9x8 thumbnail brighter than
    its right neighbour."""
    small = cv2.resize(grey.astype(np.float32), (9, 8), interpolation=cv2.INTER_AREA)
    bits = (small[:, 1:] > small[:, :-1]).reshape(-1)
    return int(sum(1 << i for i, b in enumerate(bits) if b))


def episode_hashes(grey: np.ndarray, cfg: DuplicatesFilter) -> list[str]:
    """The dHashes (16 hex digits each) of ``cfg.frames`` evenly spaced frames."""
    n = len(grey)
    if n == 0:
        return []
    idx = np.unique(np.linspace(0, n - 1, min(cfg.frames, n)).round().astype(int))
    return [f"{dhash(grey[i]):016x}" for i in idx]


def distance(a: list[str], b: list[str]) -> float:
    """Mean Hamming distance of two hash lists of the same length (inf when lengths differ)."""
    if len(a) != len(b) or not a:
        return float("inf")
    return float(np.mean([bin(int(x, 16) ^ int(y, 16)).count("1") for x, y in zip(a, b)]))


class DuplicateIndex:
    """The episodes kept so far (hashes -> id); main-process state, journaled for a resume."""

    def __init__(self, cfg: DuplicatesFilter | None, state: list | None = None):
        self.cfg = cfg
        self.seen: list[tuple[str, str, list[str], int]] = []  # (source, id, hashes, unit), in build order
        self._bands: dict[tuple[int, int, str], list[int]] = {}
        for entry in state or []:
            self._add(*entry[:3], unit=int(entry[3]) if len(entry) > 3 else -1)

    def _keys(self, hashes: list[str]) -> list[tuple[int, int, str]]:
        # Candidates share one 16-bit band of one sampled frame's hash (locality-sensitive
        # hashing), so a build of 200k clips is not compared pair by pair.
        return [(i, b, h[4 * b : 4 * b + 4]) for i, h in enumerate(hashes) for b in range(4)]

    def _add(self, source: str, episode_id: str, hashes: list[str], unit: int = -1) -> None:
        n = len(self.seen)
        self.seen.append((source, episode_id, list(hashes), unit))
        for key in self._keys(hashes):
            self._bands.setdefault(key, []).append(n)

    def check(self, source: str, episode_id: str, hashes: list[str] | None, unit: int = -1) -> str | None:
        """None to keep the episode (and remember it as the ``unit``-th), or the reason it is a duplicate."""
        if self.cfg is None or not hashes:
            return None
        candidates = sorted({n for key in self._keys(hashes) for n in self._bands.get(key, ())})
        for n in candidates:  # the first kept episode in build order that it duplicates
            src, eid, other, _ = self.seen[n]
            d = distance(hashes, other)
            if d <= self.cfg.max_distance:
                return f"filtered (duplicates): near-duplicate of {src}/{eid} (mean hash distance {d:.1f} bits)"
        self._add(source, episode_id, hashes, unit)
        return None

    def state(self, before: int | None = None) -> list:
        """The kept episodes of units < ``before`` (for the journal): the check runs ahead of the
        writer (before depth), so episodes still in flight must not be in a line a resume reads."""
        return [[s, e, h, u] for s, e, h, u in self.seen if before is None or u < before]
