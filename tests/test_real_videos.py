"""Real files made by others (../shared/data): what real encoders do that fixtures rarely do."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import shared_file
from uniskill_data.sources.video_folder import VideoFolderOptions, VideoFolderSource


def open_one(path):
    src = VideoFolderSource(VideoFolderOptions(kind="video_folder", path=str(path), embodiment="human"))
    (ref,) = list(src.list_episodes())
    return src.open_episode(ref)


def test_held_last_frame_and_edit_list_preroll():
    ep = open_one(shared_file("video/uniskill_prompt_human_pull_tissue.mp4"))
    # 170 packets, 9 of them pre-roll before the edit list: 161 frames are presented.
    assert ep.num_frames == 161
    frames = list(ep.iter_frames())
    assert len(frames) == 161 and frames[0].shape == (368, 640, 3)
    assert ep.fps == pytest.approx(15.0)  # not the container's 14.82 average
    d = np.diff(ep.timestamps)
    assert np.median(d) == pytest.approx(1 / 15, rel=1e-3)
    assert d.max() < 0.25  # the last frame's long hold is after its timestamp, not in between


def test_robot_prompt_video():
    ep = open_one(shared_file("video/uniskill_prompt_robot_pull_tissue.mp4"))
    assert ep.num_frames == 161 and ep.fps == pytest.approx(15.0)
    assert ep.timestamps[-1] == pytest.approx(160 / 15, rel=1e-6)


def test_ssv2_vp8_odd_width_through_video_folder():
    ep = open_one(shared_file("ssv2/ssv2_121896_with_sam_masks_vp8.webm"))
    assert ep.num_frames == 132 and ep.fps == pytest.approx(12.0)
    assert ep.extra["codec"] == "vp8" and (ep.extra["width"], ep.extra["height"]) == (427, 240)
    frames = list(ep.iter_frames())
    assert frames[-1].shape == (240, 427, 3)
