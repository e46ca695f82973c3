"""Decode one episode's span of a video file in a single sequential pass, checking every frame's
time against the timestamps the dataset recorded.

LeRobot v3.0 stores many episodes back to back in one mp4, each at [from_timestamp, to_timestamp);
v2.1 stores one episode per file. Either way we seek once (to the keyframe at or before the
episode's first frame), decode forward, drop the frames before the span, and stop at its end, so
an episode costs one decode of its own frames plus at most one GOP of lead-in, never one seek per
frame index.

Times are absolute: a frame is at ``frame.pts * time_base``, never measured from the stream's
``start_time``, because that is what lerobot's own decoder does (``video_utils.py``,
``decode_video_frames_pyav``: ``current_ts = frame.pts * stream.time_base``, queried at
``from_timestamp + timestamp``). The two agree only when the stream starts at 0; for a file
whose first frame starts late, relative times shift every episode by that offset.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS
from uniskill_data.episode import SizePlan
from uniskill_data.errors import SourceError
from uniskill_data.stages.limits import check_stream_pixels
from uniskill_data.video import RGBFrames


def decode_span(
    path: str | Path,
    expected_s: np.ndarray,
    *,
    span_end_s: float,
    tolerance_s: float,
    episode: str,
    max_pixels: int = DEFAULT_MAX_PIXELS,
    resize_to: SizePlan | None = None,
) -> Iterator[np.ndarray]:
    """RGB frames whose absolute times (``pts * time_base``) match ``expected_s`` one to one.

    ``expected_s`` are the dataset's per-frame times within the file; ``span_end_s`` is where the
    episode's span ends (``inf`` when the file holds just this episode). A frame off by more than
    ``tolerance_s``, a missing frame, or an extra frame inside the span raises SourceError.
    """
    import av

    path = Path(path)
    if not path.is_file():
        raise SourceError("video file not found", path=str(path), episode=episode)
    try:
        container = av.open(str(path))
    except av.error.FFmpegError as exc:
        raise SourceError(f"not a readable video: {exc}", path=str(path), episode=episode) from None
    try:
        if not container.streams.video:
            raise SourceError("container has no video stream", path=str(path), episode=episode)
        stream = container.streams.video[0]
        check_stream_pixels(stream, max_pixels, path=str(path), episode=episode)
        stream.thread_type = "AUTO"
        to_rgb = RGBFrames(resize_to)
        tb = float(stream.time_base)
        first = float(expected_s[0])
        if first > tolerance_s:
            # As lerobot seeks: absolute stream time-base units, one tick early; backward lands on
            # the keyframe at or before `first`.
            container.seek(max(int(round(first / tb)) - 1, 0), backward=True, any_frame=False, stream=stream)
        expected = [float(t) for t in expected_s]  # list indexing: cheaper per frame than numpy scalars
        n, total = 0, len(expected)
        try:
            for frame in container.decode(stream):
                if frame.pts is None:
                    raise SourceError(
                        f"decoded frame without a presentation timestamp after {n} frames",
                        path=str(path),
                        episode=episode,
                    )
                t = frame.pts * tb
                if n == 0 and t < first - tolerance_s:
                    continue  # lead-in from the keyframe before the episode
                if n == total:
                    if t < span_end_s - tolerance_s:
                        raise SourceError(
                            f"the video has a frame at {t:.6f} s inside the episode's span after its "
                            f"{total} recorded frames (frame count disagrees with the parquet rows)",
                            path=str(path),
                            episode=episode,
                        )
                    return
                if abs(t - expected[n]) > tolerance_s:
                    raise SourceError(
                        f"frame {n}: the video frame is at {t:.6f} s but the dataset's timestamp says "
                        f"{expected[n]:.6f} s (tolerance_s={tolerance_s}); the video and the parquet "
                        "disagree (missing or extra frames?)",
                        path=str(path),
                        episode=episode,
                    )
                yield to_rgb(frame)
                n += 1
        except av.error.FFmpegError as exc:
            raise SourceError(f"decode failed after {n} frames: {exc}", path=str(path), episode=episode) from None
        if n < total:
            raise SourceError(
                f"the video ends after {n} of the episode's {total} frames (truncated video?)",
                path=str(path),
                episode=episode,
            )
    finally:
        container.close()
