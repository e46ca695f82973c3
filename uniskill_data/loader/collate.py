"""Batch collation for datasets whose sources differ in what they carry."""

from __future__ import annotations

import torch
from torch.utils.data import default_collate


def collate_pairs(items: list[dict]) -> dict:
    """Like ``default_collate``, but a key that some items lack (``actions`` of a human video
    beside a robot's) or whose tensors differ in shape (action dims per robot, spans of
    different k) becomes a list with ``None`` for the items without it, instead of an error."""
    out = {}
    for key in dict.fromkeys(k for it in items for k in it):
        values = [it.get(key) for it in items]
        if any(v is None for v in values):
            out[key] = values
            continue
        if isinstance(values[0], torch.Tensor) and len({tuple(v.shape) for v in values}) > 1:
            out[key] = values
            continue
        out[key] = default_collate(values)
    return out
