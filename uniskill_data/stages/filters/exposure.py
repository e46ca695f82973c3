"""Frame-level ``exposure`` filter: frames too dark or too bright to show a skill."""

from __future__ import annotations

import numpy as np

from uniskill_data.stages.filters.config import ExposureFilter


def bad_exposure(grey: np.ndarray, cfg: ExposureFilter) -> np.ndarray:
    """Per-frame bool: mean luma outside [min_luma, max_luma], or more than ``max_clipped`` of
    the pixels crushed (<= 4) or blown out (>= 251). ``grey``: (n, h, w) luma."""
    if len(grey) == 0:
        return np.zeros(0, dtype=bool)
    mean = grey.mean(axis=(1, 2))
    clipped = ((grey <= 4) | (grey >= 251)).mean(axis=(1, 2))
    return (mean < cfg.min_luma) | (mean > cfg.max_luma) | (clipped > cfg.max_clipped)
