"""Video I/O with PyAV: container timestamps without decoding, and one sequential decode pass.

Shared by every source that reads video files (video_folder, ssv2, droid, lerobot, ...).

Frames come out as a player shows them: the stream's display matrix (rotation side data, how
phones store portrait video) is applied to every frame. Given a ``SizePlan`` the decoder also
scales each frame with libswscale on its way from YUV to RGB, so a 720p frame never exists as
full-size RGB when 256x256 is wanted: 5x cheaper than ``cv2.resize(INTER_AREA)`` on the RGB
frame, and closer to a float reference (each plane area-averaged in 4:4:4, see ``RGBFrames`` and
bench/build_throughput.py).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from uniskill_data.config import DEFAULT_MAX_PIXELS
from uniskill_data.episode import Episode, SizePlan, fps_from_timestamps
from uniskill_data.image_files import check_pixels
from uniskill_data.errors import SourceError

# libswscale flags (SWS_* from libswscale/swscale.h): area averaging when shrinking (no
# aliasing), bicubic when enlarging; accurate rounding, and chroma interpolated to the output
# size (full_chroma_int) rather than to the luma grid first. Without full_chroma_int the area
# result is 2-3 dB below cv2's INTER_AREA on the RGB frame (against a float reference), with it
# 6-9 dB above. PyAV's ``reformat`` passes ``interpolation`` to sws_getContext as the flags, so
# the OR of several works; the result is bit-identical to ``ffmpeg -vf scale=W:H:flags=...``.
_SWS_BICUBIC, _SWS_AREA, _SWS_FULL_CHR_H_INT, _SWS_ACCURATE_RND = 0x4, 0x20, 0x2000, 0x40000
SHRINK_FLAGS = _SWS_AREA | _SWS_FULL_CHR_H_INT | _SWS_ACCURATE_RND  # ffmpeg: area+full_chroma_int+accurate_rnd
ENLARGE_FLAGS = _SWS_BICUBIC | _SWS_FULL_CHR_H_INT | _SWS_ACCURATE_RND
MAX_PROBE_DECODE = 64  # packets fed to the decoder to find the first frame's rotation


def quarter_turns(display_rotation: float) -> int:
    """Counterclockwise quarter turns (for ``np.rot90``) that show a frame upright, from its
    display matrix angle (FFmpeg's ``av_display_rotation_get``, degrees counterclockwise, which
    PyAV gives as ``frame.rotation``). Like FFmpeg's autorotate, an angle more than a degree off
    a right angle is not applied."""
    turns = round(display_rotation / 90.0)
    if abs(display_rotation - 90.0 * turns) > 1.0:
        return 0
    return turns % 4


def clockwise_degrees(display_rotation: float) -> int:
    """What a player does to the decoded picture: 0, 90, 180 or 270 degrees clockwise."""
    return (4 - quarter_turns(display_rotation)) % 4 * 90


# Shrinking 8-bit 4:2:0 / 4:2:2 video goes through 4:4:4 at the target size: libswscale area-averages
# the Y, U and V planes each to the output grid (what the float reference does), then converts
# 4:4:4 to RGB unscaled. Against the one-step area + full_chroma_int + accurate_rnd conversion
# that costs ~30% less scaling CPU (the build's largest cost after decoding, see README
# Performance) for 0.4-1 dB less PSNR, still 2-6 dB above cv2's INTER_AREA on the RGB frame.
# The j (full-range) formats keep their range through the 4:4:4 step.
TWO_STEP_FLAGS = _SWS_AREA  # ffmpeg: scale=W:H:flags=area,format=yuv444p,scale=flags=area
FULL_CHROMA = {"yuv420p": "yuv444p", "yuv422p": "yuv444p", "yuvj420p": "yuvj444p", "yuvj422p": "yuvj444p"}


class RGBFrames:
    """``av.VideoFrame`` -> upright RGB uint8, scaled by libswscale when a plan asks.

    Rotation is applied to the displayed geometry first: the plan sees the frame as a player
    shows it (a portrait phone video is taller than wide), the decoder scales the coded picture
    to the matching size, and the small result is turned with ``np.rot90`` (exact, cheap).

    ``left_half``: the frame is side-by-side stereo and only its left view (the left
    ``width // 2`` columns, as DROID's reader cuts it) is wanted; the plan sees that view. When
    the view shrinks at least 2x across and the width is even, the whole frame is area-scaled to
    twice the planned width and cut: the seam falls on an output pixel boundary, so no right-view pixel is averaged
    into the left view (tests/test_decoder_scaling.py checks the seam columns against a float
    reference of the view alone).

    One instance serves one decode pass: its reformatters keep their libswscale contexts
    (``sws_getCachedContext``) instead of building one per frame."""

    def __init__(self, resize_to: SizePlan | None = None, left_half: bool = False):
        self.resize_to = resize_to
        self.left_half = left_half
        self._sws: tuple | None = None  # (reformatter to 4:4:4 or RGB, reformatter 4:4:4 -> RGB)

    def _reformat(self, frame, w: int, h: int) -> np.ndarray:
        if self._sws is None:
            from av.video.reformatter import VideoReformatter

            self._sws = (VideoReformatter(), VideoReformatter())
        first, second = self._sws
        if w * h >= frame.width * frame.height:
            return first.reformat(frame, w, h, "rgb24", interpolation=ENLARGE_FLAGS).to_ndarray()
        mid = FULL_CHROMA.get(frame.format.name)
        if mid is None:
            return first.reformat(frame, w, h, "rgb24", interpolation=SHRINK_FLAGS).to_ndarray()
        yuv = first.reformat(frame, w, h, mid, interpolation=TWO_STEP_FLAGS)
        return second.reformat(yuv, format="rgb24", interpolation=TWO_STEP_FLAGS).to_ndarray()

    def __call__(self, frame) -> np.ndarray:
        turns = quarter_turns(frame.rotation)
        if self.left_half and (turns or frame.width % 2):
            # Not seen in DROID (even widths, no display matrix): cut the upright full-size frame;
            # the caller's transform resizes the view.
            rgb = frame.to_ndarray(format="rgb24")
            rgb = np.rot90(rgb, turns) if turns else rgb
            return np.ascontiguousarray(rgb[:, : rgb.shape[1] // 2])
        ch, cw = frame.height, frame.width // 2 if self.left_half else frame.width
        dh, dw = (cw, ch) if turns % 2 else (ch, cw)
        th, tw = self.resize_to(dh, dw) if self.resize_to is not None else (dh, dw)
        if (th, tw) == (dh, dw) or (self.left_half and (th > dh or 2 * tw > dw)):
            # Below a 2x horizontal shrink libswscale's area filter reaches across the stereo
            # seam (measured: a bright right view lifts the last column): cut at full size, and
            # the caller's transform resizes the view.
            rgb = frame.to_ndarray(format="rgb24")
        else:
            h, w = (tw, th) if turns % 2 else (th, tw)  # the coded picture's target size
            rgb = self._reformat(frame, 2 * w if self.left_half else w, h)
        if self.left_half:
            return np.ascontiguousarray(rgb[:, : rgb.shape[1] // 2])
        return np.ascontiguousarray(np.rot90(rgb, turns)) if turns else rgb


@dataclass(frozen=True)
class VideoTiming:
    timestamps: np.ndarray  # seconds from the first frame, presentation order
    pts: np.ndarray  # raw presentation timestamps in time_base units
    fps: float
    codec: str
    width: int  # as displayed (after rotation)
    height: int
    rotation: int = 0  # degrees clockwise a player turns the decoded picture (display matrix)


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
    if container.streams.video[0].codec_context is None:  # a cut header: no codec, no size
        container.close()
        raise SourceError("the video stream has no codec FFmpeg can open (truncated or corrupt header?)",
                          path=str(path), episode=episode)
    return container


def probe_timestamps(path: str | Path, *, episode: str | None = None, stream_index: int = 0) -> VideoTiming:
    """Presentation timestamps of every frame, from a demux pass (reads packets; decodes only the
    first frame, for its display matrix)."""
    import av

    path = Path(path)
    container = _open(path, episode)
    try:
        stream = container.streams.video[stream_index]
        tb = stream.time_base or Fraction(1, 1)
        pts = []
        display_rotation = None
        try:
            for packet in container.demux(stream):
                if display_rotation is None and len(pts) < MAX_PROBE_DECODE:
                    # The display matrix is stream side data that PyAV 15 exposes only on decoded
                    # frames: decode until the first frame comes out (one keyframe, a few ms).
                    try:
                        for frame in packet.decode():
                            display_rotation = frame.rotation
                            break
                    except av.error.FFmpegError as exc:
                        raise SourceError(f"the first frame does not decode: {exc}", path=str(path),
                                          episode=episode) from None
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
        rotation = clockwise_degrees(display_rotation or 0.0)
        w, h = stream.codec_context.width, stream.codec_context.height
        return VideoTiming(
            timestamps=ts,
            pts=pts_arr,
            fps=fps,
            codec=stream.codec_context.name,
            width=h if rotation in (90, 270) else w,
            height=w if rotation in (90, 270) else h,
            rotation=rotation,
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
                  max_pixels: int = DEFAULT_MAX_PIXELS, pts: np.ndarray | None = None,
                  resize_to: SizePlan | None = None, left_half: bool = False) -> Iterator[np.ndarray]:
    """Every frame as upright RGB uint8 (H, W, 3), in presentation order, in one sequential pass;
    scaled in the decoder to ``resize_to``'s size when given. A stream declaring more than
    ``max_pixels`` per frame is refused before decoding. ``left_half``: only the left view of
    side-by-side stereo (``RGBFrames``).

    ``pts`` (``probe_timestamps``' sorted presentation timestamps): every decoded frame must come
    out at its place in that order. The decoder reorders B-frames itself, but a stream without
    B-frames whose pts go back is output in decode order, so its frames would be paired with
    the wrong times (a player shows them by pts): that is refused, not re-sorted."""
    import av

    path = Path(path)
    container = _open(path, episode)
    to_rgb = RGBFrames(resize_to, left_half)
    try:
        stream = container.streams.video[stream_index]
        check_pixels(stream.codec_context.width, stream.codec_context.height, max_pixels, path=str(path), episode=episode)
        stream.thread_type = "AUTO"  # frame + slice threads inside the decoder
        # Build workers get a share of the cores (engines/worker_init.py); 0 = FFmpeg's one per core.
        stream.codec_context.thread_count = int(os.environ.get("UNISKILL_DECODE_THREADS", "0"))
        n = 0
        try:
            for frame in container.decode(stream):
                if pts is not None and n < len(pts) and frame.pts is not None and frame.pts != pts[n]:
                    raise SourceError(
                        f"decoded frame {n} has pts {frame.pts} where presentation order puts pts {int(pts[n])}: "
                        "the stream's timestamps go back without B-frame reordering", path=str(path), episode=episode)
                yield to_rgb(frame)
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
    pass (and scaled in the decoder when the consumer gives a size). ``extra`` is added to the
    codec, the displayed size and the rotation the probe found."""
    path = Path(path)
    timing = probe_timestamps(path, episode=id)
    return Episode(
        id=id,
        source=source,
        embodiment=embodiment,
        camera=camera,
        fps=timing.fps,
        timestamps=timing.timestamps,
        frames=lambda: decode_frames(path, episode=id, pts=timing.pts),
        scaled_frames=lambda plan: decode_frames(path, episode=id, pts=timing.pts, resize_to=plan),
        path=str(path),
        language=language,
        extra={"codec": timing.codec, "width": timing.width, "height": timing.height, "rotation": timing.rotation,
               **(extra or {})},
    )
