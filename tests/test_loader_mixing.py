"""What a batch holds: sources mixed in proportion (issue 15), a shuffle that mixes episodes and
buffers only the frames its pairs need (issue 9), k that no episode can give (issue 15), and the
documented keys of an item (language, actions, state)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from uniskill_data import PairDataset
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.errors import UniskillError

SHARES = {"a": 3, "b": 3, "c": 2, "d": 2}  # clips per source: 30/30/20/20 % of the pairs


@pytest.fixture(scope="module")
def four_sources(tmp_path_factory):
    from tests.fixtures.videos import write_video

    root = tmp_path_factory.mktemp("mix")
    sources = []
    for name, clips in SHARES.items():
        for i in range(clips):
            write_video(root / name / f"{i}.mp4", 40, fps=20, size=(32, 32))
        sources.append({"kind": "video_folder", "name": name, "path": str(root / name), "embodiment": name})
    data = {"sources": sources, "pairs": {"per_episode": 64}, "frames": {"size": 16, "format": "png"},
            "shards": {"max_bytes": 1024}}
    m = run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    assert len(m.shards) == 10  # one episode per shard: a worker reading whole shards sees one source
    return root / "ds", m


@pytest.mark.timeout(180)
@pytest.mark.parametrize("workers", [2, 4])
def test_batches_mix_every_source(four_sources, workers):
    out, m = four_sources
    share = {s.name: s.pairs / m.totals.pairs for s in m.sources}
    assert min(share.values()) >= 0.1
    ds = PairDataset(out, mode="random", seed=1, with_depth=False)
    loader = DataLoader(ds, batch_size=32, num_workers=workers, timeout=120)  # fork: no threads to inherit here
    batches = [Counter(b["source"]) for b in loader]
    assert sum(map(sum, (b.values() for b in batches))) == m.totals.pairs
    mixed = [all(b[s] > 0 for s in share) for b in batches]
    assert np.mean(mixed) >= 0.9, f"only {np.mean(mixed):.0%} of {len(batches)} batches hold every source: {batches}"


def test_warns_once_when_the_layout_cannot_mix(tmp_path):
    """Two sources written into one shard, read through a tiny buffer: said, not silent."""
    import warnings

    from tests.fixtures.videos import write_video

    for name in ("a", "b"):
        write_video(tmp_path / name / "0.mp4", 40, fps=20, size=(32, 32))
    data = {"sources": [{"kind": "video_folder", "name": n, "path": str(tmp_path / n), "embodiment": n} for n in "ab"],
            "pairs": {"per_episode": 16}, "frames": {"size": 16, "format": "png"}}
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False)
    with pytest.warns(UserWarning, match=r"2 sources in 1 shard.*one source at a time.*shards\.max_bytes"):
        PairDataset(tmp_path / "ds", shuffle_buffer=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PairDataset(tmp_path / "ds")  # a 1,000-pair buffer holds all 32 pairs: mixed, no warning


@pytest.fixture(scope="module")
def dense(tmp_path_factory):
    """20 episodes of dense pairs (180 each), two episodes a shard."""
    from tests.fixtures.videos import write_video

    root = tmp_path_factory.mktemp("dense")
    for i in range(20):
        write_video(root / "in" / f"{i:02d}.mp4", 200, fps=20, size=(32, 32))
    data = {"sources": [{"kind": "video_folder", "path": str(root / "in"), "embodiment": "human"}],
            "pairs": {"stride": 1}, "frames": {"size": 16, "format": "png"}, "shards": {"max_bytes": 300_000}}
    m = run_build(load_pipeline(data=data), root / "ds", workers=1, progress=False)
    assert len(m.shards) == 10 and m.totals.pairs == 20 * 180
    return root / "ds", m


def test_shuffle_mixes_episodes_and_buffers_only_needed_frames(dense, capsys):
    """The mixing measure: distinct episodes among 1,000 consecutive pairs, at pairs 0, 100 and
    200. Measured on this fixture: the old loader (shard after shard through a 1,000-pair buffer)
    gave 11, 12, 13; shards interleaved give 16, 19, 20."""
    out, _ = dense
    ds = PairDataset(out, mode="fixed", seed=0, with_depth=False)
    items = list(ds)
    window = [len({it["episode_id"] for it in items[i : i + 1000]}) for i in (0, 100, 200)]
    with capsys.disabled():
        print(f"\n[mixing] distinct episodes among 1,000 consecutive pairs (of 20): {window}")
    assert min(window) >= 15
    # What the buffer holds: per pair reference only the episode's frames that pairs use.
    refs = list(ds._shuffled(ds._filled(ds._refs(ds.split()), ds.split()), ds.split()))
    for ref in refs[:50]:
        assert set(ref.ctx.frames) <= {i for r in refs if r.ctx is ref.ctx for i in (r.t, r.j)}
        assert ref.ctx.depth == {}


def test_short_first_window_of_pairs_is_still_mixed(dense):
    out, _ = dense
    ds = PairDataset(out, mode="random", seed=3, shuffle_buffer=100, with_depth=False)
    first = [it["episode_id"] for _, it in zip(range(200), ds)]
    assert len(set(first)) >= 10  # one per shard from the start; a 100-pair buffer alone spans two episodes


def test_k_no_episode_can_give_raises_at_construction(dense):
    out, _ = dense
    with pytest.raises(UniskillError, match=r"k_seconds=\(50.0, 50.0\): no episode .* can give a pair: all 20"):
        PairDataset(out, mode="random", k_seconds=50)


def test_k_some_episodes_cannot_give_warns_with_counts_and_keeps_the_count(tmp_path):
    from tests.fixtures.videos import write_video

    for i, n in enumerate([30, 30, 200]):  # 1.5 s, 1.5 s and 10 s at 20 fps
        write_video(tmp_path / "in" / f"{i}.mp4", n, fps=20, size=(32, 32))
    data = {"sources": [{"kind": "video_folder", "path": str(tmp_path / "in"), "embodiment": "human"}],
            "pairs": {"per_episode": 10, "k_seconds": [0.5, 1.0]}, "frames": {"size": 16, "format": "png"},
            "shards": {"max_bytes": 1024}}
    m = run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False)
    with pytest.warns(UserWarning, match=r"2 of 3 episodes are too short to give a pair"):
        ds = PairDataset(tmp_path / "ds", mode="random", k_seconds=(5.0, 6.0), with_depth=False)
    items = list(ds)
    assert len(items) == len(ds) == m.totals.pairs == 30  # the short clips' share comes from the long one
    assert all(5.0 - 1e-6 <= it["k_seconds"] <= 6.0 + 1e-6 for it in items)


def test_balance_modes_equal_counts(dense):
    out, m = dense
    # 3600 pairs over 7 ranks: 514 each with drop (2 left out), 515 with pad (5 repeated)
    for balance, each in (("drop", 514), ("pad", 515)):
        seen = Counter()
        for r in range(7):
            got = [(it["episode_id"], it["t"], it["k_frames"]) for it in
                   PairDataset(out, rank=r, world_size=7, balance=balance, with_depth=False)]
            assert len(got) == each == len(PairDataset(out, rank=r, world_size=7, balance=balance))
            seen.update(got)
        assert sum(seen.values()) == 7 * each
        assert len(seen) == (7 * each if balance == "drop" else m.totals.pairs)
    seen = Counter()
    for r in range(7):
        seen.update((it["episode_id"], it["t"]) for it in PairDataset(out, rank=r, world_size=7, balance="none"))
    assert sum(seen.values()) == m.totals.pairs == len(seen)


def test_resume_in_process_random_mode(dense):
    """num_workers=0: the dataset's own state_dict resumes a random-mode epoch exactly."""
    out, _ = dense
    ds = PairDataset(out, mode="random", seed=2, with_depth=False)
    ds.set_epoch(4)
    full = [(it["episode_id"], it["t"], it["k_frames"]) for it in ds]
    it = iter(ds)
    head = [next(it) for _ in range(123)]
    state = ds.state_dict()
    again = PairDataset(out, mode="random", seed=2, with_depth=False)
    again.load_state_dict(state)
    tail = [(x["episode_id"], x["t"], x["k_frames"]) for x in again]
    assert [(x["episode_id"], x["t"], x["k_frames"]) for x in head] + tail == full
    with pytest.raises(UniskillError, match="resume with the same seed"):
        other = PairDataset(out, mode="random", seed=9, with_depth=False)
        other.load_state_dict(state)
        next(iter(other))


