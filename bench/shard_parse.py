"""Tar parsing speed of the shard reader: today's checked parser against the unchecked parser it
replaced (no checksum, type or name checks) and ``tarfile`` in streaming mode, on the same shards.

Writes ``--shards`` shards with ShardWriter (``--episodes`` episodes each of ``--frames`` members
of ``--member-kb`` KB, the size of a 256 px JPEG), then reads every member of every shard with
each parser (page cache warm, best of ``--repeats`` interleaved rounds) and prints members/s and
the ratio to the unchecked parser.

    .venv/bin/python bench/shard_parse.py [--shards 2] [--episodes 10] [--frames 150] [--member-kb 15]
"""

from __future__ import annotations

import argparse
import os
import sys
import tarfile
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from uniskill_data.shards.reader import _tar_members  # noqa: E402
from uniskill_data.shards.sample import EpisodeSample  # noqa: E402
from uniskill_data.shards.writer import ShardWriter  # noqa: E402

_ZERO_BLOCK = bytes(512)


def unchecked_members(f, name):
    """The parser before the checks (commit 3515c58), verbatim but for the error type."""
    long_name = None
    while True:
        hdr = f.read(512)
        if not hdr or hdr == _ZERO_BLOCK:
            return
        if len(hdr) < 512:
            raise ValueError(f"shard {name}: truncated tar header")
        raw_size = hdr[124:136]
        if raw_size[0] & 0x80:
            size = int.from_bytes(raw_size[1:], "big")
        else:
            size = int(raw_size.split(b"\0", 1)[0].strip() or b"0", 8)
        data = f.read(size)
        if len(data) < size:
            raise ValueError(f"shard {name}: truncated tar member ({len(data)} of {size} bytes)")
        f.read(-size % 512)
        kind = hdr[156:157]
        if kind == b"L":
            long_name = data.rstrip(b"\0").decode()
            continue
        member = long_name or hdr[0:100].split(b"\0", 1)[0].decode()
        if hdr[257:262] == b"ustar" and hdr[345] and not long_name:
            member = hdr[345:500].split(b"\0", 1)[0].decode() + "/" + member
        long_name = None
        if kind in (b"0", b"\0", b"7"):
            yield member, data


def tarfile_members(f, name):
    with tarfile.open(fileobj=f, mode="r|") as tar:
        for m in tar:
            if m.isfile():
                yield m.name, tar.extractfile(m).read()


PARSERS = {"unchecked (before)": unchecked_members, "checked (now)": _tar_members,
           "tarfile streaming": tarfile_members}


def write_shards(out: Path, shards: int, episodes: int, frames: int, member_kb: int) -> list[Path]:
    writer = ShardWriter(out, max_bytes=1 << 40)
    rnd = os.urandom(member_kb * 1024)
    paths = []
    for s in range(shards):
        for e in range(episodes):
            key = f"e{s * episodes + e:08d}"
            writer.write(EpisodeSample(key=key, meta={"num_frames": frames, "frame_format": "jpg"},
                                       frames=[rnd[i % 7:] for i in range(frames)]))
        paths.append(out / writer.close_shard().path)
    return paths


def read_all(parser, paths) -> tuple[int, int]:
    members = nbytes = 0
    for p in paths:
        with open(p, "rb", buffering=1 << 20) as f:
            for _, data in parser(f, str(p)):
                members += 1
                nbytes += len(data)
    return members, nbytes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--shards", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--member-kb", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = write_shards(Path(tmp), args.shards, args.episodes, args.frames, args.member_kb)
        counts = {name: read_all(fn, paths) for name, fn in PARSERS.items()}  # warm the page cache
        assert len(set(counts.values())) == 1, counts  # all three see the same members
        best = dict.fromkeys(PARSERS, float("inf"))
        for _ in range(args.repeats):
            for name, fn in PARSERS.items():
                t0 = time.perf_counter()
                read_all(fn, paths)
                best[name] = min(best[name], time.perf_counter() - t0)
    members, nbytes = counts["checked (now)"]
    base = best["unchecked (before)"]
    print(f"{len(paths)} shards, {members} members, {nbytes / 1e6:.1f} MB; best of {args.repeats}")
    print(f"| parser | members/s | MB/s | time vs unchecked |")
    print(f"|---|---|---|---|")
    for name, sec in best.items():
        print(f"| {name} | {members / sec:,.0f} | {nbytes / 1e6 / sec:,.0f} | {sec / base:.2f}x |")


if __name__ == "__main__":
    main()
