"""PairDataset: exact frames, fixed vs random modes, and a split with no duplicates and no loss."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from tests.conftest import pipeline_dict
from tests.fixtures.frames import read_index
from uniskill_data import PairDataset
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import UniskillError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.fixtures.videos import write_video

    root = tmp_path_factory.mktemp("loader")
    for i in range(10):  # 10 clips of 2-3 s at various rates -> 10 shards, more than 4 workers x 2 ranks
        write_video(root / "in" / f"clip{i:02d}.mp4", 40 + 3 * i, fps=[20, 15, 30000 / 1001][i % 3], size=(48, 64))
    data = pipeline_dict(root / "in", pairs={"per_episode": 4}, frames={"size": 64}, shards={"max_bytes": 1024})
    m = run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    assert len(m.shards) == 10
    return root / "ds", m


def key(item):
    return (item["episode_id"], int(item["t"]), int(item["k_frames"]))


def built_pairs(m, out):
    from uniskill_data.shards.reader import iter_shard

    return Counter(
        (ep.meta["episode_id"], t, j - t) for s in m.shards for ep in iter_shard(out / s.path) for t, j in ep.meta["pairs"]
    )


def test_item_fields_and_exact_frames(dataset):
    out, m = dataset
    items = list(PairDataset(out, mode="fixed"))
    assert len(items) == m.totals.pairs == 40
    for it in items:
        assert it["frame_t"].dtype == torch.uint8 and it["frame_t"].shape == (64, 64, 3)
        assert read_index(it["frame_t"].numpy()) == it["t"]
        assert read_index(it["frame_tk"].numpy()) == it["t"] + it["k_frames"]
        assert 1.0 - 1e-6 <= it["k_seconds"] <= 2.0 + 1e-6
        assert it["source"] == "video_folder" and it["embodiment"] == "human" and it["camera"] == "default"


def test_fixed_mode_yields_every_built_pair_once(dataset):
    out, m = dataset
    got = Counter(key(it) for it in PairDataset(out, mode="fixed"))
    assert got == built_pairs(m, out)


@pytest.mark.parametrize("reach", [64, 2], ids=["stripes", "ranges"])  # 10 shards: 2 gives shard ranges
@pytest.mark.parametrize("workers", [1, 2, 3, 4])
@pytest.mark.parametrize("world", [1, 2])
def test_split_over_workers_and_ranks_no_duplicates_nothing_lost(dataset, workers, world, reach):
    out, m = dataset
    seen = Counter()
    for rank in range(world):
        ds = PairDataset(out, mode="fixed", rank=rank, world_size=world, shuffle_buffer=8, max_open_shards=reach)
        loader = DataLoader(ds, batch_size=None, num_workers=workers if workers > 1 else 0)
        seen.update(key(it) for it in loader)
    assert seen == built_pairs(m, out)


def test_shuffle_is_seeded(dataset):
    out, _ = dataset
    a = [key(x) for x in PairDataset(out, seed=1, shuffle_buffer=16)]
    b = [key(x) for x in PairDataset(out, seed=1, shuffle_buffer=16)]
    c = [key(x) for x in PairDataset(out, seed=2, shuffle_buffer=16)]
    assert a == b and a != c and sorted(a) == sorted(c)
    unshuffled = [key(x) for x in PairDataset(out, shuffle=False)]
    assert unshuffled != a and sorted(unshuffled) == sorted(a)


def test_random_mode_redraws_k_each_epoch(dataset):
    out, m = dataset
    ds = PairDataset(out, mode="random", seed=0)
    epochs = []
    for e in range(2):
        ds.set_epoch(e)
        items = list(ds)
        assert len(items) == m.totals.pairs
        for it in items:
            assert 1.0 - 1e-6 <= it["k_seconds"] <= 2.0 + 1e-6
            assert read_index(it["frame_tk"].numpy()) == it["t"] + it["k_frames"]
        epochs.append(sorted(key(it) for it in items))
    assert epochs[0] != epochs[1]
    assert set(epochs[0]) != set(built_pairs(m, out))


def test_random_mode_with_other_k_range(dataset):
    out, _ = dataset
    items = list(PairDataset(out, mode="random", k_seconds=(0.3, 0.5)))
    ks = np.array([it["k_seconds"] for it in items])
    assert len(items) and ks.min() >= 0.3 - 1e-6 and ks.max() <= 0.5 + 1e-6


def test_bad_arguments(dataset, tmp_path):
    out, _ = dataset
    with pytest.raises(UniskillError, match="mode must be"):
        PairDataset(out, mode="sometimes")
    with pytest.raises(UniskillError, match="no manifest"):
        PairDataset(tmp_path)
    with pytest.raises(UniskillError, match="balance must be 'drop', 'pad' or 'none'"):
        PairDataset(out, balance="even")
    with pytest.raises(UniskillError, match="k_seconds must satisfy 0 < min"):
        PairDataset(out, mode="random", k_seconds=0)


def test_random_mode_uses_each_sources_own_k(tmp_path):
    """Per-source k overrides and k_frames reach the random-mode redraw."""
    from tests.fixtures.videos import write_video

    write_video(tmp_path / "a" / "short.mp4", 24, fps=20, size=(48, 64))  # 1.15 s: too short for 1-2 s
    write_video(tmp_path / "b" / "clip.mp4", 60, fps=20, size=(48, 64))
    data = {
        "sources": [
            {"kind": "video_folder", "name": "fast", "path": str(tmp_path / "a"), "embodiment": "human",
             "pairs": {"k_seconds": [0.2, 0.4]}},
            {"kind": "video_folder", "name": "fixed", "path": str(tmp_path / "b"), "embodiment": "robot",
             "pairs": {"k_frames": 20}},
        ],
        "pairs": {"per_episode": 5},
        "frames": {"size": 32},
    }
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False)
    items = list(PairDataset(tmp_path / "ds", mode="random", seed=3))
    by_source = {}
    for it in items:
        by_source.setdefault(it["source"], []).append(it)
    assert len(by_source["fast"]) == 5 and len(by_source["fixed"]) == 5
    assert all(0.2 - 1e-6 <= it["k_seconds"] <= 0.4 + 1e-6 for it in by_source["fast"])
    assert all(it["k_frames"] == 20 for it in by_source["fixed"])
    assert len({it["t"] for it in by_source["fixed"]}) > 1  # anchors are redrawn


def test_rank_outside_world_is_an_error(dataset):
    out, _ = dataset
    with pytest.raises(UniskillError, match="rank 1 is outside world_size 1"):
        PairDataset(out, rank=1)
    assert PairDataset(out, rank=1, world_size=2).rank == 1
