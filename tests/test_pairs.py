"""Pair sampling on exact timestamps: k in seconds stays in range whatever the frame timing."""

from __future__ import annotations

import numpy as np
import pytest

from uniskill_data.config import PairsConfig
from uniskill_data.errors import SourceError
from uniskill_data.stages.pairs import PairSampler

NTSC = np.arange(300) * 1001 / 30000
rng = np.random.default_rng(3)
VFR = np.cumsum(np.r_[0, rng.uniform(0.01, 0.12, 299)])


def sample(ts, **kw):
    return PairSampler(PairsConfig(**kw)).sample(ts, source="s", episode_id="e")


@pytest.mark.parametrize("ts", [NTSC, VFR], ids=["ntsc", "vfr"])
@pytest.mark.parametrize("k", [(1.0, 2.0), (0.5, 0.6), (1.3, 1.3)])
def test_k_seconds_inside_range(ts, k):
    pairs = sample(ts, k_seconds=list(k), per_episode=200)
    assert len(pairs) == 200
    dk = ts[pairs[:, 1]] - ts[pairs[:, 0]]
    # A single k means the frame nearest to it: within half a median frame interval.
    tol = 1e-6 if k[0] != k[1] else 0.5 * np.median(np.diff(ts)) + 1e-6
    assert np.all(dk >= k[0] - tol) and np.all(dk <= k[1] + tol)
    assert np.all(pairs[:, 1] > pairs[:, 0])


def test_k_exact_value_needs_a_frame_at_that_offset():
    ts = np.arange(100) / 10.0  # 10 fps: a frame exactly every 0.1 s
    pairs = sample(ts, k_seconds=1.0, per_episode=5)
    assert np.all(pairs[:, 1] - pairs[:, 0] == 10)


def test_k_draws_cover_the_range():
    pairs = sample(NTSC, per_episode=500)
    dk = NTSC[pairs[:, 1]] - NTSC[pairs[:, 0]]
    assert dk.min() < 1.1 and dk.max() > 1.9  # uniform over [1, 2], not stuck at one end


def test_deterministic_per_episode_and_seed():
    a = PairSampler(PairsConfig(seed=1)).sample(VFR, source="s", episode_id="e")
    b = PairSampler(PairsConfig(seed=1)).sample(VFR, source="s", episode_id="e")
    c = PairSampler(PairsConfig(seed=2)).sample(VFR, source="s", episode_id="e")
    d = PairSampler(PairsConfig(seed=1)).sample(VFR, source="s", episode_id="other")
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c) and not np.array_equal(a, d)


def test_stride_anchors():
    pairs = sample(NTSC, stride=25)
    assert list(pairs[:, 0]) == [t for t in range(0, 300, 25) if NTSC[-1] - NTSC[t] >= 1.0]


def test_sliding_pairs_clamp_to_last():
    ts = np.arange(50) / 10.0
    pairs = sample(ts, sliding=True, k_frames=20)
    assert len(pairs) == 49  # the last frame has no later frame to pair with
    assert list(pairs[0]) == [0, 20] and list(pairs[-1]) == [48, 49] and list(pairs[35]) == [35, 49]
    pairs = sample(ts, sliding=True, k_seconds=1.0)
    assert list(pairs[0]) == [0, 10] and list(pairs[45]) == [45, 49] and len(pairs) == 49


@pytest.mark.parametrize(
    "kw",
    [
        {"sliding": True, "k_frames": 20},
        {"sliding": True, "k_seconds": 1.0},
        {"sliding": True, "k_seconds": 0.01},  # under half a frame: still at least one frame
        {"stride": 1, "k_frames": 3},
        {"stride": 1},
        {"per_episode": 500},
        {"per_episode": 500, "k_seconds": 0.1},
    ],
)
def test_no_pair_has_k_zero(kw):
    """Issue 15: k_frames with stride/sliding produced (t, t) pairs at the clip's end."""
    for ts in (np.arange(50) / 10.0, NTSC[:80], VFR[:80]):
        try:
            pairs = sample(ts, **kw)
        except SourceError:
            continue
        assert np.all(pairs[:, 1] > pairs[:, 0]), kw


def test_one_frame_sliding_episode_is_too_short():
    with pytest.raises(SourceError, match="too short: 1 frames"):
        sample(np.zeros(1), sliding=True, k_frames=2)


def test_sliding_needs_a_single_k():
    with pytest.raises(ValueError, match="sliding pairs need one k"):
        PairsConfig(sliding=True)


def test_k_frames_fixed_offset():
    pairs = sample(NTSC, k_frames=20, per_episode=30)
    assert np.all(pairs[:, 1] - pairs[:, 0] == 20) and pairs[:, 1].max() < 300


def test_skip_front():
    pairs = sample(NTSC, per_episode=100, skip_front=0.4)
    assert pairs[:, 0].min() >= 120


def test_too_short_episode_is_a_clear_error():
    with pytest.raises(SourceError, match=r"too short: 20 frames over 0\.634 s.*1-2 s apart"):
        sample(NTSC[:20])


def test_one_anchor_mode_only():
    with pytest.raises(ValueError, match="pairs.per_episode and pairs.stride conflict: choose one of"):
        PairsConfig(per_episode=2, stride=3)
    # stride with sliding was accepted and, with k_frames, made (t, t) pairs (issue 15)
    with pytest.raises(ValueError, match="pairs.stride and pairs.sliding conflict"):
        PairsConfig(stride=2, sliding=True, k_frames=4)


def test_conflicting_keys_are_named_in_a_pipeline(tmp_path):
    from uniskill_data.config import load_pipeline
    from uniskill_data.errors import ConfigError

    src = {"kind": "video_folder", "path": str(tmp_path), "embodiment": "human"}
    with pytest.raises(ConfigError, match=r"pairs\.stride and pairs\.sliding conflict"):
        load_pipeline(data={"sources": [src], "pairs": {"stride": 2, "sliding": True, "k_frames": 4}})
    with pytest.raises(ConfigError, match=r"sources\[0\]\.pairs.*pairs\.per_episode and pairs\.stride conflict"):
        load_pipeline(data={"sources": [{**src, "pairs": {"per_episode": 2, "stride": 3}}]})
