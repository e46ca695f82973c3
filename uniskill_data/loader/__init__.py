"""Loading built shards for training: ``PairDataset`` and its batch collation."""

from uniskill_data.loader.collate import collate_pairs
from uniskill_data.loader.dataset import PairDataset

__all__ = ["PairDataset", "collate_pairs"]
