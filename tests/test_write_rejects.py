"""``filters.write_rejects``: thumbnails of rejected frames and pairs in ``DIR/rejects/``, indexed
in the manifest, capped per source and reason, the same at any worker count, never in a shard.
Checked against the fixture's truth (tests/fixtures/curation.py: where the cut is, which frames
repeat) and against the stored frames themselves."""

from __future__ import annotations

import tarfile

import cv2
import numpy as np
import pytest

from tests.fixtures.curation import CUT, FROZEN
from tests.test_filters import built, clips, pipeline, stored  # noqa: F401 (module fixtures)
from uniskill_data.build import run_build
from uniskill_data.curation.rejects import PER_REASON
from uniskill_data.stages.filters.rejects import REJECT_THUMB
from uniskill_data.stages.transforms import decode_frame


def test_rejects_are_indexed_per_reason_and_match_their_frames(built):
    manifest, out = built
    rej = {s: {r: [e.model_dump() for e in es] for r, es in by.items()} for s, by in manifest.report.rejects.items()}
    assert set(rej) == {"cut", "frozen", "dark", "static", "copy"}
    assert set(rej["cut"]) == {"scene_cut"} and set(rej["frozen"]) == {"frozen"}
    assert set(rej["dark"]) == {"exposure"} and set(rej["static"]) == {"static"} and set(rej["copy"]) == {"duplicates"}
    assert all(t < CUT <= j for e in rej["cut"]["scene_cut"] for t, j in [e["frames"]])
    assert all(e["frames"][0] in FROZEN for e in rej["frozen"]["frozen"])
    eps = stored(out)
    for e in rej["cut"]["scene_cut"]:
        img = cv2.imread(str(out / e["file"]))
        assert img.shape == (REJECT_THUMB, 2 * REJECT_THUMB + 2, 3)
        # Each half is its stored frame (BGR on disk), up to JPEG error.
        for half, i in zip((img[:, :REJECT_THUMB], img[:, REJECT_THUMB + 2 :]), e["frames"]):
            ref = cv2.resize(decode_frame(eps["cut"].frames[i])[..., ::-1], (REJECT_THUMB, REJECT_THUMB))
            assert np.abs(half.astype(int) - ref.astype(int)).mean() < 6
    files = sorted(p.relative_to(out).as_posix() for p in (out / "rejects").rglob("*.jpg"))
    assert files == sorted(e["file"] for by in rej.values() for es in by.values() for e in es)
    assert (out / "rejects" / "index.json").exists()
    for shard in (out / "shards").glob("*.tar"):
        with tarfile.open(shard) as tar:
            assert not any("reject" in n or n.endswith("-0.jpg") for n in tar.getnames())


def test_rejects_are_capped_per_source_and_reason(clips, tmp_path):  # noqa: F811
    # Four copies of the cut clip in one source: 3 examples each, at most PER_REASON kept.
    import shutil

    src = tmp_path / "many"
    src.mkdir()
    for i in range(4):
        shutil.copy(clips / "cut" / "cut.mp4", src / f"cut{i}.mp4")
    cfg = pipeline(clips, filters={"scene_cut": {}, "write_rejects": True})
    cfg = cfg.model_copy(update={"sources": [cfg.sources[1].model_copy(update={"path": str(src)})]})
    m = run_build(cfg, tmp_path / "ds", workers=1, progress=False)
    entries = m.report.rejects["cut"]["scene_cut"]
    assert len(entries) == PER_REASON
    assert [e.episode for e in entries] == ["cut0.mp4"] * 3 + ["cut1.mp4"] * 3 + ["cut2.mp4"] * 2


@pytest.mark.timeout(240)
def test_rejects_are_the_same_at_two_workers(clips, built, tmp_path):  # noqa: F811
    _, one = built
    run_build(pipeline(clips), tmp_path / "two", workers=2, progress=False)
    a = sorted(p.relative_to(one) for p in (one / "rejects").rglob("*"))
    assert a == sorted(p.relative_to(tmp_path / "two") for p in (tmp_path / "two" / "rejects").rglob("*"))
    for rel in a:
        if (one / rel).is_file():
            assert (one / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes(), rel


def test_overwrite_removes_our_rejects_and_nothing_else(clips, tmp_path):  # noqa: F811
    cfg = pipeline(clips, filters={"scene_cut": {}, "write_rejects": True})
    out = tmp_path / "ds"
    run_build(cfg, out, workers=1, progress=False)
    theirs = out / "rejects" / "cut" / "scene_cut" / "holiday.jpg"
    theirs.write_bytes(b"not ours")
    m = run_build(pipeline(clips, filters={"static": {}}), out, workers=1, progress=False, overwrite=True)
    assert m.report.rejects is None
    assert [p.relative_to(out).as_posix() for p in (out / "rejects").rglob("*") if p.is_file()] == [
        "rejects/cut/scene_cut/holiday.jpg"
    ]
