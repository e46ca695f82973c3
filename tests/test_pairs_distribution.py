"""The law of k (issue 8 part 3): k uniform in seconds, then an anchor uniform among the anchors
that fit it, in the build's sampler and in the loader's random redraw.

The reference is computed here from first principles, not with the sampler's helpers: on a clip
of constant rate ``fps``, a k drawn uniformly in [k_min, k_max] lands on frame offset m when m is
the offset nearest to k, i.e. for k in [(m - 1/2) / fps, (m + 1/2) / fps]. An offset is feasible
when m / fps lies in the range and some anchor t >= first has t + m on the clip. So offset m has
probability proportional to the length of its cell inside the range (feasible offsets only), and
each of the n - m - first anchors of that offset is equally likely.
"""

from __future__ import annotations

from collections import Counter
from fractions import Fraction

import numpy as np
import pytest

from uniskill_data.config import PairsConfig
from uniskill_data.stages.pairs import PairSampler, can_pair, draw_pairs

K = (1.0, 2.0)
FPS = {"12": Fraction(12), "15": Fraction(15), "29.97": Fraction(30000, 1001), "30": Fraction(30)}
DURATION = 4.0  # short clips: the end of the clip is where a clamped k piles up


def reference_law(n: int, fps: Fraction, first: int, k: tuple[float, float]):
    """(offset -> probability, partner frame -> probability) under the uniform law."""
    lo, hi = Fraction(k[0]), Fraction(k[1])
    cells = {}
    for m in range(1, n):
        off = m / fps
        if not (lo <= off <= hi) or n - m - first <= 0:
            continue
        a, b = max(lo, off - 1 / (2 * fps)), min(hi, off + 1 / (2 * fps))
        if b > a:
            cells[m] = float(b - a)
    total = sum(cells.values())
    p_offset = {m: c / total for m, c in cells.items()}
    p_partner = Counter()
    for m, p in p_offset.items():
        anchors = range(first, n - m)
        for t in anchors:
            p_partner[t + m] += p / len(anchors)
    return p_offset, p_partner


def check_law(pairs: np.ndarray, n: int, fps: Fraction, first: int, label: str):
    p_offset, p_partner = reference_law(n, fps, first, K)
    draws = len(pairs)
    assert pairs[:, 0].min() >= first, label
    offsets = Counter((pairs[:, 1] - pairs[:, 0]).tolist())
    assert set(offsets) <= set(p_offset), f"{label}: infeasible offsets {set(offsets) - set(p_offset)}"
    for m, p in p_offset.items():
        share = offsets[m] / draws
        assert abs(share - p) <= 0.2 * p, f"{label}: offset {m} has share {share:.4f}, uniform law gives {p:.4f}"
    partners = Counter(pairs[:, 1].tolist())
    worst = max(partners, key=lambda j: partners[j] / (p_partner[j] * draws))
    ratio = partners[worst] / (p_partner[worst] * draws)
    assert ratio <= 2.0, f"{label}: frame {worst} is a partner {ratio:.2f}x as often as uniform predicts"


def clip(fps: Fraction) -> np.ndarray:
    n = int(round(DURATION * fps))
    return np.array([float(i / fps) for i in range(n)])


@pytest.mark.parametrize("skip_front", [0.0, 0.4], ids=["all", "skip_front"])
@pytest.mark.parametrize("fps_name", list(FPS))
def test_build_sampler_draws_k_uniformly_in_seconds(fps_name, skip_front):
    fps = FPS[fps_name]
    ts = clip(fps)
    n = len(ts)
    first = int(np.ceil(round(skip_front * n, 9)))
    cfg = PairsConfig(k_seconds=list(K), per_episode=40_000, skip_front=skip_front)
    pairs = PairSampler(cfg).sample(ts, source="s", episode_id=f"{fps_name}-{skip_front}")
    assert len(pairs) == 40_000
    check_law(pairs, n, fps, first, f"{fps_name} fps, skip_front {skip_front}")


def test_reference_law_is_the_uniform_one():
    """The reference itself: on 12 fps with k in [1, 2] the 13 offsets 12..24 share the range,
    the two end offsets half a cell each, and the last frame is not special."""
    p_offset, p_partner = reference_law(48, Fraction(12), 0, K)
    assert sorted(p_offset) == list(range(12, 25))
    assert p_offset[12] == pytest.approx(1 / 24) and p_offset[18] == pytest.approx(1 / 12)
    assert p_partner[47] < 2 * np.mean([p_partner[j] for j in range(24, 47)])


@pytest.mark.timeout(120)
def test_loader_redraw_draws_k_uniformly_in_seconds(tmp_path):
    """The random-mode redraw of PairDataset over a real build: a 4 s, 12 fps clip with the SSv2
    default skip_front 0.4, many epochs of draws."""
    from tests.conftest import pipeline_dict
    from tests.fixtures.videos import write_video
    from uniskill_data import PairDataset
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    write_video(tmp_path / "in" / "clip.mp4", 48, fps=12, size=(32, 32))
    data = pipeline_dict(
        tmp_path / "in", pairs={"per_episode": 1000, "skip_front": 0.4}, frames={"size": 16, "format": "png"}
    )
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False)
    ds = PairDataset(tmp_path / "ds", mode="random", seed=5, with_depth=False)
    rows = []
    for epoch in range(6):
        ds.set_epoch(epoch)
        rows += [(it["t"], it["t"] + it["k_frames"]) for it in ds]
    pairs = np.asarray(rows)
    assert len(pairs) == 6000
    check_law(pairs, 48, Fraction(12), int(np.ceil(0.4 * 48)), "loader, 12 fps, skip_front 0.4")


def test_a_k_range_far_longer_than_the_clip_still_draws():
    # 11 frames at 5 Hz (2 s) with k in [1, 1000] s: only k up to ~2.1 s can fit. Rejecting the
    # rest one draw at a time ran out of tries; every draw must succeed and stay in the fitting law.
    ts = np.arange(11) * 0.2
    assert can_pair(ts, 0, (1.0, 1000.0))
    for seed in range(20):
        pairs = draw_pairs(ts, 0, (1.0, 1000.0), 8, np.random.default_rng(seed))
        k = ts[pairs[:, 1]] - ts[pairs[:, 0]]
        assert len(pairs) == 8 and (k >= 1.0 - 0.1 - 1e-9).all() and (k <= 2.0 + 1e-9).all()
