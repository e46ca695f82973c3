"""Pair-level ``scene_cut`` filter: no pair spans a shot boundary or a viewpoint jump.

Cuts are found between consecutive frames: a colour-histogram distance (a new shot has other
colours) or a grey-level jump (the same scene from elsewhere). A pair (t, j) is rejected when a
cut lies in (t, j]; the loader gets the cut indices, as a segment id per frame is just their count."""

from __future__ import annotations

import numpy as np

from uniskill_data.stages.filters.config import SceneCutFilter

_BINS = 16


def _histograms(thumbs: np.ndarray) -> np.ndarray:
    """(n, 3 * _BINS) per-channel histograms, each channel summing to 1."""
    n, h, w, _ = thumbs.shape
    q = (thumbs.astype(np.int32) * _BINS) // 256 + np.arange(3) * _BINS  # bin index per channel
    out = np.zeros((n, 3 * _BINS), dtype=np.float64)
    rows = np.repeat(np.arange(n), h * w * 3)
    np.add.at(out, (rows, q.reshape(-1)), 1.0)
    return out / (h * w)


def cut_scores(thumbs: np.ndarray, grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Between frames i-1 and i (index i-1 of the result): histogram distance in [0, 1] and mean
    absolute grey difference."""
    if len(thumbs) < 2:
        return np.zeros(0), np.zeros(0)
    hist = _histograms(thumbs)
    hist_d = 0.5 * np.abs(np.diff(hist, axis=0)).sum(axis=1) / 3.0
    jump = np.abs(np.diff(grey, axis=0)).mean(axis=(1, 2))
    return hist_d, jump


def find_cuts(thumbs: np.ndarray, grey: np.ndarray, cfg: SceneCutFilter) -> np.ndarray:
    """Indices i (>= 1) where a new shot starts: frame i is cut from frame i-1."""
    hist_d, jump = cut_scores(thumbs, grey)
    return np.flatnonzero((hist_d > cfg.max_hist_distance) | (jump > cfg.max_jump)) + 1


def segments(cuts: list[int] | np.ndarray, n: int) -> np.ndarray:
    """Per-frame segment id: frames t and j are in one shot iff their ids are equal."""
    seg = np.zeros(n, dtype=np.int64)
    for c in cuts:
        seg[int(c):] += 1
    return seg