def test_language_actions_and_state_keys(tmp_path):
    """A robot source with language, actions and state beside a human video without them."""
    from tests.fixtures.formats import libero
    from tests.fixtures.videos import write_video
    from uniskill_data.loader import collate_pairs

    libero_root = tmp_path / "libero"
    libero.write_fixture(libero_root, frames=30, real_size=False)
    write_video(tmp_path / "vid" / "a.mp4", 60, fps=20, size=(32, 32))
    data = {"sources": [{"kind": "libero", "path": str(libero_root), "embodiment": "franka"},
                        {"kind": "video_folder", "path": str(tmp_path / "vid"), "embodiment": "human"}],
            "pairs": {"per_episode": 4, "k_seconds": [0.2, 0.4]}, "frames": {"size": 16, "format": "png"}}
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False)
    items = list(PairDataset(tmp_path / "ds", mode="random", spans=True, with_depth=False))
    robot = [it for it in items if it["source"] == "libero"]
    human = [it for it in items if it["source"] == "video_folder"]
    assert robot and human
    for it in robot:
        assert isinstance(it["language"], str) and it["language"]
        assert it["actions"].dtype == torch.float32 and it["actions"].ndim == 1
        assert it["actions_span"].shape[0] == it["k_frames"]
        assert it["state_span"].shape[0] == it["k_frames"] + 1
        assert torch.equal(it["state_span"][0], it["state"])
    assert all(it["language"] == "" and "actions" not in it for it in human)
    batch = collate_pairs(robot[:2] + human[:2])
    assert batch["frame_t"].shape[0] == 4 and batch["actions"][2] is None and len(batch["language"]) == 4


