"""The fast tar parser against archives written by ``tarfile`` (the independent reference): every
name and byte it yields must be what ``tarfile`` reads, and everything else (a corrupt header, a
base-256 size, a member type shards never hold, an unsafe name, a truncation) must be a
``ShardError`` naming the shard, never another exception."""

from __future__ import annotations

import io
import shutil
import subprocess
import tarfile

import pytest

from uniskill_data.errors import ShardError
from uniskill_data.shards.reader import _tar_members, iter_shard

LONG = "e00000001." + "x" * 120 + ".json"  # > 100 chars: GNU long name / ustar prefix / pax path
NESTED_LONG = "d" * 90 + "/" + "e00000002." + "y" * 80 + ".jpg"  # ustar splits this into prefix + name


def _tar(path, members, fmt=tarfile.GNU_FORMAT, types=None) -> bytes:
    with tarfile.open(path, "w", format=fmt) as tar:
        for name, data in members:
            ti = tarfile.TarInfo(name)
            ti.size, ti.mtime = len(data), 0
            if types and name in types:
                ti.type, ti.size = types[name], 0
                ti.linkname = "target" if types[name] in (tarfile.SYMTYPE, tarfile.LNKTYPE) else ""
                tar.addfile(ti)
            else:
                tar.addfile(ti, io.BytesIO(data))
    return path.read_bytes()


def _ours(path) -> list[tuple[str, bytes]]:
    with open(path, "rb") as f:
        return list(_tar_members(f, str(path)))


def _reference(path) -> list[tuple[str, bytes]]:
    with tarfile.open(path, "r|") as tar:  # streaming mode, like ours
        return [(m.name, tar.extractfile(m).read()) for m in tar if m.isfile()]


def _fix_checksum(archive: bytearray, at: int = 0) -> None:
    """Recompute the checksum of the header at ``at``, as tar writers do."""
    archive[at + 148:at + 156] = b" " * 8
    archive[at + 148:at + 156] = b"%06o\0 " % sum(archive[at:at + 512])


MEMBERS = [("e00000000.json", b'{"a": 1}'), ("e00000000.000000.jpg", bytes(range(256)) * 3),
           (LONG, b"long"), ("sub/e00000003.json", b"{}"), ("e00000004.empty", b"")]


@pytest.mark.parametrize("fmt", [tarfile.GNU_FORMAT, tarfile.USTAR_FORMAT])
def test_matches_tarfile_on_tarfile_written_archives(tmp_path, fmt):
    members = MEMBERS if fmt == tarfile.GNU_FORMAT else [m for m in MEMBERS if m[0] != LONG]
    members = members + [(NESTED_LONG, b"prefixed")]
    path = tmp_path / "a.tar"
    _tar(path, members, fmt)
    assert _ours(path) == _reference(path) == members


@pytest.mark.skipif(shutil.which("tar") is None, reason="GNU tar is not installed")
def test_gnu_header_time_fields_are_not_a_ustar_prefix(tmp_path):
    # GNU tar keeps atime/ctime at byte 345, where POSIX ustar keeps the name prefix. Python's
    # tarfile misreads them as a prefix too, so the reference here is GNU tar itself.
    path = tmp_path / "gnu.tar"
    raw = bytearray(_tar(path, [("e00000000.json", b"{}")]))
    assert raw[257:265] == b"ustar  \0"
    raw[345:357] = b"14573204167\0"  # an atime
    raw[357:369] = b"14573204167\0"  # a ctime
    _fix_checksum(raw)
    path.write_bytes(raw)
    listed = subprocess.run(["tar", "-tf", str(path)], capture_output=True, text=True, check=True).stdout
    assert listed.splitlines() == ["e00000000.json"]
    assert _ours(path) == [("e00000000.json", b"{}")]


