"""Video I/O with PyAV: container timestamps without decoding, and one sequential decode pass.

Shared by every source that reads video files (video_folder, ssv2, droid, lerobot, ...).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS
from uniskill_data.episode import Episode, fps_from_timestamps
from uniskill_data.image_files import check_pixels
from uniskill_data.errors import SourceError


@dataclass(frozen=True)
class VideoTiming:
    timestamps: np.ndarray  # seconds from the first frame, presentation order
    pts: np.ndarray  # raw presentation timestamps in time_base units
    fps: float
    codec: str
    width: int
    height: int


def _open(path: Path, episode: str | None):
    import av

    if not path.exists():
        raise SourceError("file not found", path=str(path), episode=episode)
    if path.stat().st_size == 0:
        raise SourceError("file is empty", path=str(path), episode=episode)
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        raise SourceError(f"not a readable video: {exc}", path=str(path), episode=episode) from None
    if not container.streams.video:
        container.close()
        raise SourceError("container has no video stream", path=str(path), episode=episode)
    return container


def probe_timestamps(path: str | Path, *, episode: str | None = None, stream_index: int = 0) -> VideoTiming:
    """Presentation timestamps of every frame, from a demux pass (reads packets, decodes nothing)."""
    import av

    path = Path(path)
    container = _open(path, episode)
    try:
        stream = container.streams.video[stream_index]
        tb = stream.time_base or Fraction(1, 1)
        pts = []
        try:
            for packet in container.demux(stream):
                if packet.size == 0:  # the flush packet at the end carries no frame
                    continue
                if packet.is_discard:
                    # Decoder pre-roll before an edit list's start (negative pts in MP4s from
                    # phones and web encoders): decoded but never presented.
                    continue
                if packet.pts is None:
                    raise SourceError(
                        f"packet {len(pts)} has no presentation timestamp", path=str(path), episode=episode
                    )
                pts.append(packet.pts)
        except av.error.FFmpegError as exc:
            raise SourceError(f"demux failed after {len(pts)} packets: {exc}", path=str(path), episode=episode) from None
        if not pts:
            raise SourceError("video stream has no frames", path=str(path), episode=episode)
        pts_arr = np.unique(np.asarray(pts, dtype=np.int64))  # presentation order; B-frames reorder packets
        if len(pts_arr) != len(pts):
            raise SourceError("duplicate presentation timestamps in the video stream", path=str(path), episode=episode)
        ts = (pts_arr - pts_arr[0]).astype(np.float64) * float(tb)
        # Nominal fps: the stream's base rate (FFmpeg's r_frame_rate) when the timestamps agree
        # with it, else 1 / median frame interval. Not the average rate: one held frame (common
        # at the end of web clips) drags it down. Timestamps themselves are always the truth.
        median_fps = fps_from_timestamps(ts) if len(ts) > 1 else None
        base = float(stream.base_rate or stream.guessed_rate or 0) or None
        if median_fps is None:
            fps = base or 1.0
        elif base and abs(base - median_fps) <= 0.05 * median_fps:
            fps = base
        else:
            fps = median_fps
        _check_not_truncated(container, ts, fps, path, episode)
        return VideoTiming(
            timestamps=ts,
            pts=pts_arr,
            fps=fps,
            codec=stream.codec_context.name,
            width=stream.codec_context.width,
            height=stream.codec_context.height,
        )
    finally:
        container.close()


def _check_not_truncated(container, ts: np.ndarray, fps: float, path: Path, episode: str | None) -> None:
    """A Matroska/WebM file cut short still demuxes and decodes, just with fewer frames; its
    header still declares the full duration, so compare the two. (A cut MP4 fails to open: its
    index is at the end.) The slack allows for a held last frame."""
    if "matroska" not in container.format.name or not container.duration:
        return
    declared = container.duration / 1e6
    covered = float(ts[-1]) + 1.0 / fps
    if covered < declared - (1.5 / fps + 0.05):
        raise SourceError(
            f"truncated: the header declares {declared:.3f} s but frames stop at {covered:.3f} s ({len(ts)} frames)",
            path=str(path),
            episode=episode,
        )


def decode_frames(path: str | Path, *, episode: str | None = None, stream_index: int = 0,
                  max_pixels: int = DEFAULT_MAX_PIXELS) -> Iterator[np.ndarray]:
    """Every frame as RGB uint8 (H, W, 3), in presentation order, in one sequential pass. A
    stream declaring more than ``max_pixels`` per frame is refused before decoding."""
    import av

    path = Path(path)
    container = _open(path, episode)
    try:
        stream = container.streams.video[stream_index]
        check_pixels(stream.codec_context.width, stream.codec_context.height, max_pixels, path=str(path), episode=episode)
        stream.thread_type = "AUTO"  # frame + slice threads inside the decoder
        # Build workers get a share of the cores (engines/worker_init.py); 0 = FFmpeg's one per core.
        stream.codec_context.thread_count = int(os.environ.get("UNISKILL_DECODE_THREADS", "0"))
        n = 0
        try:
            for frame in container.decode(stream):
                yield frame.to_ndarray(format="rgb24")
                n += 1
        except av.error.FFmpegError as exc:
            raise SourceError(f"decode failed after {n} frames: {exc}", path=str(path), episode=episode) from None
    finally:
        container.close()


def video_episode(
    path: str | Path, *, id: str, source: str, embodiment: str, camera: str = "default",
    language: str | None = None, extra: dict | None = None,
) -> Episode:
    """An Episode for one video file: container timestamps now, frames decoded lazily in one
    pass. ``extra`` is added to the codec and size the probe found."""
    path = Path(path)
    timing = probe_timestamps(path, episode=id)
    return Episode(
        id=id,
        source=source,
        embodiment=embodiment,
        camera=camera,
        fps=timing.fps,
        timestamps=timing.timestamps,
        frames=lambda: decode_frames(path, episode=id),
        path=str(path),
        language=language,
        extra={"codec": timing.codec, "width": timing.width, "height": timing.height, **(extra or {})},
    )
