"""Splits and held-out prompts: whole episodes per split by a stable hash, zero overlap and zero
held-out ids in any split, read through a DataLoader at 1 and 2 workers."""

from __future__ import annotations

import pytest
from torch.utils.data import DataLoader

from tests.fixtures.videos import write_video
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.curation.splits import HoldoutConfig, SplitsConfig, assign_split, group_key, holdout_reason
from uniskill_data.errors import UniskillError
from uniskill_data.loader import PairDataset, collate_pairs
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard

SPLITS = {"val": 0.3, "test": 0.2}
HOLD = {"episodes": ["main/clip_00[01].mp4", "other/*7.mp4"]}


def clips(root, name, n):
    for i in range(n):
        write_video(root / name / f"clip_{i:03d}.mp4", 40, fps=30, size=(48, 64))
    return {"kind": "video_folder", "path": str(root / name), "embodiment": "human", "name": name}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("split_clips")
    return root, clips(root, "main", 16), clips(root, "other", 8)


def build(sources, out, **extra):
    cfg = load_pipeline(
        data={"sources": sources, "frames": {"size": 32}, "pairs": {"per_episode": 3}, "shards": {"max_bytes": 20_000}, **extra}
    )
    return run_build(cfg, out, workers=1, progress=False)


@pytest.fixture(scope="module")
def built(data, tmp_path_factory):
    _, main, other = data
    out = tmp_path_factory.mktemp("splits") / "ds"
    return build([main, other], out, splits=SPLITS, holdout=HOLD), out


def ids(out, split, workers):
    ds = PairDataset(out, mode="random", split=split, seed=1)
    loader = DataLoader(ds, batch_size=4, num_workers=workers, collate_fn=collate_pairs)
    got = [(s, e) for b in loader for s, e in zip(b["source"], b["episode_id"])]
    assert len(got) == len(ds)
    return set(got)


@pytest.mark.timeout(240)
@pytest.mark.parametrize("workers", [1, 2])
def test_splits_do_not_overlap_and_hold_no_held_out_episode(built, workers):
    manifest, out = built
    held = {(e.source, e.episode) for e in manifest.report.holdout}
    assert held == {("main", "clip_000.mp4"), ("main", "clip_001.mp4"), ("other", "clip_007.mp4")}
    by_split = {s: ids(out, s, workers) for s in ("train", "val", "test")}
    episodes = {(ep.meta["source"], ep.meta["episode_id"]) for sh in manifest.shards
                for ep in iter_shard(out / sh.path, sh.path)}
    assert all(by_split.values())  # 21 episodes at 30/20/50%: each split has some
    for a in by_split:
        assert not by_split[a] & held
        for b in by_split:
            if a < b:
                assert not by_split[a] & by_split[b]
    assert set().union(*by_split.values()) == episodes and not episodes & held
    assert manifest.report.skipped == []  # held out is not a failure


def test_a_split_does_not_move_when_data_is_added(data, built, tmp_path):
    root, main, _ = data
    _, out = built
    alone = build([main], tmp_path / "alone", splits=SPLITS, holdout=HOLD)
    def splits_of(m, o):
        return {(ep.meta["source"], ep.meta["episode_id"]): ep.meta["split"] for sh in m.shards
                for ep in iter_shard(o / sh.path, sh.path)}
    full = splits_of(*load_manifest(out))
    small = splits_of(alone, tmp_path / "alone")
    assert small and all(full[k] == v for k, v in small.items())


def test_group_by_keeps_a_group_in_one_split():
    cfg = SplitsConfig(val=0.5, group_by="subject")
    got = {assign_split("h2o", group_key(f"ep{i}", {"subject": f"s{i % 3}"}, cfg), cfg) for i in range(0, 30, 3)}
    assert len(got) == 1  # every episode of subject s0
    with pytest.raises(KeyError, match="splits.group_by: this episode has no extra field 'subject'"):
        group_key("ep", {"lab": "x"}, cfg)


def test_holdout_by_language_regex():
    cfg = HoldoutConfig(language=[r"pull .* tissue"])
    assert holdout_reason("s", "e", "Pull out the tissue".lower(), cfg).startswith("held out (holdout.language")
    assert holdout_reason("s", "e", ["open the drawer"], cfg) is None


def test_split_on_an_old_manifest_is_refused_clearly(built, tmp_path):
    import json
    import shutil

    _, out = built
    old = tmp_path / "old"
    shutil.copytree(out, old)
    m = json.loads((old / "manifest.json").read_text())
    for s in m["shards"]:
        s.pop("composition")
    (old / "manifest.json").write_text(json.dumps(m))
    PairDataset(old)  # still readable
    with pytest.raises(UniskillError, match="no per-shard composition .* rebuild it"):
        PairDataset(old, split="train")
