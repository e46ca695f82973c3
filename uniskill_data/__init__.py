"""uniskill-data: frame-pair datasets for cross-embodiment skill models (UniSkill)."""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "Episode", "PairDataset"]


def __getattr__(name: str):
    # Lazy, so `import uniskill_data` (and the CLI) does not pay for torch unless it is used.
    if name == "PairDataset":
        from uniskill_data.loader import PairDataset

        return PairDataset
    if name == "Episode":
        from uniskill_data.episode import Episode

        return Episode
    raise AttributeError(name)
