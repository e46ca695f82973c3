"""Which pairs the filters allow: one predicate, built from the signals stored with an episode,
used by the build's draw and by the loader's random redraw alike (``stages.pairs.draw_pairs``).

An episode's metadata carries ``filters`` = {``bad``: frame indices never used, ``cuts``: frame
indices that start a new shot, ``static``: the minimum motion, or null}; the static test also
needs the episode's ``thumbs.npy`` (16x16 grey per frame)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uniskill_data.errors import ShardError
from uniskill_data.stages.filters.scene_cut import segments
from uniskill_data.stages.filters.static import pair_motion


@dataclass(frozen=True)
class PairMask:
    bad: np.ndarray  # (n,) bool: frames that are neither anchor nor partner
    segment: np.ndarray  # (n,) int: shot id per frame
    thumbs: np.ndarray | None = None  # (n, 16, 16) uint8 when the static filter is on
    min_motion: float | None = None

    def __call__(self, t: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Vectorised over (t, j): whether each pair may be drawn."""
        t, j = np.asarray(t), np.asarray(j)
        ok = ~self.bad[t] & ~self.bad[j] & (self.segment[t] == self.segment[j])
        if self.min_motion is not None:
            ok &= pair_motion(self.thumbs, t, j) >= self.min_motion
        return ok

    def reasons(self, t: np.ndarray, j: np.ndarray, frame_reason: np.ndarray) -> np.ndarray:
        """Per pair, why it is rejected ("" when kept): a bad frame's own reason first, then
        scene_cut, then static. ``frame_reason``: (n,) str per frame ("" when good)."""
        out = np.where(frame_reason[t] != "", frame_reason[t], frame_reason[j]).astype(object)
        cut = (out == "") & (self.segment[t] != self.segment[j])
        out[cut] = "scene_cut"
        if self.min_motion is not None:
            rest = np.flatnonzero(out == "")
            static = pair_motion(self.thumbs, t[rest], j[rest]) < self.min_motion
            out[rest[static]] = "static"
        return out


def mask_from_meta(meta: dict, arrays: dict, where: str = "") -> PairMask | None:
    """The mask stored with an episode, or None when it was built without pair/frame filters."""
    f = meta.get("filters")
    if not f:
        return None
    n = int(meta["num_frames"])
    bad = np.zeros(n, dtype=bool)
    bad[np.asarray(f.get("bad") or [], dtype=np.int64)] = True
    thumbs, min_motion = None, f.get("static")
    if min_motion is not None:
        thumbs = arrays.get("thumbs")
        if thumbs is None or len(thumbs) != n:
            raise ShardError(f"{where}: built with the static filter but its thumbs.npy is missing or not {n} frames")
    return PairMask(bad=bad, segment=segments(f.get("cuts") or [], n), thumbs=thumbs, min_motion=min_motion)
