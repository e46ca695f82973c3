"""Curation inside the build's structure: a duplicate is decided before depth (so its frames get
no depth computed), and the duplicate index a resume reads holds only episodes it has written."""

from __future__ import annotations

import hashlib

import pytest

from tests.fixtures.curation import write_clips
from tests.test_depth_stage import save_tiny_checkpoint
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.depth_cache import DepthCache
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.filters.duplicates import DuplicateIndex
from uniskill_data.stages.filters.config import DuplicatesFilter
from uniskill_data.stages.transforms import decode_frame


@pytest.mark.timeout(480)  # 27-55 s on the 2-core machine; it hit 240 s at a load average of 100
def test_a_duplicate_gets_no_depth(tmp_path):
    clips = write_clips(tmp_path / "clips")
    sources = [{"kind": "video_folder", "path": str(clips[n].parent), "embodiment": "human", "name": n} for n in ("moving", "copy")]
    cfg = load_pipeline(data={
        "sources": sources, "filters": {"duplicates": {}}, "frames": {"size": 32}, "pairs": {"per_episode": 4},
        "depth": {"model": str(save_tiny_checkpoint(tmp_path / "model")), "resolution": 28, "batch_size": 16,
                  "device": "cpu", "threads": 1},
    })
    m = run_build(cfg, tmp_path / "ds", workers=1, progress=False, depth_cache=tmp_path / "cache")
    assert [e.source for e in m.report.skipped] == ["copy"]
    _, root = load_manifest(tmp_path / "ds")
    eps = [ep for s in m.shards for ep in iter_shard(root / s.path)]
    unique = {hashlib.sha256(decode_frame(b).tobytes()).digest() for ep in eps for b in ep.frames}
    # The cache holds one entry per frame depth ran on: the copy's (other pixels, lossy) would add
    # its own 90 when the duplicate is decided after depth.
    with DepthCache(tmp_path / "cache") as cache:
        assert cache.info().entries == len(unique)
    assert m.report.depth["computed"] == len(unique) and m.report.depth["frames"] == m.totals.frames
    # The report's depth table: each source's range, and the build's depth counts.
    from uniskill_data.report import write_report
    from uniskill_data.report.page import _fmt

    page = write_report(tmp_path / "ds", tmp_path / "r.html").read_text()
    d = m.sources[0].extra["depth"]
    assert f'<td>moving</td><td class="n">{_fmt(float(d["raw_min"]))}</td><td class="n">{_fmt(float(d["raw_max"]))}</td>' in page
    assert f"frames {m.totals.frames:,}, computed {len(unique):,}" in page


def test_the_journaled_duplicate_index_holds_only_written_units():
    idx = DuplicateIndex(DuplicatesFilter())
    assert idx.check("s", "a", ["0" * 16], unit=0) is None
    assert idx.check("s", "b", ["f" * 16], unit=3) is None
    assert [e[1] for e in idx.state(before=3)] == ["a"]
    # A resume from that line re-checks unit 3 against units 0-2 only: not a duplicate of itself.
    resumed = DuplicateIndex(idx.cfg, idx.state(before=3))
    assert resumed.check("s", "b", ["f" * 16], unit=3) is None
    assert "near-duplicate of s/a" in resumed.check("s", "c", ["0" * 16], unit=4)
    # A journal line of an older build ([source, id, hashes]) still loads.
    assert "s/a" in DuplicateIndex(idx.cfg, [["s", "a", ["0" * 16]]]).check("s", "x", ["0" * 16], unit=9)
