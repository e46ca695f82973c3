"""Curation filters on real H.264 clips: each filter finds what its clip holds (the cut frame,
the repeated frames, the dark, static, short and copied clips), counts it under its reason per
source, and no rejected pair is ever drawn, at build time or by the loader's random redraw."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fixtures.curation import CUT, FROZEN, N, candidate_pairs, write_clips
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError
from uniskill_data.loader import PairDataset
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard

ALL = {"exposure": {}, "frozen": {}, "static": {}, "scene_cut": {}, "duplicates": {}, "min_duration": {}, "write_rejects": True}
NAMES = ["moving", "cut", "frozen", "dark", "static", "short", "copy"]


def pipeline(root, filters=ALL, **extra):
    sources = [{"kind": "video_folder", "path": str(root / n), "embodiment": "human", "name": n} for n in NAMES]
    return load_pipeline(
        data={"sources": sources, "filters": filters, "frames": {"size": 64}, "pairs": {"per_episode": 40}, **extra}
    )


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips")
    write_clips(root)
    return root


@pytest.fixture(scope="module")
def built(clips, tmp_path_factory):
    out = tmp_path_factory.mktemp("filtered") / "ds"
    return run_build(pipeline(clips), out, workers=1, progress=False), out


def stored(out):
    m, root = load_manifest(out)
    return {ep.meta["source"]: ep for s in m.shards for ep in iter_shard(root / s.path, s.path)}


def test_each_filter_reports_its_reason_and_count(built):
    manifest, _ = built
    f = {k: v.model_dump() for k, v in manifest.report.filters.items()}
    every = len(candidate_pairs())
    crossing = sum(1 for t, j in candidate_pairs() if t < CUT <= j)
    touching = sum(1 for t, j in candidate_pairs() if t in FROZEN or j in FROZEN)
    assert f["moving"] == {"frames": {}, "pairs": {}, "episodes": {}, "candidate_pairs": every, "kept_pairs": every}
    assert f["cut"]["pairs"] == {"scene_cut": crossing} and f["cut"]["kept_pairs"] == every - crossing
    assert f["frozen"]["frames"] == {"frozen": len(FROZEN)}
    assert f["frozen"]["pairs"] == {"frozen": touching}
    assert f["dark"]["episodes"] == {"exposure": 1}
    assert f["static"]["episodes"] == {"static": 1}
    assert f["short"]["episodes"] == {"min_duration": 1}
    assert f["copy"]["episodes"] == {"duplicates": 1}
    reasons = {e.source: e.reason for e in manifest.report.skipped}
    assert "near-duplicate of moving/moving.mp4" in reasons["copy"]
    assert reasons["dark"].startswith("filtered (exposure): every one of its")
    assert set(reasons) == {"dark", "static", "short", "copy"}


def test_stored_signals_and_built_pairs(built):
    _, out = built
    eps = stored(out)
    assert eps["cut"].meta["filters"]["cuts"] == [CUT]
    assert eps["frozen"].meta["filters"]["bad"] == list(FROZEN)
    assert eps["moving"].meta["filters"]["cuts"] == [] and eps["moving"].meta["filters"]["bad"] == []
    for t, j in eps["cut"].meta["pairs"]:
        assert not (t < CUT <= j)
    for t, j in eps["frozen"].meta["pairs"]:
        assert t not in FROZEN and j not in FROZEN
    assert eps["frozen"].arrays["thumbs"].shape == (N, 16, 16)
    rejects = eps["cut"].meta["filters"]["rejects"]["scene_cut"]
    assert rejects and all(t < CUT <= j for t, j in rejects)
    assert eps["frozen"].meta["filters"]["rejects"]["frozen"][0] in FROZEN


def test_random_loading_never_yields_a_rejected_pair(built):
    _, out = built
    seen = {"cut": 0, "frozen": 0}
    for epoch in range(4):
        ds = PairDataset(out, mode="random", seed=3)
        ds.set_epoch(epoch)
        for item in ds:
            t, j = item["t"], item["t"] + item["k_frames"]
            if item["source"] == "cut":
                assert not (t < CUT <= j), (t, j)
            if item["source"] == "frozen":
                assert t not in FROZEN and j not in FROZEN, (t, j)
            seen[item["source"]] = seen.get(item["source"], 0) + 1
    assert seen["cut"] == seen["frozen"] == 4 * 40


def test_without_filters_the_same_draws_do_cross_the_cut(clips, tmp_path):
    """The check above can fail: unfiltered, the law draws pairs across the cut."""
    manifest = run_build(pipeline(clips, filters=None), tmp_path / "plain", workers=1, progress=False)
    assert manifest.report.filters is None
    pairs = stored(tmp_path / "plain")["cut"].meta["pairs"]
    assert any(t < CUT <= j for t, j in pairs)


@pytest.mark.timeout(240)
def test_filtered_build_is_byte_identical_across_workers(clips, built, tmp_path):
    _, one = built
    run_build(pipeline(clips), tmp_path / "two", workers=2, progress=False)
    for rel in ["manifest.json"] + [p.relative_to(one).as_posix() for p in sorted((one / "shards").glob("*.tar"))]:
        assert (one / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes(), rel


def test_a_bad_filter_key_is_named(clips):
    with pytest.raises(ConfigError, match=r"filters.static.min_motoin: unknown key"):
        pipeline(clips, filters={"static": {"min_motoin": 2}})
    with pytest.raises(ConfigError, match=r"filters.exposure"):
        pipeline(clips, filters={"exposure": {"min_luma": 200, "max_luma": 100}})
