"""Rotated videos come out as a player shows them, and before the resize.

The clips carry real rotation metadata (an MP4 display matrix, as phones write for portrait
video), written by the FFmpeg CLI. The reference is the FFmpeg CLI decoding the same file to raw
RGB: it applies the display matrix (autorotate) as players do, and shares no code with ours.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from uniskill_data.config import FramesConfig, PairsConfig
from uniskill_data.stages.encode import EncodeEpisode
from uniskill_data.stages.transforms import FrameTransform, decode_frame
from uniskill_data.video import probe_timestamps, video_episode

pytestmark = pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="needs the ffmpeg CLI as the player reference")

W, H, FRAMES = 160, 90, 12  # a landscape coded picture (16:9), like a phone's sensor


def ffmpeg(*args: str) -> bytes:
    return subprocess.run(["ffmpeg", "-v", "error", "-y", *args], check=True, capture_output=True, timeout=60).stdout


@pytest.fixture(scope="module")
def clips(tmp_path_factory) -> dict[int, Path]:
    """One clip per MP4 ``rotate`` tag, the same stream copied under each display matrix."""
    root = tmp_path_factory.mktemp("rotated")
    base = root / "base.mp4"
    # testsrc2 has no symmetry: any wrong turn or mirror changes the pixels.
    ffmpeg("-f", "lavfi", "-i", f"testsrc2=size={W}x{H}:rate=12", "-frames:v", str(FRAMES), "-pix_fmt", "yuv420p",
           "-c:v", "libx264", "-g", "4", str(base))
    out = {0: base}
    for tag in (90, 180, 270):
        out[tag] = root / f"rotate{tag}.mp4"
        ffmpeg("-i", str(base), "-c", "copy", "-metadata:s:v:0", f"rotate={tag}", str(out[tag]))
    return out


def as_played(path: Path) -> np.ndarray:
    """What a player shows: the FFmpeg CLI's auto-rotated decode, as raw RGB frames."""
    raw = np.frombuffer(ffmpeg("-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"), np.uint8)
    return raw.reshape(FRAMES, -1, 3)  # rows x cols fixed below from our shape, bytes compared exactly


@pytest.mark.parametrize("tag", [0, 90, 180, 270])
def test_frames_are_what_a_player_shows(clips, tag):
    ep = video_episode(clips[tag], id="clip", source="s", embodiment="human")
    ours = np.stack(list(ep.iter_frames()))
    rotated = ep.extra["rotation"] in (90, 270)
    assert ours.shape[1:3] == ((W, H) if rotated else (H, W))
    assert (ep.extra["width"], ep.extra["height"]) == (ours.shape[2], ours.shape[1])
    np.testing.assert_array_equal(ours.reshape(FRAMES, -1, 3), as_played(clips[tag]))
    if tag:
        assert ep.extra["rotation"] != 0
        assert not np.array_equal(ours, np.stack(list(video_episode(clips[0], id="c", source="s",
                                                                    embodiment="human").iter_frames())))


def test_every_right_angle_is_recorded(clips):
    assert sorted(probe_timestamps(clips[t]).rotation for t in (0, 90, 180, 270)) == [0, 90, 180, 270]


@pytest.mark.parametrize("aspect", ["squash", "center_crop", "pad"])
@pytest.mark.parametrize("tag", [90, 270])
def test_resize_sees_the_displayed_geometry(clips, tag, aspect):
    """A portrait video is cropped, padded or squashed as a portrait picture: the stored frames
    match the player's upright frames resized by the (cv2) transform, within resampling error,
    and are far from what the unrotated picture would give."""
    size = 48
    ep = video_episode(clips[tag], id="clip", source="s", embodiment="human")
    encode = EncodeEpisode(FramesConfig(size=size, aspect=aspect, format="png"), PairsConfig(k_frames=2, per_episode=1))
    sample = encode(ep, "e00000000")
    stored = np.stack([decode_frame(b) for b in sample.frames]).astype(np.float64)
    transform = FrameTransform(size, aspect)
    played = as_played(clips[tag]).reshape(FRAMES, W, H, 3)
    want = np.stack([transform(f) for f in played]).astype(np.float64)
    sideways = np.stack([transform(np.ascontiguousarray(np.rot90(f))) for f in played]).astype(np.float64)
    err = np.abs(stored - want).mean()
    assert err < 3.0, err
    assert np.abs(stored - sideways).mean() > 5 * err
    assert sample.meta["extra"]["rotation"] == ep.extra["rotation"]
