"""Episode -> EpisodeSample: draw pairs from the timestamps, then decode, resize and encode every
frame in one sequential pass. This is the per-episode work unit that engines parallelise."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uniskill_data.config import FramesConfig, PairsConfig
from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.stages.limits import check_episode_limits
from uniskill_data.stages.pairs import PairSampler, first_anchor
from uniskill_data.stages.transforms import FrameTransform, encode_frame


def _jsonable(value):
    """Episode.extra may hold numpy scalars/arrays; the manifest and shard JSON must not."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return value


@dataclass(frozen=True)
class EncodeEpisode:
    frames: FramesConfig
    pairs: PairsConfig
    kind: str = ""
    source_depth: bool = False  # depth.from: source: store the episode's own depth (stages/depth_source.py)

    def __call__(self, episode: Episode, key: str, sink=None) -> EpisodeSample:
        """``sink``: where encoded frames go (anything with ``append``/``len``; the build passes a
        spool file so no episode is held in memory). Default: a list in the sample."""
        # Pairs first: a too-short episode is rejected before anything is decoded.
        check_episode_limits(episode, self.frames)  # headers only: nothing decoded yet
        pairs = PairSampler(self.pairs).sample(episode.timestamps, source=episode.source, episode_id=episode.id)
        transform = FrameTransform(self.frames.size, self.frames.aspect)
        fmt, quality = self.frames.format, self.frames.quality
        blobs = [] if sink is None else sink
        # Video sources scale in their decoder to the transform's plan; the rest arrive as stored.
        for frame in episode.iter_frames(resize_to=transform.scaled_shape):
            if frame.dtype != np.uint8 or frame.ndim not in (2, 3):
                raise SourceError(
                    f"frame {len(blobs)} is {frame.dtype} {frame.shape}; sources must yield uint8 RGB",
                    path=episode.path,
                    episode=episode.id,
                )
            blobs.append(encode_frame(transform(frame), fmt, quality))
        meta = {
            "episode_id": episode.id,
            "source": episode.source,
            "kind": self.kind,
            "embodiment": episode.embodiment,
            "camera": episode.camera,
            "fps": float(episode.fps),
            "path": episode.path,
            "language": episode.language,
            "num_frames": episode.num_frames,
            "frame_size": [self.frames.size, self.frames.size],
            "frame_format": fmt,
            "timestamps": [float(t) for t in episode.timestamps],
            "source_indices": [int(i) for i in episode.source_indices],
            "pairs": pairs.tolist(),
            # What a random-mode loader redraws with: this source's own k and first anchor.
            "first_anchor": first_anchor(self.pairs.skip_front, episode.num_frames),
            "k_seconds": list(self.pairs.k_range),
            "k_frames": self.pairs.k_frames,
            "extra": _jsonable(episode.extra),
        }
        arrays = {}
        if episode.actions is not None:
            arrays["actions"] = np.asarray(episode.actions)
        if episode.state is not None:
            arrays["state"] = np.asarray(episode.state)
        sample = EpisodeSample(key=key, meta=meta, frames=blobs, frame_ext=fmt, arrays=arrays)
        if self.source_depth:
            from uniskill_data.stages.depth_source import attach, source_depth_members

            attach(sample, *source_depth_members(episode, transform))
        return sample