@pytest.mark.timeout(180)
def test_buffer_holds_no_stored_episode_and_depth_only_when_asked(tmp_path, monkeypatch):
    """Issue 9: the buffer kept whole stored episodes alive (every frame, and depth even with
    with_depth=False). A real depth build (the tiny Depth-Anything checkpoint) read both ways."""
    import gc
    import weakref

    import uniskill_data.loader.stream as stream
    from tests.fixtures.videos import write_video
    from tests.test_depth_stage import save_tiny_checkpoint

    read = []

    def tracked(*args, **kw):  # every episode the loader reads, watched without keeping it alive
        for ep in stream_iter_shard(*args, **kw):
            read.append(weakref.ref(ep))
            yield ep

    stream_iter_shard = stream.iter_shard
    monkeypatch.setattr(stream, "iter_shard", tracked)

    write_video(tmp_path / "in" / "a.mp4", 40, fps=20, size=(32, 32))
    model = save_tiny_checkpoint(tmp_path / "model")
    data = {"sources": [{"kind": "video_folder", "path": str(tmp_path / "in"), "embodiment": "human"}],
            "pairs": {"per_episode": 6}, "frames": {"size": 16},
            "depth": {"model": str(model), "resolution": 28, "batch_size": 8, "device": "cpu", "threads": 1}}
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False, depth_cache=tmp_path / "cache")
    for with_depth in (False, True):
        ds = PairDataset(tmp_path / "ds", mode="fixed", with_depth=with_depth)
        split = ds.split()
        refs = list(ds._shuffled(ds._filled(ds._refs(split), split), split))
        gc.collect()
        assert read and all(r() is None for r in read), "the buffered pairs keep a stored episode alive"
        used = {i for r in refs for i in (r.t, r.j)}
        ctx = refs[0].ctx
        assert set(ctx.frames) == used and len(used) < 40  # only the paired frames, not all 40
        assert set(ctx.depth) == (used if with_depth else set())
        item = next(iter(ds))
        assert ("depth_t" in item) == with_depth


def test_k_in_fixed_mode_is_refused_not_ignored(dense):
    out, _ = dense
    with pytest.raises(UniskillError, match=r"needs mode='random'"):
        PairDataset(out, k_seconds=50)
