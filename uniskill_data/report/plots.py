"""The report's figures as PNG bytes (matplotlib, Agg: no display needed)."""

from __future__ import annotations

import io

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    plt = _plt()
    buf = io.BytesIO()
    try:
        fig.tight_layout()
        fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})  # no version stamp: same bytes
    finally:
        plt.close(fig)
    return buf.getvalue()


def k_histograms(sources) -> bytes:
    """The manifest's k histogram of each source (pairs per k bin)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    over = 0
    for i, s in enumerate(sources):
        h = s.k_seconds_hist
        if h and sum(h.counts):  # the last bin (to 1e9 s) is the overflow: counted, not drawn
            ax.stairs(h.counts[:-1], h.edges[:-1], label=s.name, color=f"C{i}", linewidth=1.5)
            over += h.counts[-1]
    if over:
        ax.text(0.99, 0.95, f"{over} pairs beyond {sources[0].k_seconds_hist.edges[-2]:g} s", ha="right", va="top",
                transform=ax.transAxes, fontsize=8)
    ax.set_xlabel("k (s)")
    ax.set_ylabel("pairs")
    ax.set_title("pair offset k per source")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _png(fig)


def motion_histogram(motion: dict[str, list[float]], threshold: float | None) -> bytes:
    """Pair motion (mean absolute difference of 16x16 grey thumbnails, 0-255) per source."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    values = [v for vs in motion.values() for v in vs]
    bins = np.linspace(0, max(values + [1.0]) * 1.05, 40)
    for i, (name, vs) in enumerate(motion.items()):
        if vs:
            ax.hist(vs, bins=bins, histtype="step", linewidth=1.5, label=name, color=f"C{i}")
    if threshold is not None:
        ax.axvline(threshold, color="k", linestyle="--", linewidth=1, label=f"static.min_motion {threshold:g}")
    ax.set_xlabel("motion t -> t+k (grey levels)")
    ax.set_ylabel("pairs")
    ax.set_title("pair motion (sampled episodes)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return _png(fig)


def reason_bars(counts: dict[str, dict[str, int]], what: str) -> bytes:
    """Grouped bars: rejections per reason (x), one bar per source."""
    plt = _plt()
    reasons = sorted({r for by in counts.values() for r in by})
    fig, ax = plt.subplots(figsize=(7, 3.2))
    width = 0.8 / max(1, len(counts))
    x = np.arange(len(reasons))
    for i, (name, by) in enumerate(counts.items()):
        ax.bar(x + i * width, [by.get(r, 0) for r in reasons], width, label=name, color=f"C{i}")
    ax.set_xticks(x + 0.4 - width / 2, reasons)
    ax.set_ylabel(what)
    ax.set_title(f"{what} rejected, by reason")
    if reasons:
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "nothing rejected", ha="center", va="center", transform=ax.transAxes)
    return _png(fig)
