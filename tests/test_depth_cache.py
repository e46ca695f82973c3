"""The depth cache: content addressing, atomic writes under SIGKILL, parallel writers, info and
prune, and the `uniskill-data cache` command."""

from __future__ import annotations

import argparse
import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from uniskill_data.cli import cache as cache_cli
from uniskill_data.depth_cache import (
    CACHE_FILE,
    CachedDepth,
    CacheSpace,
    DepthCache,
    DepthCacheError,
    default_cache_dir,
    frame_key,
)

REPO = Path(__file__).resolve().parents[1]
SPACE = CacheSpace(model="f" * 32, resolution=518, variant="bilinear-minmax-v1/png16/fp32")

# Entry i is a pure function of i, so a reader can check every byte of what a writer left. The
# writer is a bare process (numpy and the cache module only) that spends its time inside SQLite
# writes, where a kill is most likely to land mid-transaction or mid-checkpoint.
WRITER = """
import hashlib, sys
from uniskill_data.depth_cache import CachedDepth, CacheSpace, DepthCache

def entry(i):
    key = hashlib.blake2b(str(i).encode(), digest_size=16).digest()
    return key, CachedDepth(hashlib.blake2b(str(i % 16).encode()).digest() * 64, -i, i, 0.5)

cache_dir, start, stop, per_txn = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
space = CacheSpace(model="f" * 32, resolution=518, variant="bilinear-minmax-v1/png16/fp32")
with DepthCache(cache_dir) as cache:
    for lo in range(start, stop, per_txn):
        cache.put_many(space, [entry(i) for i in range(lo, min(lo + per_txn, stop))])
        print(min(lo + per_txn, stop), flush=True)
"""


def key_of(i: int) -> bytes:
    return hashlib.blake2b(str(i).encode(), digest_size=16).digest()


def entry(i: int) -> tuple[bytes, CachedDepth]:  # the same as the writer's
    return key_of(i), CachedDepth(hashlib.blake2b(str(i % 16).encode()).digest() * 64, -i, i, 0.5)


