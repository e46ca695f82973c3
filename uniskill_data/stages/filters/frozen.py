"""Frame-level ``frozen`` filter: a frame that repeats the one before it.

A camera that stalls, or one that runs slower than the recording rate, repeats frames; each
repeat carries a later timestamp than the moment it shows, so pairing it gives a wrong k. The
first copy is kept, the repeats are bad."""

from __future__ import annotations

import numpy as np

from uniskill_data.stages.filters.config import FrozenFilter


def frozen_frames(grey: np.ndarray, cfg: FrozenFilter) -> np.ndarray:
    """Per-frame bool: mean absolute grey difference to the previous frame <= ``max_diff``."""
    bad = np.zeros(len(grey), dtype=bool)
    if len(grey) > 1:
        bad[1:] = np.abs(np.diff(grey, axis=0)).mean(axis=(1, 2)) <= cfg.max_diff
    return bad
