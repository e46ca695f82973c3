"""Filter defaults on the real videos of ../shared/data: what they keep, and the one clip that
repeats frames, checked against PyAV's own decoded pixels."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import shared_file
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard

ALL = {"exposure": {}, "frozen": {}, "static": {}, "scene_cut": {}, "duplicates": {}, "min_duration": {}}


def test_real_videos_keep_their_pairs_under_the_defaults(tmp_path):
    video, ssv2 = shared_file("video").parent / "video", shared_file("ssv2").parent / "ssv2"
    sources = [
        {"kind": "video_folder", "path": str(video), "embodiment": "human", "name": "prompts"},
        {"kind": "video_folder", "path": str(ssv2), "embodiment": "human", "name": "ssv2"},
    ]
    m = run_build(load_pipeline(data={"sources": sources, "filters": ALL}), tmp_path / "ds", workers=1, progress=False)
    assert m.report.skipped == []  # the human and the robot tissue clips are not duplicates
    for name, f in m.report.filters.items():
        assert f.kept_pairs >= 0.9 * f.candidate_pairs, (name, f)


@pytest.mark.timeout(300)
def test_frozen_frames_of_the_lerobot_clip_are_its_exact_repeats(tmp_path):
    """The G1 camera repeats every other frame from frame 81 (a 15 Hz camera in a 30 fps video):
    the filter marks exactly the frames PyAV decodes identical to the one before."""
    import av

    root = shared_file("lerobot/lerobot_v21_unitree_g1_ep29")
    video = next(root.glob("videos/*/*/*.mp4"))
    with av.open(str(video)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])]
    repeats = [i for i in range(1, len(frames)) if np.array_equal(frames[i], frames[i - 1])]
    src = [{"kind": "lerobot", "path": str(root), "embodiment": "g1"}]
    run_build(load_pipeline(data={"sources": src, "filters": {"frozen": {}}}), tmp_path / "ds", workers=1, progress=False)
    m, out = load_manifest(tmp_path / "ds")
    (ep,) = [ep for s in m.shards for ep in iter_shard(out / s.path, s.path)]
    assert ep.meta["filters"]["bad"] == repeats and len(repeats) > 40
