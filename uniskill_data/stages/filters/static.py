"""Pair-level ``static`` filter: too little motion between t and t+k.

Motion is the mean absolute difference of 16x16 grey thumbnails of the two stored frames. Optical
flow was measured too (README, Curation): on the real clips it ranks pairs the same way and costs
far more, and it needs both full frames, which the loader's redraw does not have to hand."""

from __future__ import annotations

import numpy as np


def pair_motion(thumbs: np.ndarray, t: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Mean absolute difference between thumbs[t] and thumbs[j] (thumbs: (n, 16, 16) uint8)."""
    a = thumbs[np.asarray(t)].astype(np.int16)
    b = thumbs[np.asarray(j)].astype(np.int16)
    return np.abs(a - b).mean(axis=(-2, -1))
