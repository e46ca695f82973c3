"""Refuse an episode before decoding anything when it would be too big to hold: more frames than
``frames.max_frames``, or frames of more than ``frames.max_pixels`` pixels (a decompression bomb:
a few KB of PNG, JPEG or video that claims 30000x30000 and decodes to 2.7 GB a frame)."""

from __future__ import annotations

from uniskill_data.config import FramesConfig
from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.image_files import ImageFiles, check_pixels


def check_episode_limits(episode: Episode, frames: FramesConfig) -> None:
    """Raise SourceError if the episode's declared size is over the limits. Reads headers only:
    image files' own headers (and makes every later file be checked against the same limit),
    or the width/height a video source probed from the stream."""
    if episode.num_frames > frames.max_frames:
        raise SourceError(f"{episode.num_frames} frames, over frames.max_frames ({frames.max_frames}); not decoded",
                          path=episode.path, episode=episode.id)
    if isinstance(episode.frames, ImageFiles):
        episode.frames.max_pixels = frames.max_pixels
        if episode.frames.files:
            episode.frames.size(0)
        return
    width, height = episode.extra.get("width"), episode.extra.get("height")
    if isinstance(width, int) and isinstance(height, int):
        check_pixels(width, height, frames.max_pixels, path=episode.path, episode=episode.id)
