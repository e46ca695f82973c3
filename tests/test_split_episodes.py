"""``scene_cut: {split_episodes: true}`` on a real clip with cuts (the human and the robot tissue
prompts of ../shared/data, then a short SSv2 shot, concatenated): each shot long enough becomes
its own episode with its own pairs, the short one is reported, and the build is byte-identical
at 1 and 2 workers."""

from __future__ import annotations

import pytest

from tests.conftest import shared_file
from tests.fixtures.real_cut import first_frames, write_concat
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.loader import PairDataset
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard

A, B, C = 45, 45, 8  # frames per shot; the last (0.53 s) is too short for a pair 1-2 s apart


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    human = shared_file("video/uniskill_prompt_human_pull_tissue.mp4")
    robot = shared_file("video/uniskill_prompt_robot_pull_tissue.mp4")
    ssv2 = shared_file("ssv2/ssv2_121896_with_sam_masks_vp8.webm")
    root = tmp_path_factory.mktemp("cutclip")
    cuts = write_concat(root / "clips" / "tissue.mp4", [first_frames(human, A), first_frames(robot, B), first_frames(ssv2, C)])
    assert cuts == [A, A + B]
    return root / "clips"


def pipeline(folder, split=True, **extra):
    return load_pipeline(data={
        "sources": [{"kind": "video_folder", "path": str(folder), "embodiment": "human", "name": "cut"}],
        "filters": {"scene_cut": {"split_episodes": split}}, "frames": {"size": 64}, "pairs": {"per_episode": 12}, **extra,
    })


def episodes(out):
    m, root = load_manifest(out)
    return m, [ep for s in m.shards for ep in iter_shard(root / s.path)]


@pytest.fixture(scope="module")
def built(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("split") / "ds"
    run_build(pipeline(clip), out, workers=1, progress=False)
    return out


def test_each_shot_is_an_episode_with_its_own_pairs(built):
    m, eps = episodes(built)
    assert [ep.meta["episode_id"] for ep in eps] == ["tissue.mp4#seg0", "tissue.mp4#seg1"]
    assert [ep.meta["segment"]["frames"] for ep in eps] == [[0, A], [A, A + B]]
    for ep, n in zip(eps, (A, B)):
        assert len(ep.frames) == n == ep.meta["num_frames"] == len(ep.meta["timestamps"]) and ep.meta["filters"]["cuts"] == []
        pairs = ep.meta["pairs"]
        assert len(pairs) == 12 and all(0 <= t < j < n for t, j in pairs)
        assert all(1 - 1e-6 <= ep.meta["timestamps"][j] - ep.meta["timestamps"][t] <= 2 + 1e-6 for t, j in pairs)
    # The second shot's frames are the clip's frames A.., not the first shot's again.
    assert eps[1].frames[0] != eps[0].frames[-1]
    assert m.sources[0].episodes == 2 and m.totals.pairs == 24
    (skip,) = m.report.skipped
    assert skip.episode == "tissue.mp4#seg2" and skip.reason.startswith("filtered (scene_cut): shot 2 (frames 90-97 of 98)")
    assert m.report.filters["cut"].episodes == {"scene_cut": 1}


def test_the_loader_redraws_inside_each_shot(built):
    ds = PairDataset(built, mode="random", seed=1)
    shot = {"tissue.mp4#seg0": (0, A), "tissue.mp4#seg1": (A, A + B)}  # in the clip's frame numbers
    for epoch in range(3):
        ds.set_epoch(epoch)
        for item in ds:
            lo, hi = shot[item["episode_id"]]
            assert lo <= item["t"] < item["t"] + item["k_frames"] < hi


def test_without_split_the_clip_is_one_episode_with_its_cuts(clip, tmp_path):
    run_build(pipeline(clip, split=False), tmp_path / "one", workers=1, progress=False)
    _, eps = episodes(tmp_path / "one")
    assert [ep.meta["episode_id"] for ep in eps] == ["tissue.mp4"] and eps[0].meta["filters"]["cuts"] == [A, A + B]


@pytest.mark.timeout(240)
def test_split_build_is_byte_identical_at_two_workers(clip, built, tmp_path):
    run_build(pipeline(clip), tmp_path / "two", workers=2, progress=False)
    for rel in ["manifest.json"] + [p.relative_to(built).as_posix() for p in sorted((built / "shards").glob("*.tar"))]:
        assert (built / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes(), rel


@pytest.mark.timeout(240)
def test_a_shard_closes_only_between_episodes_so_a_resume_loses_no_shot(clip, tmp_path):
    import json
    import shutil

    folder = tmp_path / "two"
    folder.mkdir()
    for name in ("a.mp4", "b.mp4"):
        shutil.copy(clip / "tissue.mp4", folder / name)
    cfg = pipeline(folder, shards={"max_bytes": 1024})  # far less than one shot
    full = run_build(cfg, tmp_path / "full", workers=1, progress=False)
    # Every shard is full after its first shot, yet closes only after the episode's last one.
    assert [s.episodes for s in full.shards] == [2, 2]
    # Resume after the first journaled shard, as after a kill: the same bytes as the full build.
    part = tmp_path / "part"
    shutil.copytree(tmp_path / "full", part)
    journal = part / ".build" / "journal.jsonl"
    first = journal.read_text().splitlines()[0]
    assert json.loads(first)["next_unit"] == 1
    journal.write_text(first + "\n")
    (part / "manifest.json").unlink()
    (part / "shards" / "shard-000001.tar").unlink()
    run_build(cfg, part, workers=1, progress=False)
    for rel in ["manifest.json", "shards/shard-000000.tar", "shards/shard-000001.tar"]:
        assert (part / rel).read_bytes() == (tmp_path / "full" / rel).read_bytes(), rel


@pytest.mark.timeout(600)
def test_split_episodes_with_write_rejects_give_each_shot_its_own_reject_indices(clip, tmp_path):
    """The example rejects a shot carries index its own stored frames (they were the whole
    episode's, and inspect read past the shot's end); inspect logs them without error."""
    from uniskill_data.cli import main

    out = tmp_path / "ds"
    run_build(pipeline(clip, filters={"scene_cut": {"split_episodes": True}, "write_rejects": True}), out,
              workers=1, progress=False)
    _, eps = episodes(out)
    for ep in eps:
        n = len(ep.frames)
        for reason, items in (ep.meta["filters"].get("rejects") or {}).items():
            for x in items:
                assert all(0 <= v < n for v in ([x] if isinstance(x, int) else x)), (ep.meta["episode_id"], reason, x)
    assert main(["-q", "inspect", str(out), "--save", str(tmp_path / "v.rrd")]) == 0
