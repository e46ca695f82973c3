"""One contract, every source: each kind with a fixture writer in tests/fixtures/formats/ is run
through the same checks (listing order, picklable refs, exact frames, unique ids)."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest

from tests.fixtures.formats import fixture_kinds, fixture_module
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.episode import Episode
from uniskill_data.sources import EpisodeRef, Skipped, source_class

KINDS = fixture_kinds()


@pytest.fixture(scope="module", params=KINDS)
def written(request, tmp_path_factory):
    kind = request.param
    info = fixture_module(kind).write_fixture(tmp_path_factory.mktemp(kind))
    return kind, info


def make_source(info):
    cls = source_class(info["options"]["kind"])
    return cls(cls.Options.model_validate(info["options"]))


def test_every_fixture_kind_is_a_registered_source():
    assert KINDS, "no fixture writers found"
    for kind in KINDS:
        assert source_class(kind).kind == kind


def test_listing_is_deterministic_and_complete(written):
    kind, info = written
    first = list(make_source(info).list_episodes())
    second = list(make_source(info).list_episodes())
    assert first == second
    skipped = [r for r in first if isinstance(r, Skipped)]
    assert not skipped, f"{kind}: fixture inputs were skipped: {skipped}"
    keys = [r.key for r in first]
    assert len(keys) == len(set(keys)), f"{kind}: duplicate episode keys"
    assert len(keys) == len(info["episodes"])
    source = make_source(info)
    ids = [source.open_episode(r).id for r in first]  # opening reads no frames
    assert len(ids) == len(set(ids)), f"{kind}: duplicate episode ids"
    assert set(ids) == set(info["episodes"])
    if "order" in info:
        assert ids == info["order"]


def test_refs_and_options_survive_pickling(written):
    _, info = written
    source = make_source(info)
    refs = list(source.list_episodes())
    assert all(isinstance(r, EpisodeRef) for r in refs)
    assert pickle.loads(pickle.dumps(refs)) == refs
    # A worker rebuilds the source from its (pickled) options and opens a ref.
    options = pickle.loads(pickle.dumps(source.options))
    rebuilt = type(source)(options)
    assert rebuilt.open_episode(refs[0]).id == source.open_episode(refs[0]).id


def test_episodes_yield_exactly_their_frames(written):
    kind, info = written
    source = make_source(info)
    seen = set()
    for ref in source.list_episodes():
        ep = source.open_episode(ref)
        expected = info["episodes"][ep.id]
        assert isinstance(ep, Episode)
        assert ep.id not in seen
        seen.add(ep.id)
        assert ep.embodiment == info["options"]["embodiment"]
        assert ep.source == source.label
        assert ep.num_frames == expected["num_frames"]
        assert ep.fps == pytest.approx(expected["fps"], rel=1e-3)
        assert ep.timestamps[0] == 0.0 and np.all(np.diff(ep.timestamps) > 0)
        if "timestamps" in expected:
            np.testing.assert_allclose(ep.timestamps, expected["timestamps"], atol=1e-6)
        if "language" in expected:
            assert ep.language == expected["language"]
        json.dumps(ep.extra)  # manifests store it
        for arr in (ep.actions, ep.state):
            assert arr is None or (arr.ndim == 2 and len(arr) == ep.num_frames)
        n, base = 0, None
        for i, frame in enumerate(ep.iter_frames()):
            assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
            assert frame.ndim == 3 and frame.shape[2] == 3
            assert frame.shape[:2] == (expected["height"], expected["width"])
            # Writers may offset the encoded index per episode; the steps between frames must match.
            base = read_index(frame) - ep.source_indices[0] if base is None else base
            assert read_index(frame) - base == ep.source_indices[i], f"{kind} {ep.id}: frame {i} out of order"
            if expected.get("marker", True):  # a writer sets marker False where it cannot draw one (depth)
                assert marker_corner(frame) == "top-left", f"{kind} {ep.id}: frame {i} is not upright"
            n += 1
        assert n == ep.num_frames
