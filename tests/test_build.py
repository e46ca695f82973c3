"""End-to-end builds from index-coded videos: exact frames, determinism, bad input, atomicity."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, pipeline_dict
from tests.fixtures.frames import read_index
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import BuildError
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard
from uniskill_data.stages.transforms import decode_frame


def build(video_dir, out, workers=1, **sections):
    sections.setdefault("shards", {"max_bytes": 60_000})
    sections.setdefault("frames", {"size": 64})
    cfg = load_pipeline(data=pipeline_dict(video_dir["root"], **sections))
    return run_build(cfg, out, workers=workers, progress=False)


def episodes(out):
    m, root = load_manifest(out)
    return [ep for s in m.shards for ep in iter_shard(root / s.path, s.path)]


def tree(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def built(video_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("built") / "ds"
    return build(video_dir, out, pairs={"per_episode": 6}), out


def test_every_good_video_becomes_one_episode(built, video_dir):
    manifest, out = built
    eps = {ep.meta["episode_id"]: ep for ep in episodes(out)}
    assert sorted(eps) == sorted(video_dir["truth"])
    for eid, ts in video_dir["truth"].items():
        ep = eps[eid]
        assert ep.meta["num_frames"] == len(ts) == len(ep.frames)
        np.testing.assert_allclose(ep.meta["timestamps"], ts, atol=1e-9)
        assert ep.meta["embodiment"] == "human" and ep.meta["source"] == "video_folder"
    assert manifest.totals.episodes == 4 and manifest.totals.pairs == 24
    assert manifest.totals.frames == sum(len(t) for t in video_dir["truth"].values())


def test_stored_frames_are_the_source_frames(built):
    _, out = built
    for ep in episodes(out):
        for i in range(0, len(ep.frames), 7):
            assert read_index(decode_frame(ep.frames[i])) == ep.meta["source_indices"][i] == i
        for t, j in ep.meta["pairs"]:
            assert read_index(decode_frame(ep.frames[t])) == t and read_index(decode_frame(ep.frames[j])) == j


def test_k_seconds_in_range_for_ntsc_and_vfr(built):
    _, out = built
    for ep in episodes(out):
        ts = np.asarray(ep.meta["timestamps"])
        for t, j in ep.meta["pairs"]:
            assert 1.0 - 1e-6 <= ts[j] - ts[t] <= 2.0 + 1e-6, (ep.meta["episode_id"], t, j)


def test_fps_from_real_timestamps(built):
    _, out = built
    fps = {ep.meta["episode_id"]: ep.meta["fps"] for ep in episodes(out)}
    assert fps["ntsc.mp4"] == pytest.approx(30000 / 1001, rel=1e-4)
    assert fps["nested/deeper/slow.mkv"] == pytest.approx(12, rel=1e-4)


def test_bad_files_are_reported_and_skipped(built, video_dir):
    manifest, _ = built
    skipped = {Path(s.path).relative_to(video_dir["root"]).as_posix(): s.reason for s in manifest.report.skipped}
    assert sorted(skipped) == video_dir["bad"]
    assert skipped["bad/empty.webm"] == "file is empty"
    assert "not a readable video" in skipped["bad/notavideo.mp4"]
    assert skipped["bad/cut.webm"].startswith("truncated: the header declares 5.000 s")
    assert manifest.report.inputs == 8 and manifest.sources[0].skipped == 4


def test_manifest_contents(built, video_dir):
    manifest, out = built
    data = json.loads((out / "manifest.json").read_text())
    assert data["schema_version"] == 1 and data["tool"]["name"] == "uniskill-data"
    assert data["pipeline"]["pairs"]["per_episode"] == 6 and data["pipeline"]["frames"]["aspect"] == "squash"
    assert data["sources"][0]["path"] == str(video_dir["root"])
    assert len(manifest.shards) >= 2  # small max_bytes: several shards
    for s in manifest.shards:
        assert not s.path.startswith("/") and ".." not in s.path
        assert (out / s.path).stat().st_size == s.bytes
    assert sum(s.episodes for s in manifest.shards) == manifest.totals.episodes


def test_shards_are_standard_webdataset_tars(built):
    _, out = built
    m, _ = load_manifest(out)
    with tarfile.open(out / m.shards[0].path) as tar:
        names = tar.getnames()
    key = names[0].split(".")[0]
    assert names[0] == f"{key}.json" and names[1] == f"{key}.000000.jpg"
    assert all(n.split(".")[0].startswith("e") and "/" not in n for n in names)


def test_output_identical_for_any_worker_count(video_dir, tmp_path):
    one = build(video_dir, tmp_path / "w1", workers=1)
    two = build(video_dir, tmp_path / "w2", workers=2)
    assert one.model_dump() == two.model_dump()
    t1, t2 = tree(tmp_path / "w1"), tree(tmp_path / "w2")
    assert t1 == t2 and any(k.endswith(".tar") for k in t1)


def test_rerun_without_overwrite_is_a_no_op(video_dir, tmp_path):
    build(video_dir, tmp_path / "a")
    before = tree(tmp_path / "a")
    stamp = (tmp_path / "a" / "manifest.json").stat().st_mtime_ns
    build(video_dir, tmp_path / "a")
    assert tree(tmp_path / "a") == before
    assert (tmp_path / "a" / "manifest.json").stat().st_mtime_ns == stamp  # not even rewritten


def test_a_torn_journal_line_is_cut_and_the_build_resumes(video_dir, tmp_path):
    reference = build(video_dir, tmp_path / "ref")
    out = tmp_path / "torn"
    build(video_dir, out)
    journal = out / ".build" / "journal.jsonl"
    lines = journal.read_text().splitlines()
    assert len(lines) >= 3
    # A kill mid-append: line 2 half written, nothing after it; the manifest never came.
    journal.write_text("\n".join(lines[:1]) + "\n" + lines[1][: len(lines[1]) // 2])
    (out / "manifest.json").unlink()
    again = build(video_dir, out)
    assert again.model_dump() == reference.model_dump()
    assert all(json.loads(x) for x in journal.read_text().splitlines())  # readable to the end


def test_changed_pipeline_refuses_to_mix(video_dir, tmp_path):
    build(video_dir, tmp_path / "a")
    with pytest.raises(BuildError, match="differs from this one: pipeline keys differ"):
        build(video_dir, tmp_path / "a", pairs={"per_episode": 2})


def test_every_input_failed(tmp_path):
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "x.mp4").write_bytes(b"junk")
    cfg = load_pipeline(data=pipeline_dict(tmp_path / "in"))
    with pytest.raises(BuildError, match="(?s)every input failed.*x.mp4"):
        run_build(cfg, tmp_path / "out", workers=1, progress=False)
    assert not (tmp_path / "out" / "manifest.json").exists()
    assert json.loads((tmp_path / "out" / "report.json").read_text())[0]["path"].endswith("x.mp4")


def test_too_short_clip_is_skipped_with_reason(video_dir, tmp_path):
    from tests.fixtures.videos import write_video

    write_video(tmp_path / "in" / "short.mp4", 10, fps=30)
    write_video(tmp_path / "in" / "long.mp4", 60, fps=30)
    cfg = load_pipeline(data=pipeline_dict(tmp_path / "in"))
    m = run_build(cfg, tmp_path / "out", workers=1, progress=False)
    assert m.totals.episodes == 1
    assert "episode too short: 10 frames" in m.report.skipped[0].reason


KILL_SCRIPT = """
import sys, time
sys.path.insert(0, {repo!r})
from uniskill_data.config import load_pipeline
from uniskill_data.build import run_build
import uniskill_data.build_task as bt
orig = bt.EpisodeTask.__call__
def slow(self, unit, ref):
    time.sleep(0.4)  # give the test time to kill us mid-build
    return orig(self, unit, ref)
