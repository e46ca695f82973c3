"""``depth: {from: source}``: the depth a source recorded itself (a simulator's z-buffer, a depth
camera), stored exactly as the model's depth is (``stages/depth.py``), so the shards, the loader
and the trainer cannot tell the two apart:

- metric depth z (metres) -> relative inverse depth 1/z (larger = nearer, as Depth-Anything-V2
  predicts); a pixel without a value (0, NaN, inf) gets 0, "as far as it gets";
- resized to the stored frame's size with the frame's own geometry (``frames.aspect``: the same
  scaled shape, then the same centre crop, or the same letterbox, padded with 0);
- min-max normalised per frame to [0, 1], a flat frame stored as zeros (the model's rule);
- the same 16-bit grey PNG members, ``{key}.{i:06d}.depth.png``.

Nothing is cached and no model runs: the work is a resize and a PNG per frame, done in the
episode's worker with its frames. ``meta["depth"]`` says ``provider: source`` and the range of 1/z
(per metre) before the normalisation; the model's says which checkpoint made it.
"""

from __future__ import annotations

import cv2
import numpy as np

from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.stages.depth import DEPTH_SUFFIX, FLAT_RELATIVE_SPAN, encode_depth
from uniskill_data.stages.transforms import FrameTransform

PROVIDER = "source"


def inverse_depth(metres: np.ndarray) -> np.ndarray:
    """float32 1/z, 0 where the map has no value (z <= 0, NaN or inf)."""
    z = np.asarray(metres, dtype=np.float32)
    valid = np.isfinite(z) & (z > 0)
    return np.where(valid, 1.0 / np.where(valid, z, 1.0), 0.0).astype(np.float32)


def transform_map(transform: FrameTransform, values: np.ndarray) -> np.ndarray:
    """A float (H, W) map resized, cropped or padded exactly as ``transform`` does an RGB frame."""
    h, w = values.shape
    s = transform.size
    nh, nw = transform.scaled_shape(h, w)
    if (nh, nw) != (h, w):
        shrinking = nh * nw < h * w
        values = cv2.resize(values, (nw, nh), interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
    if transform.aspect == "squash":
        return values
    if transform.aspect == "center_crop":
        y, x = (nh - s) // 2, (nw - s) // 2
        return np.ascontiguousarray(values[y : y + s, x : x + s])
    padded = np.zeros((s, s), dtype=values.dtype)
    y, x = (s - nh) // 2, (s - nw) // 2
    padded[y : y + nh, x : x + nw] = values
    return padded


def normalise(inv: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Min-max to [0, 1] per frame; a flat map (no relative depth) becomes zeros."""
    lo, hi = float(inv.min()), float(inv.max())
    if not hi - lo > FLAT_RELATIVE_SPAN * max(abs(hi), abs(lo)):
        return np.zeros_like(inv), lo, lo
    return (inv - lo) / (hi - lo), lo, hi


def source_depth_members(episode: Episode, transform: FrameTransform) -> tuple[list[bytes], dict]:
    """The episode's own depth as stored depth PNGs (one per frame) and its ``meta["depth"]``."""
    if episode.depth is None:
        raise SourceError(
            "depth.from is source, but this episode has no recorded depth (for LeRobot datasets: record "
            "it with `robosuite-demos --depth`; or use depth.from: model)",
            path=episode.path, episode=episode.id)
    blobs: list[bytes] = []
    flat, raw_min, raw_max, mean_sum = 0, float("inf"), float("-inf"), 0.0
    for i, metres in enumerate(episode.depth()):
        if i >= episode.num_frames:
            raise SourceError(f"the source's depth has more maps than the episode's {episode.num_frames} frames",
                              path=episode.path, episode=episode.id)
        if metres.ndim != 2:
            raise SourceError(f"depth map {i} has shape {metres.shape}, expected (H, W)", path=episode.path,
                              episode=episode.id)
        d01, lo, hi = normalise(transform_map(transform, inverse_depth(metres)))
        blobs.append(encode_depth(d01))
        flat += hi <= lo
        raw_min, raw_max, mean_sum = min(raw_min, lo), max(raw_max, hi), mean_sum + float(d01.mean())
    if len(blobs) != episode.num_frames:
        raise SourceError(f"the source's depth has {len(blobs)} maps for {episode.num_frames} frames",
                          path=episode.path, episode=episode.id)
    n = len(blobs)
    meta = {
        "store": "png16",
        "provider": PROVIDER,
        "raw": "inverse metres (1/z)",
        "frames": n,
        "flat_frames": flat,
        "raw_min": raw_min,
        "raw_max": raw_max,
        "mean": mean_sum / n,
    }
    return blobs, meta


def attach(sample, blobs: list[bytes], meta: dict) -> None:
    """Put the members and metadata on an ``EpisodeSample`` as the model's stage does, with the
    build report's counters (every frame served, none computed by a model)."""
    sample.per_frame[DEPTH_SUFFIX] = blobs
    sample.meta["depth"] = meta
    sample.counters.update(depth_frames=len(blobs), depth_computed=0, depth_cache_hits=0)
