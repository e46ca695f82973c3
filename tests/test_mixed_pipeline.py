"""One pipeline reading every format at once builds into one manifest with per-source counts."""

from __future__ import annotations

from tests.fixtures.formats import fixture_kinds, fixture_module
from tests.fixtures.frames import read_index
from tests.fixtures.videos import write_video
from uniskill_data import PairDataset
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.validate import validate_dataset


def test_every_format_in_one_manifest(tmp_path):
    kinds = fixture_kinds()
    assert {"ssv2", "h2o", "droid", "bridge", "libero", "lerobot", "rosbag"} <= set(kinds)
    sources, expected = [], {}
    for kind in kinds:
        written = fixture_module(kind).write_fixture(tmp_path / kind, frames=14)
        options = dict(written["options"], name=f"mix_{kind}")
        sources.append(options)
        expected[options["name"]] = written["episodes"]
    write_video(tmp_path / "videos" / "clip.mp4", 30, fps=30)
    sources.append({"kind": "video_folder", "name": "mix_video_folder", "path": str(tmp_path / "videos"), "embodiment": "human"})
    expected["mix_video_folder"] = {"clip.mp4": {}}

    cfg = load_pipeline(data={"sources": sources, "pairs": {"k_seconds": [0.2, 0.5], "per_episode": 2}, "frames": {"size": 32}})
    manifest = run_build(cfg, tmp_path / "ds", workers=2, progress=False)

    by_name = {s.name: s for s in manifest.sources}
    assert list(by_name) == [s["name"] for s in sources]
    for name, episodes in expected.items():
        assert by_name[name].episodes == len(episodes), (name, manifest.report.skipped)
        assert by_name[name].pairs == 2 * len(episodes)
    assert manifest.totals.episodes == sum(len(e) for e in expected.values())
    assert validate_dataset(tmp_path / "ds").ok

    seen_sources = set()
    for item in PairDataset(tmp_path / "ds", mode="fixed"):
        seen_sources.add(item["source"])
        assert 0.2 - 1e-6 <= item["k_seconds"] <= 0.5 + 1e-6
        # Frames carry their own index: frame_tk really is k_frames after frame_t.
        got = read_index(item["frame_tk"].numpy()) - read_index(item["frame_t"].numpy())
        assert got == item["k_frames"], (item["source"], item["episode_id"], item["camera"])
    assert seen_sources == set(expected)
