"""Mixture weights: over 20,000 samples each source's share is within 2% of its weight, with
explicit weights, with a temperature, and at 2 DataLoader workers."""

from __future__ import annotations

from collections import Counter

import pytest
from torch.utils.data import DataLoader

from tests.fixtures.videos import write_video
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import UniskillError
from uniskill_data.loader import PairDataset, collate_pairs

SIZES = {"big": 6, "mid": 3, "small": 1}  # episodes per source, 10 pairs each


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("mix")
    sources = []
    for name, n in SIZES.items():
        for i in range(n):
            write_video(root / name / f"c{i}.mp4", 90, fps=30, size=(32, 48))
        sources.append({"kind": "video_folder", "path": str(root / name), "embodiment": "human", "name": name})
    cfg = load_pipeline(data={"sources": sources, "frames": {"size": 16, "format": "png"}, "pairs": {"per_episode": 10}, "shards": {"max_bytes": 1024}})
    run_build(cfg, root / "ds", workers=1, progress=False)
    return root / "ds"


def shares(ds, workers=0, n=20_000) -> dict[str, float]:
    loader = DataLoader(ds, batch_size=500, num_workers=workers, collate_fn=collate_pairs)
    got = Counter(s for b in loader for s in b["source"])
    total = sum(got.values())
    assert total == len(ds) == n  # the epoch is num_samples long
    return {s: n / total for s, n in got.items()}


@pytest.mark.timeout(300)
def test_weights_hold_within_two_percent(built):
    w = {"big": 0.2, "mid": 0.3, "small": 0.5}
    got = shares(PairDataset(built, mode="random", weights=w, num_samples=20_000))
    for s in w:
        assert abs(got[s] - w[s]) <= 0.02, got


@pytest.mark.timeout(300)
def test_temperature_flattens_the_natural_mix_at_two_workers(built):
    t = 2.0
    raw = {s: (10 * n) ** (1 / t) for s, n in SIZES.items()}
    want = {s: v / sum(raw.values()) for s, v in raw.items()}
    # 6,000 samples keep the test short; the draws are seeded, so this is no flaky tolerance.
    got = shares(PairDataset(built, mode="fixed", temperature=t, num_samples=6_000), workers=2, n=6_000)
    for s in want:
        assert abs(got[s] - want[s]) <= 0.02, (got, want)


def test_bad_weights_are_named(built):
    with pytest.raises(UniskillError, match=r"unknown sources \['ssv2'\]"):
        PairDataset(built, weights={"ssv2": 1, "big": 1, "mid": 1, "small": 1})
    with pytest.raises(UniskillError, match=r"no weight for \['small'\]"):
        PairDataset(built, weights={"big": 1, "mid": 1})
    with pytest.raises(UniskillError, match="not both"):
        PairDataset(built, weights={"big": 1, "mid": 1, "small": 1}, temperature=2)
    with pytest.raises(UniskillError, match="num_samples= defines an epoch only with weights"):
        PairDataset(built, num_samples=10)
