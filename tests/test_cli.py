"""The command line end to end: build, validate (and corruption), info, inspect -> .rrd."""

from __future__ import annotations

import json

import pytest

from tests.conftest import REPO
from uniskill_data.cli import main


@pytest.fixture(scope="module")
def cli_dataset(video_dir, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    pipe = tmp / "p.yaml"
    pipe.write_text(
        f"sources:\n  - {{kind: video_folder, name: clips, path: {video_dir['root']}, embodiment: human}}\n"
        "pairs: {per_episode: 3}\nframes: {size: 48}\nshards: {max_bytes: 50000}\n"
    )
    out = tmp / "ds"
    assert main(["build", str(pipe), "--out", str(out), "--workers", "2", "--no-progress", "--set", "pairs.seed=5"]) == 0
    return out


def test_build_summary_and_info_json(cli_dataset, capsys):
    assert main(["info", str(cli_dataset), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["seed"] == 5 and data["totals"]["episodes"] == 4 and data["sources"][0]["name"] == "clips"
    assert main(["info", str(cli_dataset), "--plot", str(cli_dataset.parent / "s.png")]) == 0
    out = capsys.readouterr().out
    assert "4 episodes, 12 pairs" in out and "skipped 4 of 8 inputs" in out
    assert (cli_dataset.parent / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_validate_ok_then_catches_a_corrupted_byte(cli_dataset, tmp_path, capsys):
    import shutil

    assert main(["validate", str(cli_dataset)]) == 0
    assert "ok:" in capsys.readouterr().out
    bad = tmp_path / "bad"
    shutil.copytree(cli_dataset, bad)
    shard = sorted((bad / "shards").glob("*.tar"))[1]
    data = bytearray(shard.read_bytes())
    data[2000] ^= 0xFF  # inside the first JPEG of the first sample
    shard.write_bytes(bytes(data))
    assert main(["validate", str(bad)]) == 1
    err = capsys.readouterr().err
    assert f"shard shards/{shard.name}: sha256" in err
    assert f"shard shards/{shard.name}: sample e0000000" in err or f"shards/{shard.name}" in err


def test_validate_names_a_frame_that_does_not_decode(cli_dataset, tmp_path, capsys):
    import io
    import shutil
    import tarfile

    bad = tmp_path / "bad2"
    shutil.copytree(cli_dataset, bad)
    shard = sorted((bad / "shards").glob("*.tar"))[0]
    with tarfile.open(shard) as tar:
        members = [(m, tar.extractfile(m).read()) for m in tar.getmembers()]
    with tarfile.open(shard, "w", format=tarfile.GNU_FORMAT) as tar:
        for m, blob in members:
            if m.name.endswith(".000003.jpg"):
                blob = b"\xff\xd8 this is no longer a jpeg"
                m.size = len(blob)
            tar.addfile(m, io.BytesIO(blob))
    assert main(["validate", str(bad)]) == 1
    err = capsys.readouterr().err
    key = members[0][0].name.split(".")[0]
    assert f"shard shards/{shard.name}: sample {key}: frame 3 does not decode" in err


def test_inspect_writes_a_recording_rerun_can_read(cli_dataset, tmp_path, capsys):
    from rerun.chunk import RrdReader

    rrd = tmp_path / "x.rrd"
    assert main(["inspect", str(cli_dataset), "--save", str(rrd), "--limit", "2"]) == 0
    assert "logged 2 episodes and 6 pairs" in capsys.readouterr().out
    chunks = list(RrdReader(rrd).stream())
    paths = {c.entity_path for c in chunks}
    for p in ("/dataset/manifest", "/episodes/clips/0/frame", "/episodes/clips/0/info", "/episodes/clips/1/frame",
              "/pairs/clips/0/frame_t", "/pairs/clips/0/frame_tk", "/pairs/clips/0/k_seconds", "/pairs/clips/0/info"):
        assert p in paths, p
    assert "/episodes/clips/2/frame" not in paths
    frame_rows = sum(c.num_rows for c in chunks if c.entity_path == "/episodes/clips/0/frame")
    first = json.loads(json.dumps(sorted(paths)))
    assert frame_rows > 0 and first
    timelines = {t for c in chunks if c.entity_path == "/episodes/clips/0/frame" for t in c.timeline_names}
    assert {"frame", "time"} <= timelines
    pair_timelines = {t for c in chunks if c.entity_path == "/pairs/clips/0/k_seconds" for t in c.timeline_names}
    assert "pair" in pair_timelines


def test_inspect_needs_a_sink(cli_dataset, capsys):
    assert main(["inspect", str(cli_dataset)]) == 2
    assert "needs --save" in capsys.readouterr().err


def test_bad_pipeline_key_exits_2_naming_it(tmp_path, capsys):
    p = tmp_path / "p.yaml"
    p.write_text("sources: [{kind: video_folder, path: x, embodiment: h}]\npairs: {per_episod: 1}\n")
    assert main(["build", str(p), "--out", str(tmp_path / "o")]) == 2
    assert "pairs.per_episod: unknown key" in capsys.readouterr().err


def test_console_script_builds_with_parallel_workers(video_dir, tmp_path):
    """The installed command, as a user runs it: spawned workers must not re-run the CLI."""
    import subprocess

    exe = REPO / ".venv" / "bin" / "uniskill-data"
    if not exe.exists():
        pytest.skip(".venv not set up by make")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True).stdout
    for cmd in ("build", "validate", "info", "inspect", "cache", "robosuite-demos", "robosuite-replay"):
        assert cmd in out
    pipe = tmp_path / "p.yaml"
    pipe.write_text(f"sources: [{{kind: video_folder, path: {video_dir['root']}, embodiment: human}}]\nframes: {{size: 32}}\n")
    res = subprocess.run([str(exe), "build", str(pipe), "--out", str(tmp_path / "ds"), "--workers", "2"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "4 episodes" in res.stdout
    assert subprocess.run([str(exe), "validate", str(tmp_path / "ds")], capture_output=True).returncode == 0