def spawn_writer(cache_dir: Path, start: int, stop: int, per_txn: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.Popen([sys.executable, "-c", WRITER, str(cache_dir), str(start), str(stop), str(per_txn)],
                            stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)


def check_every_entry(cache_dir: Path) -> int:
    """Every stored entry is a whole, correct one; returns how many there are."""
    db = sqlite3.connect(cache_dir / CACHE_FILE)
    assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    db.close()
    with DepthCache(cache_dir) as cache:
        rows = cache._query("SELECT frame, blob, raw_min, raw_max, mean, nbytes FROM depth").fetchall()
        for frame, blob, raw_min, raw_max, mean, nbytes in rows:
            i = int(raw_max)
            assert bytes(frame) == key_of(i) and nbytes == len(blob)
            assert CachedDepth(bytes(blob), raw_min, raw_max, mean) == entry(i)[1]
        for frame, *_ in rows[:: max(1, len(rows) // 50)]:  # and through the API
            assert cache.get(SPACE, bytes(frame)) == entry(int(_[2]))[1]
    return len(rows)


def test_get_put_and_key_parts(tmp_path):
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert frame_key(rgb) == frame_key(rgb.copy())
    assert frame_key(rgb) != frame_key(rgb.reshape(3, 2, 3))  # same bytes, other shape
    changed = rgb.copy()
    changed[0, 0, 0] += 1
    assert frame_key(rgb) != frame_key(changed)

    key, value = entry(7)
    with DepthCache(tmp_path) as cache:
        assert cache.get(SPACE, key) is None
        cache.put_many(SPACE, [(key, value)])
        assert cache.get(SPACE, key) == value
        for other in (CacheSpace("e" * 32, 518, SPACE.variant), CacheSpace(SPACE.model, 252, SPACE.variant),
                      CacheSpace(SPACE.model, 518, "bilinear-minmax-v1/png16/fp16")):
            assert cache.get(other, key) is None
        cache.put_many(SPACE, [(key, CachedDepth(b"other", 0, 1, 0))])  # first writer wins
        assert cache.get(SPACE, key) == value
    with DepthCache(tmp_path) as reopened:
        assert reopened.get(SPACE, key) == value


def test_a_killed_writer_leaves_no_corrupt_entry(tmp_path):
    per_txn, total = 100, 10_000_000
    rng = np.random.default_rng(0)
    n = 0
    for _round in range(3):  # kill, reopen, resume, kill again: at a random point each time
        proc = spawn_writer(tmp_path, n, total, per_txn)
        acknowledged = n
        while acknowledged < n + 1000:  # let it commit 10 transactions (and WAL checkpoints)
            line = proc.stdout.readline()
            assert line, "writer exited early"
            acknowledged = int(line)
        time.sleep(rng.uniform(0, 0.05))  # land anywhere in the next transactions
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
        n = check_every_entry(tmp_path)
        assert n >= acknowledged  # every acknowledged batch survived
        assert n % per_txn == 0 and n < total  # whole transactions only; the one in flight is all gone

    # The store still works after the kills.
    with DepthCache(tmp_path) as cache:
        cache.put_many(SPACE, [entry(total + 1)])
        assert cache.get(SPACE, entry(total + 1)[0]) == entry(total + 1)[1]
    assert check_every_entry(tmp_path) == n + 1


def test_parallel_writers_share_one_cache(tmp_path):
    writers = [spawn_writer(tmp_path, 0, 300, 10), spawn_writer(tmp_path, 150, 450, 7)]
    for w in writers:
        out, _ = w.communicate(timeout=120)
        assert w.returncode == 0, out
    assert check_every_entry(tmp_path) == 450


def test_info_and_prune(tmp_path):
    other = CacheSpace("0123abcd" + "0" * 24, 252, SPACE.variant)
    with DepthCache(tmp_path) as cache:
        cache.put_many(SPACE, [entry(i) for i in range(10)])
        cache.put_many(other, [entry(i) for i in range(10, 14)])
        info = cache.info()
        assert info.entries == 14 and info.path == str(tmp_path / CACHE_FILE)
        assert info.bytes == sum(len(entry(i)[1].blob) for i in range(14)) and info.file_bytes > 0
        assert [(s.model, s.resolution, s.entries) for s in info.spaces] == [
            (other.model, 252, 4), (SPACE.model, 518, 10)]

        with pytest.raises(DepthCacheError, match="needs a criterion"):
            cache.prune()
        assert cache.prune(model="0123", dry_run=True).removed == 4
        assert cache.info().entries == 14
        result = cache.prune(model="0123")
        assert (result.removed, result.remaining) == (4, 10)
        assert cache.get(other, entry(10)[0]) is None

        # Entries 0-4 were used long ago; 5-9 just now.
        cache._write(lambda db: db.execute("UPDATE depth SET used = ? WHERE raw_max < 5", (time.time() - 10 * 86400,)))
        assert cache.prune(older_than_s=5 * 86400).removed == 5
        assert cache.get(SPACE, entry(4)[0]) is None and cache.get(SPACE, entry(5)[0]) is not None

        # Least recently used go first under --max-size.
        cache.flush()
        cache._write(lambda db: db.execute("UPDATE depth SET used = raw_max"))
        keep = sum(len(entry(i)[1].blob) for i in (8, 9))
        assert cache.prune(max_bytes=keep).removed == 3
        assert [cache.get(SPACE, entry(i)[0]) is not None for i in (5, 6, 7, 8, 9)] == [False] * 3 + [True] * 2
        assert cache.prune(everything=True).remaining == 0
        assert cache.info().entries == 0


def run_cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="uniskill-data")
    cache_cli.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cache_command(tmp_path, capsys):
    with DepthCache(tmp_path) as cache:
        cache.put_many(SPACE, [entry(i) for i in range(3)])
    assert run_cli(["cache", "info", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "3 depth maps" in out and "resolution 518" in out and SPACE.model[:12] in out
    assert run_cli(["cache", "info", "--cache", str(tmp_path), "--json"]) == 0
    assert '"entries": 3' in capsys.readouterr().out
    assert run_cli(["cache", "prune", "--cache", str(tmp_path), "--all", "--dry-run"]) == 0
    assert "would remove 3 depth maps" in capsys.readouterr().out
    assert run_cli(["cache", "prune", "--cache", str(tmp_path), "--max-size", "0"]) == 0
    out = capsys.readouterr().out
    assert "removed 3 depth maps" in out and "0 left" in out
    assert cache_cli.parse_size("1.5G") == int(1.5 * (1 << 30)) and cache_cli.parse_size("500MB") == 500 << 20
    with pytest.raises(Exception, match="expected a size"):
        cache_cli.parse_size("lots")


def test_cache_command_through_the_main_cli(tmp_path, capsys):
    from uniskill_data.cli import main

    assert main(["cache", "info", "--cache", str(tmp_path)]) == 0
    assert "0 depth maps" in capsys.readouterr().out
    assert main(["cache", "prune", "--cache", str(tmp_path)]) == 2  # no criterion: a clear error
    assert "needs a criterion" in capsys.readouterr().err


def test_default_location(monkeypatch, tmp_path):
    monkeypatch.setenv("UNISKILL_CACHE", str(tmp_path / "root"))
    assert default_cache_dir() == tmp_path / "root" / "depth"
    monkeypatch.delenv("UNISKILL_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_cache_dir() == tmp_path / "xdg" / "uniskill-data" / "depth"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert default_cache_dir() == Path.home() / ".cache" / "uniskill-data" / "depth"


def test_a_corrupt_cache_file_is_a_clear_error(tmp_path):
    (tmp_path / CACHE_FILE).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(DepthCacheError, match=rf"{CACHE_FILE}: not a readable depth cache.*delete it"):
        DepthCache(tmp_path)