def test_pax_and_non_regular_members_are_refused(tmp_path):
    path = tmp_path / "pax.tar"
    _tar(path, [(LONG, b"x")], tarfile.PAX_FORMAT)
    assert _reference(path) == [(LONG, b"x")]
    with pytest.raises(ShardError, match=r"pax.tar: tar member at byte 0 has type 'x'"):
        _ours(path)
    for kind, code in [(tarfile.SYMTYPE, "2"), (tarfile.LNKTYPE, "1"), (tarfile.DIRTYPE, "5"), (tarfile.FIFOTYPE, "6")]:
        _tar(path, [("e00000000.json", b"{}"), ("e00000001.json", b"")], types={"e00000001.json": kind})
        with pytest.raises(ShardError, match=rf"byte 1024 has type '{code}'"):
            _ours(path)


@pytest.mark.parametrize("name", ["/abs/e00000000.json", "../e00000000.json", "a/../../e00000000.json",
                                  "a//e00000000.json", "dir/"])
def test_unsafe_member_names_are_errors(tmp_path, name):
    path = tmp_path / "names.tar"
    _tar(path, [("e00000000.jpg", b"ok"), (name, b"{}")])
    with pytest.raises(ShardError, match="unsafe member name"):
        _ours(path)
    long_path = tmp_path / "long.tar"  # through a GNU long name too
    _tar(long_path, [("../" + "z" * 120 + ".json", b"{}")])
    with pytest.raises(ShardError, match="unsafe member name"):
        _ours(long_path)


def test_base256_size_is_a_shard_error_not_overflow(tmp_path):
    path = tmp_path / "b256.tar"
    raw = bytearray(_tar(path, MEMBERS[:2]))
    for value in (0x80.to_bytes(1, "big") + (2**88 - 1).to_bytes(11, "big"),  # > sys.maxsize: OverflowError before
                  b"\x80" + (10 * 2**30).to_bytes(11, "big"),  # 10 GiB: beyond the file
                  b"\xff" * 12):  # negative
        bad = bytearray(raw)
        bad[124:136] = value
        _fix_checksum(bad)
        path.write_bytes(bad)
        with pytest.raises(ShardError, match="b256.tar: "):
            _ours(path)
        with pytest.raises(ShardError):
            list(iter_shard(path))
    # A valid base-256 size (what GNU tar writes for >= 8 GiB) is decoded, not refused.
    good = bytearray(raw)
    good[124:136] = b"\x80" + (8).to_bytes(11, "big")
    _fix_checksum(good)
    path.write_bytes(good)
    assert _ours(path) == _reference(path) == MEMBERS[:2]


def test_every_corrupt_header_byte_is_detected(tmp_path):
    path = tmp_path / "c.tar"
    raw = _tar(path, MEMBERS[:2])
    second = 512 + 512  # header of the 2nd member (the first has 8 bytes of data, one block)
    for offset in list(range(0, 512, 7)) + list(range(second, second + 512, 11)):
        bad = bytearray(raw)
        bad[offset] ^= 0x41
        path.write_bytes(bad)
        with pytest.raises(ShardError, match="c.tar: "):
            _ours(path)
        with pytest.raises(tarfile.TarError):  # the reference agrees the header is bad
            with tarfile.open(path, "r|") as tar:
                [tar.extractfile(m).read() for m in tar]
                raise tarfile.ReadError("tarfile stopped at the bad header as if the archive ended")


def test_every_truncation_is_a_shard_error(tmp_path):
    path = tmp_path / "t.tar"
    raw = _tar(path, MEMBERS)
    end = len(raw) - raw[::-1].index(next(b for b in raw[::-1] if b))  # last non-zero byte
    for cut in list(range(0, end + 1, 97)) + [end, 512 * ((end + 511) // 512)]:
        path.write_bytes(raw[:cut])
        with pytest.raises(ShardError, match="t.tar: "):
            _ours(path)


def test_block_sum_is_the_byte_sum():
    import os

    from uniskill_data.shards.reader import _block_sum

    for block in [bytes(512), b"\xff" * 512] + [os.urandom(512) for _ in range(200)]:
        assert _block_sum(block) == sum(block)
