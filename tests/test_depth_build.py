"""Depth wired through the whole build: cold counts, a warm rebuild with zero forward passes,
depth in the loader, in validate and in the Rerun recording."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from tests.conftest import pipeline_dict
from tests.test_depth_stage import save_tiny_checkpoint
from uniskill_data import PairDataset
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.transforms import decode_frame
from uniskill_data.validate import validate_dataset

RES = 28


@pytest.fixture(scope="module")
def depth_build(video_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("depthbuild")
    model = save_tiny_checkpoint(tmp / "model")
    data = pipeline_dict(
        video_dir["root"],
        pairs={"per_episode": 3},
        frames={"size": 32},
        depth={"model": str(model), "resolution": RES, "batch_size": 16, "device": "cpu", "threads": 1},
    )
    cfg = load_pipeline(data=data)
    cold = run_build(cfg, tmp / "cold", workers=2, progress=False, depth_cache=tmp / "cache")
    return cfg, tmp, cold


def stored(out):
    m, root = load_manifest(out)
    return [ep for s in m.shards for ep in iter_shard(root / s.path)]


def test_cold_build_infers_each_unique_frame_once(depth_build):
    _, tmp, cold = depth_build
    eps = stored(tmp / "cold")
    unique = {hashlib.sha256(decode_frame(b).tobytes()).digest() for ep in eps for b in ep.frames}
    d = cold.report.depth
    assert d["frames"] == cold.totals.frames == sum(len(ep.frames) for ep in eps)
    assert d["computed"] == len(unique) and d["cache_hits"] == d["frames"] - len(unique)
    for ep in eps:
        assert len(ep.per_frame["depth.png"]) == len(ep.frames)
    assert cold.sources[0].skipped == 4 and len(cold.report.skipped) == 4  # read-ahead counts each once
    stats = cold.sources[0].extra["depth"]
    assert stats["raw_min"] <= stats["raw_max"]


def test_warm_rebuild_runs_zero_forward_passes_and_matches(depth_build):
    cfg, tmp, cold = depth_build
    warm = run_build(cfg, tmp / "warm", workers=1, progress=False, depth_cache=tmp / "cache")
    assert warm.report.depth == {"frames": cold.totals.frames, "computed": 0, "cache_hits": cold.totals.frames}
    a, b = stored(tmp / "cold"), stored(tmp / "warm")
    assert [ep.per_frame["depth.png"] for ep in a] == [ep.per_frame["depth.png"] for ep in b]
    assert [s.sha256 for s in warm.shards] == [s.sha256 for s in cold.shards]


def test_loader_yields_depth_and_validate_decodes_it(depth_build):
    _, tmp, _ = depth_build
    assert validate_dataset(tmp / "cold").ok
    item = next(iter(PairDataset(tmp / "cold")))
    for k in ("depth_t", "depth_tk"):
        d = item[k].numpy()
        assert d.shape == (32, 32) and d.dtype == np.float32 and 0.0 <= d.min() and d.max() <= 1.0
    assert item["depth_t"].max() == pytest.approx(1.0)  # min-max normalised per frame


def test_inspect_shows_depth_beside_rgb(depth_build):
    from rerun.chunk import RrdReader

    from uniskill_data.viz.rerun_export import export

    _, tmp, _ = depth_build
    export(tmp / "cold", tmp / "d.rrd", limit=1)
    paths = {c.entity_path for c in RrdReader(tmp / "d.rrd").stream()}
    assert "/episodes/video_folder/0/depth" in paths and "/episodes/video_folder/0/frame" in paths


def test_shards_do_not_depend_on_the_depth_batch(depth_build, video_dir):
    """Which frames share a forward pass depends on the batch size, on what the cache holds and
    on where a resume starts; the stored depth must not. (Batched passes gave every frame
    different bytes between batch sizes 1 and 8 here.)"""
    cfg, tmp, cold = depth_build
    for bs in (1, 8):
        data = cfg.resolved()
        data["depth"]["batch_size"] = bs
        m = run_build(load_pipeline(data=data), tmp / f"bs{bs}", workers=1, progress=False,
                      depth_cache=tmp / f"cache-bs{bs}")  # cold: every frame through the model
        assert m.report.depth["computed"] == cold.report.depth["computed"]
        assert [s.sha256 for s in m.shards] == [s.sha256 for s in cold.shards], bs
        a, b = m.model_dump(), cold.model_dump()
        # The manifest differs only in the key that was changed.
        assert a["pipeline"]["depth"].pop("batch_size") == bs
        b["pipeline"]["depth"].pop("batch_size")
        assert a == b
