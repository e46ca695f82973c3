"""Refuse an episode before decoding anything when it would be too big to hold: more frames than
``frames.max_frames``, or frames of more than ``frames.max_pixels`` pixels (a decompression bomb:
a few KB of PNG, JPEG or video that claims 30000x30000 and decodes to 2.7 GB a frame).

Two checks, because a source knows sizes at two moments. When the episode is opened: the size a
source probed (``extra`` width/height: a video stream's header, a bag's first message). While
decoding: every frame's own header, just before that frame is decoded, by an ``Episode.frames``
object that has a ``max_pixels`` attribute (``ImageFiles``, ``PixelLimited``); the check below
sets it from the config, so the configured limit, not the default, applies to every frame."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS, FramesConfig
from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.image_files import ImageFiles, check_pixels


class PixelLimited:
    """``Episode.frames`` for a decoder that checks each frame's declared size itself:
    ``read(max_pixels)`` returns the frame iterator; ``max_pixels`` is set by
    ``check_episode_limits`` (the default until then)."""

    def __init__(self, read: Callable[[int], Iterator[np.ndarray]], max_pixels: int = DEFAULT_MAX_PIXELS):
        self.read, self.max_pixels = read, max_pixels

    def __call__(self) -> Iterator[np.ndarray]:
        return self.read(self.max_pixels)


def check_stream_pixels(stream, max_pixels: int, *, path: str, episode: str | None) -> None:
    """A PyAV video stream's declared frame size against ``max_pixels``, before any decoding. A
    stream whose codec FFmpeg could not identify (a cut or corrupt header) has no size: refused."""
    ctx = stream.codec_context
    if ctx is None:
        raise SourceError("the video stream has no codec FFmpeg can open (truncated or corrupt header?)",
                          path=path, episode=episode)
    check_pixels(ctx.width, ctx.height, max_pixels, path=path, episode=episode)


def check_episode_limits(episode: Episode, frames: FramesConfig) -> None:
    """Raise SourceError if the episode's declared size is over the limits. Reads headers only:
    image files' own headers, or the width/height a source probed; and makes every later frame
    be checked against the same limit where the frames object can check per frame."""
    if episode.num_frames > frames.max_frames:
        raise SourceError(f"{episode.num_frames} frames, over frames.max_frames ({frames.max_frames}); not decoded",
                          path=episode.path, episode=episode.id)
    if isinstance(episode.frames, ImageFiles | PixelLimited):
        episode.frames.max_pixels = frames.max_pixels
    if isinstance(episode.frames, ImageFiles):
        if episode.frames.files:
            episode.frames.size(0)
        return
    width, height = episode.extra.get("width"), episode.extra.get("height")
    if isinstance(width, int) and isinstance(height, int):
        check_pixels(width, height, frames.max_pixels, path=episode.path, episode=episode.id)
