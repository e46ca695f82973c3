from __future__ import annotations

import json

from tests.conftest import REPO
from uniskill_data.shards.manifest import Manifest, json_schema


def test_committed_schema_matches_the_model():
    committed = json.loads((REPO / "manifests" / "schema.json").read_text())
    assert committed == json_schema(), "run: .venv/bin/python -m uniskill_data.shards.manifest > manifests/schema.json"


def test_example_manifest_is_valid():
    data = json.loads((REPO / "manifests" / "example.json").read_text())
    m = Manifest.model_validate(data)
    assert m.totals.episodes == sum(s.episodes for s in m.shards)
    assert all(not s.path.startswith("/") for s in m.shards)


def test_paths_must_be_relative():
    import pytest
    from pydantic import ValidationError

    from uniskill_data.shards.manifest import ShardEntry

    for bad in ("/abs/shard.tar", "../up.tar", "shards/../../x.tar"):
        with pytest.raises(ValidationError, match="relative"):
            ShardEntry(path=bad, episodes=1, pairs=1, frames=1, bytes=1, sha256="0")
