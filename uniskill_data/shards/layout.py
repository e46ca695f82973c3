"""Where things go in a built dataset directory::

    DIR/manifest.json              written last; its presence means the build is complete
    DIR/shards/shard-000000.tar    WebDataset tars, one sample per episode (see sample.py)
    DIR/.build/journal.jsonl       one line per completed shard, for resuming a killed build

WebDataset tar was chosen because every standard loader reads it (webdataset, torchdata,
Ray Data's read_webdataset, plain tarfile) and because it streams: one sequential read per shard,
no index needed. Files are written under a ``.tmp`` name and renamed when complete.
"""

from __future__ import annotations

MANIFEST = "manifest.json"
SHARD_DIR = "shards"
SHARD_TEMPLATE = "shards/shard-{:06d}.tar"
JOURNAL = ".build/journal.jsonl"
TMP_SUFFIX = ".tmp"


def member_name(key: str, part: str) -> str:
    """``key.part``: WebDataset groups members by the text before the first dot of the name."""
    return f"{key}.{part}"


def frame_part(index: int, ext: str) -> str:
    return f"{index:06d}.{ext}"


def split_member(name: str) -> tuple[str, str]:
    """``dir/e00000001.000012.jpg`` -> (``e00000001``, ``000012.jpg``) (string ops: hot path)."""
    key, _, part = name.rpartition("/")[2].partition(".")
    return key, part
