"""Episode-level ``min_duration`` filter: checked from the timestamps, before any decoding."""

from __future__ import annotations

import numpy as np

from uniskill_data.stages.filters.config import MinDurationFilter


def too_short(ts: np.ndarray, cfg: MinDurationFilter) -> str | None:
    """The skip reason, or None when the episode is long enough."""
    dur = float(ts[-1] - ts[0]) if len(ts) > 1 else 0.0
    if dur < cfg.seconds:
        return f"filtered (min_duration): {dur:.3f} s is shorter than filters.min_duration.seconds={cfg.seconds:g}"
    return None
