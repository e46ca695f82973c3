"""One episode as it is stored: the unit that stages pass along and the writer puts in a shard.

A shard is a WebDataset tar. Each episode is one WebDataset sample whose ``__key__`` is
``EpisodeSample.key``; its members are::

    {key}.json              metadata: ids, fps, timestamps, source indices, pair index, language
    {key}.{i:06d}.jpg       stored frame i (or .png when frames.format is png)
    {key}.{i:06d}.{suffix}  optional per-frame extras, e.g. .depth.png (uint16 depth)
    {key}.{name}.npy        optional per-episode arrays: actions, state

Frames are stored once each, however many pairs use them; pairs are indices into them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class EpisodeSample:
    key: str
    meta: dict[str, Any]
    frames: list[bytes]
    frame_ext: str = "jpg"
    per_frame: dict[str, list[bytes]] = field(default_factory=dict)  # suffix -> one blob per frame
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    # Stage counters for the build report (e.g. depth_computed); never written to the shard.
    counters: dict[str, int] = field(default_factory=dict)
    # Build-report material (``filters.write_rejects`` thumbnails); never written to the shard.
    aside: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.frames)

    @property
    def num_pairs(self) -> int:
        return len(self.meta.get("pairs", []))

    def nbytes(self) -> int:
        return (
            sum(map(len, self.frames))
            + sum(len(b) for blobs in self.per_frame.values() for b in blobs)
            + sum(a.nbytes for a in self.arrays.values())
        )
