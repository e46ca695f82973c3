"""Per-source build statistics, mergeable and JSON-able (they go in the journal and the manifest),
and their plots."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uniskill_data.curation.counts import add_episode_counts as add_filter_counts
from uniskill_data.shards.manifest import Histogram, SourceStats
from uniskill_data.shards.sample import EpisodeSample

# Fixed bin edges, so histograms of separate shards (and resumed builds) add up exactly.
DURATION_EDGES = [0.0, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 1e9]
K_EDGES = [round(0.1 * i, 1) for i in range(41)] + [1e9]


def _add(hist: Histogram | None, edges: list[float], values) -> Histogram:
    hist = hist or Histogram(edges=edges, counts=[0] * (len(edges) - 1))
    counts, _ = np.histogram(np.asarray(values, dtype=np.float64), bins=edges)
    hist.counts = [int(a + b) for a, b in zip(hist.counts, counts)]
    return hist


class BuildStats:
    def __init__(self, sources: list[SourceStats]):
        self.sources = sources

    def add_episode(self, source_index: int, sample: EpisodeSample) -> None:
        s = self.sources[source_index]
        meta = sample.meta
        ts = meta["timestamps"]
        duration = ts[-1] - ts[0] if ts else 0.0
        s.episodes += 1
        s.frames += sample.num_frames
        s.pairs += sample.num_pairs
        s.duration_s = round(s.duration_s + duration, 6)
        fps = float(meta["fps"])
        s.fps_min = fps if s.fps_min is None else min(s.fps_min, fps)
        s.fps_max = fps if s.fps_max is None else max(s.fps_max, fps)
        s.duration_hist = _add(s.duration_hist, DURATION_EDGES, [duration])
        k = [ts[j] - ts[t] for t, j in meta["pairs"]]
        s.k_seconds_hist = _add(s.k_seconds_hist, K_EDGES, k)
        for notice in (meta.get("extra") or {}).get("notices", ()):
            # Episodes a source kept with a caveat (e.g. droid "truncated"), counted per kind.
            counts = s.extra.setdefault("notices", {})
            counts[notice] = counts.get(notice, 0) + 1
        add_filter_counts(s.extra, meta)
        depth = meta.get("depth")
        if depth and depth.get("frames"):
            # The raw (pre-normalisation) model output range: degenerate inputs show up here.
            d = s.extra.setdefault("depth", {"provider": depth.get("provider", "model"), "raw_min": depth["raw_min"],
                                             "raw_max": depth["raw_max"], "flat_frames": 0})
            d["raw_min"] = min(d["raw_min"], depth["raw_min"])
            d["raw_max"] = max(d["raw_max"], depth["raw_max"])
            d["flat_frames"] += int(depth.get("flat_frames", 0))

    def add_skip(self, source_index: int) -> None:
        self.sources[source_index].skipped += 1

    def to_json(self) -> list[dict]:
        return [s.model_dump(mode="json") for s in self.sources]

    @classmethod
    def from_json(cls, data: list[dict]) -> BuildStats:
        return cls([SourceStats.model_validate(d) for d in data])


# Series that overlap (two sources with the same histogram) must all stay visible: each later
# one is drawn thinner and dashed on top of the earlier, wider ones, which show at its edges and gaps.
_STYLES = ["-", "--", "-.", ":"]


def _series_style(i: int, n: int) -> dict:
    return {"linestyle": _STYLES[i % len(_STYLES)], "linewidth": 1.2 + 2.0 * (n - 1 - i) / max(n - 1, 1), "alpha": 0.9}


def _wrap(name: str, width: int = 14) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(name, width, break_on_hyphens=False, break_long_words=True)) or name


def stats_figure(sources: list[SourceStats]):
    """Episodes per source, episode durations and pair offsets k per source, as one figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    x = list(range(len(sources)))
    axes[0].bar(x, [s.episodes for s in sources], label="episodes")
    axes[0].bar(x, [s.skipped for s in sources], bottom=[s.episodes for s in sources], label="skipped")
    long = any(len(s.name) > 10 for s in sources) or len(sources) > 4
    axes[0].set_xticks(x, [_wrap(s.name) for s in sources], rotation=30 if long else 0, ha="right" if long else "center")
    axes[0].set_title("episodes per source")
    axes[0].legend()
    n = len(sources)
    for i, s in enumerate(sources):
        style = _series_style(i, n)
        if s.duration_hist:
            c = s.duration_hist.counts
            axes[1].step(range(len(c)), c, where="mid", label=s.name, color=f"C{i}", **style)
        if s.k_seconds_hist:
            e, c = s.k_seconds_hist.edges, s.k_seconds_hist.counts
            axes[2].step(e[:-2], c[:-1], where="post", label=s.name, color=f"C{i}", **style)
    axes[1].set_xticks(range(len(DURATION_EDGES) - 1), [f"<{e:g}" for e in DURATION_EDGES[1:-1]] + ["more"], rotation=45)
    axes[1].set_title("episode duration (s)")
    axes[1].set_ylabel("episodes")
    axes[2].set_title("pair offset k (s)")
    axes[2].set_xlabel("seconds")
    axes[2].set_ylabel("pairs")
    for ax in axes:  # every y axis counts something: episodes or pairs
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylim(bottom=0)
    for ax in axes[1:]:
        ax.legend()
    fig.tight_layout()
    return fig


def plot_stats(sources: list[SourceStats], path: Path) -> Path:
    """``stats_figure`` saved to ``path`` (the format follows its suffix: png, svg, pdf)."""
    import matplotlib.pyplot as plt

    fig = stats_figure(sources)
    try:
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path
