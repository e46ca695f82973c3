"""Cut an episode sample into the shots its filter stage planned (``scene_cut.split_episodes``).

Runs in the build's main process, in build order, before depth and the writer, so every later
stage sees ordinary episodes. A shot's frames are a view into the episode's spool file (no copy);
only the last shot deletes that file, after the earlier ones are written (they are consecutive
in the stream). Counts, hashes and rejects stay with the first shot: they are the episode's."""

from __future__ import annotations

import copy

from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.shards.spool import SpooledBlobs


class _BorrowedBlobs(SpooledBlobs):
    """A shot's frames in the episode's spool file, which a later shot still needs."""

    def delete(self) -> None:
        pass


def _frames(frames, a: int, b: int, owner: bool):
    if isinstance(frames, SpooledBlobs):
        cls = SpooledBlobs if owner else _BorrowedBlobs
        return cls(frames.path, frames.offsets[a:b], frames.lengths[a:b])
    return list(frames[a:b])


def _rejects_within(rejects: dict[str, list], a: int, b: int) -> dict[str, list]:
    """The example rejects that lie inside frames [a, b), shifted to the shot's own indices: a
    frame index, or a pair [t, j] with both ends inside (a pair across a cut belongs to no shot)."""
    out: dict[str, list] = {}
    for reason, items in rejects.items():
        kept = [x - a if isinstance(x, int) else [x[0] - a, x[1] - a]
                for x in items if (a <= x < b if isinstance(x, int) else a <= x[0] and x[1] < b)]
        if kept:
            out[reason] = kept
    return out


def split_sample(sample: EpisodeSample) -> list[EpisodeSample | dict]:
    """The sample itself when it has no plan; else its shots, in frame order, each a sample, or a
    dict {episode, reason} for a shot with no pair (a skip to report)."""
    f = sample.meta.get("filters") or {}
    plan = f.get("segments")
    if not plan:
        return [sample]
    meta = sample.meta
    n = sample.num_frames
    last_kept = max(i for i, e in enumerate(plan) if "pairs" in e)
    first_kept = min(i for i, e in enumerate(plan) if "pairs" in e)
    out: list[EpisodeSample | dict] = []
    for i, seg in enumerate(plan):
        if "pairs" not in seg:
            out.append({"episode": seg["id"], "reason": seg["dropped"]})
            continue
        a, b = seg["start"], seg["end"]
        m = {k: v for k, v in meta.items() if k != "filters"}
        m = copy.deepcopy(m)
        m.update(
            episode_id=seg["id"], num_frames=b - a, timestamps=meta["timestamps"][a:b],
            source_indices=meta["source_indices"][a:b], pairs=seg["pairs"], first_anchor=seg["first_anchor"],
            segment={"of": meta["episode_id"], "index": seg["index"], "frames": [a, b]},
        )
        mf = {"bad": [x - a for x in f["bad"] if a <= x < b], "cuts": [], "static": f.get("static")}
        if i == first_kept:  # the episode's own facts, once
            mf.update({k: f[k] for k in ("counts", "phash") if k in f})
        if "rejects" in f:  # in this shot's own frame indices, like "bad"
            mf["rejects"] = _rejects_within(f["rejects"], a, b)
        m["filters"] = mf
        arrays = {k: (v[a:b] if len(v) == n else v) for k, v in sample.arrays.items()}
        out.append(EpisodeSample(
            key=f"{sample.key}s{seg['index']:03d}", meta=m, frames=_frames(sample.frames, a, b, i == last_kept),
            frame_ext=sample.frame_ext, arrays=arrays, aside=sample.aside if i == first_kept else {},
        ))
    return out