bt.EpisodeTask.__call__ = slow
cfg = load_pipeline(data={data!r})
run_build(cfg, {out!r}, workers=1, progress=False)
"""


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has exited; init reaps it


def test_killed_build_leaves_no_partial_files_and_resumes_identically(tmp_path):
    from tests.fixtures.videos import write_video

    for i in range(8):
        write_video(tmp_path / "in" / f"clip{i}.mp4", 40, fps=20)
    data = pipeline_dict(tmp_path / "in", shards={"max_bytes": 1024}, frames={"size": 32})
    reference = run_build(load_pipeline(data=data), tmp_path / "ref", workers=1, progress=False)
    out = tmp_path / "killed"
    script = KILL_SCRIPT.format(repo=str(REPO), data=data, out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", script])
    journal = out / ".build" / "journal.jsonl"
    deadline = time.time() + 60
    while time.time() < deadline and (not journal.exists() or len(journal.read_text().splitlines()) < 3):
        time.sleep(0.05)
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # Its worker processes leave with it (they were never told to stop: they watch their parent).
    deadline = time.time() + 20
    while time.time() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert workers and not any(_alive(p) for p in workers), f"workers {workers} outlived their killed build"
    # Nothing half-written is visible: no manifest, and every .tar is a complete journaled shard.
    assert not (out / "manifest.json").exists()
    lines = [json.loads(x) for x in journal.read_text().splitlines()]
    complete = {x["shard"]["path"] for x in lines}
    tars = {p.relative_to(out).as_posix() for p in (out / "shards").glob("*.tar")}
    assert tars == complete and len(tars) < reference.totals.episodes
    for rel in tars:
        with tarfile.open(out / rel) as tar:
            assert tar.getnames()[0].endswith(".json")
    # Resume: the result is byte-identical to the uninterrupted build.
    resumed = run_build(load_pipeline(data=data), out, workers=1, progress=False)
    assert resumed.model_dump() == reference.model_dump()
    tk, tr = tree(out), tree(tmp_path / "ref")
    assert {k: v for k, v in tk.items() if not k.startswith(".build")} == {
        k: v for k, v in tr.items() if not k.startswith(".build")
    }
