"""``build --out DIR`` never deletes a file it did not write, one build at a time holds DIR, and a
rebuild says truthfully what DIR holds and what differs."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO, pipeline_dict
from tests.fixtures.videos import write_video
from uniskill_data.build import run_build
from uniskill_data.build_outdir import OutDirLock
from uniskill_data.config import load_pipeline
from uniskill_data.errors import BuildError


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("clips")
    for i in range(3):
        write_video(root / f"c{i}.mp4", 30, fps=20, size=(32, 48))
    return root


def cfg_for(root, **pairs):
    return load_pipeline(data=pipeline_dict(root, frames={"size": 32}, shards={"max_bytes": 1024},
                                            pairs={"per_episode": 2, **pairs}))


def build(root, out, overwrite=False, **pairs):
    return run_build(cfg_for(root, **pairs), out, workers=1, progress=False, overwrite=overwrite)


def files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def foreign_webdataset(d):
    """A WebDataset folder someone else made: tars under shards/, no manifest of ours."""
    (d / "shards").mkdir(parents=True)
    (d / "shards" / "train-000000.tar").write_bytes(b"their shard" * 100)
    (d / "shards" / "train-000001.tar").write_bytes(b"their other shard" * 100)
    (d / "README").write_text("their data")
    return files(d)


def test_a_foreign_directory_is_refused_and_untouched(clips, tmp_path):
    out = tmp_path / "theirs"
    before = foreign_webdataset(out)
    with pytest.raises(BuildError, match=r"(?s)not empty .*README.* holds no uniskill-data build.*--overwrite"):
        build(clips, out)
    assert files(out) == before


def test_overwrite_builds_beside_foreign_files_and_deletes_none(clips, tmp_path):
    out = tmp_path / "theirs"
    before = foreign_webdataset(out)
    m = build(clips, out, overwrite=True)
    assert m.totals.episodes == 3 and (out / "manifest.json").exists()
    after = files(out)
    assert {k: after[k] for k in before} == before
    # A later --overwrite of our own build again deletes only what we wrote.
    build(clips, out, overwrite=True, per_episode=3)
    assert {k: files(out)[k] for k in before} == before


def test_overwrite_never_replaces_a_foreign_file_at_one_of_our_paths(clips, tmp_path):
    out = tmp_path / "theirs"
    (out / "shards").mkdir(parents=True)
    (out / "shards" / "shard-000000.tar").write_bytes(b"not ours")
    with pytest.raises(BuildError, match=r"shard-000000.tar is in the way"):
        build(clips, out, overwrite=True)
    assert (out / "shards" / "shard-000000.tar").read_bytes() == b"not ours"


def test_overwrite_never_clears_a_foreign_build_folder(clips, tmp_path):
    # A .build/ of someone else's holds none of our markers, so the folder is foreign; the
    # overwrite would have cleared it as ours (everything but our lock was deleted).
    out = tmp_path / "theirs"
    (out / ".build").mkdir(parents=True)
    (out / ".build" / "notes.txt").write_text("mine")
    with pytest.raises(BuildError, match=r"\.build is in the way"):
        build(clips, out, overwrite=True)
    assert (out / ".build" / "notes.txt").read_text() == "mine"


def test_resume_and_overwrite_keep_unknown_files_inside_our_build(clips, tmp_path):
    out = tmp_path / "ours"
    build(clips, out)
    (out / "shards" / "NOTES.txt").write_text("mine")
    (out / "extra.json").write_text("{}")
    (out / "manifest.json").unlink()  # as if killed before the manifest: a resume
    build(clips, out)
    build(clips, out, overwrite=True, per_episode=3)
    assert (out / "shards" / "NOTES.txt").read_text() == "mine" and (out / "extra.json").exists()


def test_out_that_is_a_file_is_refused(clips, tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(BuildError, match="is an existing file"):
        build(clips, tmp_path / "f")
    assert (tmp_path / "f").read_text() == "x"


def test_a_second_build_into_a_locked_dir_fails_at_once_and_deletes_nothing(clips, tmp_path):
    out = tmp_path / "busy"
    build(clips, out)
    (out / "manifest.json").unlink()
    inflight = out / "shards" / "shard-000009.tar.tmp"  # the first build's shard being written
    inflight.write_bytes(b"half a shard")
    before = files(out)
    with OutDirLock(out):
        t0 = time.monotonic()
        with pytest.raises(BuildError, match=r"another build is writing into .*busy.*\.build/lock"):
            build(clips, out)
        assert time.monotonic() - t0 < 30  # no waiting on the lock
    assert files(out) == before
    assert build(clips, out).totals.episodes == 3  # released: the next build goes ahead


@pytest.mark.timeout(120)
def test_a_killed_holder_releases_the_lock(clips, tmp_path):
    out = tmp_path / "dead"
    out.mkdir()
    code = ("import sys, time; sys.path.insert(0, sys.argv[1]); from pathlib import Path; "
            "from uniskill_data.build_outdir import OutDirLock; l = OutDirLock(Path(sys.argv[2])).__enter__(); "
            "print('locked', flush=True); time.sleep(60)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(REPO), str(out)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    with pytest.raises(BuildError, match="another build"):
        build(clips, out)
    proc.kill()
    proc.wait()
    assert build(clips, out).totals.episodes == 3


def test_a_complete_build_with_another_pipeline_is_called_complete_and_says_what_differs(clips, tmp_path):
    out = tmp_path / "done"
    build(clips, out)
    with pytest.raises(BuildError) as err:
        build(clips, out, per_episode=3)
    msg = str(err.value)
    assert "holds a complete build" in msg and "partial" not in msg
    assert "pairs.per_episode: 2 -> 3" in msg and "inputs differ" not in msg and "version" not in msg


def test_a_partial_build_is_called_partial_and_changed_inputs_are_named(clips, tmp_path):
    root = tmp_path / "in"
    root.mkdir()
    for p in clips.iterdir():
        (root / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "part"
    build(root, out)
    (out / "manifest.json").unlink()  # killed before the manifest
    journal = out / ".build" / "journal.jsonl"
    journal.write_text(journal.read_text().splitlines()[0] + "\n")  # one shard done
    (root / "c9.mp4").write_bytes((root / "c0.mp4").read_bytes())
    with pytest.raises(BuildError) as err:
        build(root, out)
    msg = str(err.value)
    assert "holds a partial build (1 of 3 episodes done" in msg and "complete" not in msg
    assert "inputs differ (3 -> 4 episodes listed)" in msg and "pipeline keys" not in msg


def test_a_new_tool_version_is_named(clips, tmp_path, monkeypatch):
    out = tmp_path / "v"
    build(clips, out)
    monkeypatch.setattr("uniskill_data.build.__version__", "9.9.9")
    with pytest.raises(BuildError, match=r"holds a complete build .*tool version differs \(0\.1\.0 -> 9\.9\.9\)"):
        build(clips, out)


def test_a_stale_failure_report_goes_when_a_later_build_succeeds(clips, tmp_path):
    root = tmp_path / "in"
    root.mkdir()
    (root / "x.mp4").write_bytes(b"junk")
    out = tmp_path / "out"
    with pytest.raises(BuildError, match="every input failed"):
        build(root, out)
    assert json.loads((out / "report.json").read_text())[0]["path"].endswith("x.mp4")
    (root / "x.mp4").write_bytes((clips / "c0.mp4").read_bytes())
    assert build(root, out).totals.episodes == 1
    assert not (out / "report.json").exists()
