"""The report page: plain HTML and CSS, every image a data: URI, no script, nothing fetched."""

from __future__ import annotations

import base64
from html import escape

from uniskill_data.report import plots
from uniskill_data.report.gather import Facts

SPLITS = ("train", "val", "test")

CSS = """
body { font: 14px/1.4 system-ui, sans-serif; margin: 24px; color: #222; max-width: 1200px; }
h1 { font-size: 22px; } h2 { font-size: 18px; margin-top: 28px; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 8px 0; } td, th { border: 1px solid #ccc; padding: 3px 8px; }
th { background: #f3f3f3; } td.n { text-align: right; font-variant-numeric: tabular-nums; }
.strip { display: flex; flex-wrap: wrap; gap: 8px; margin: 6px 0 14px; }
figure { margin: 0; } figcaption { font-size: 11px; color: #555; max-width: 194px; overflow-wrap: anywhere; }
.note { color: #666; font-size: 12px; }
"""


def _uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}"


def _img(data: bytes, mime: str, alt: str) -> str:
    return f'<img src="{_uri(data, mime)}" alt="{escape(alt)}">'


def _table(head: list[str], rows: list[list], numeric_from: int = 1) -> str:
    h = "".join(f"<th>{escape(str(c))}</th>" for c in head)
    body = []
    for row in rows:
        cells = "".join(
            f'<td class="n">{escape(_fmt(c))}</td>' if i >= numeric_from else f"<td>{escape(str(c))}</td>"
            for i, c in enumerate(row)
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{h}</tr>{''.join(body)}</table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 100 else f"{v:,.1f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def _strip(items: list[dict]) -> str:
    figs = "".join(
        f"<figure>{_img(it['jpg'], 'image/jpeg', it['caption'])}<figcaption>{escape(it['caption'])}</figcaption></figure>"
        for it in items
    )
    return f'<div class="strip">{figs}</div>'


def _split_pairs(manifest) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for shard in manifest.shards:
        for src, by in (shard.composition or {}).items():
            for split, n in by.items():
                out.setdefault(src, {}).setdefault(split, 0)
                out[src][split] += n
    return out


def render(f: Facts) -> str:
    m = f.manifest
    parts = [f"<h1>uniskill-data report: {escape(str(f.root))}</h1>"]
    parts.append(
        f'<p>{m.totals.episodes:,} episodes, {m.totals.pairs:,} pairs, {m.totals.frames:,} frames in {len(m.shards)} '
        f"shards ({m.totals.bytes / 1e6:,.1f} MB); {m.report.inputs:,} inputs, {len(m.report.skipped):,} skipped, "
        f"{len(m.report.holdout):,} held out; uniskill-data {escape(m.tool.version)}, seed {m.seed}.</p>"
    )

    parts.append("<h2>Sources</h2>")
    splits = _split_pairs(m)
    rows = [
        [s.name, s.kind, s.embodiment, s.episodes, s.skipped, s.frames, s.pairs, s.duration_s / 3600]
        + [splits.get(s.name, {}).get(sp, 0) for sp in SPLITS]
        for s in m.sources
    ]
    head = ["source", "kind", "embodiment", "episodes", "skipped", "frames", "pairs", "hours"]
    parts.append(_table(head + [f"{sp} pairs" for sp in SPLITS], rows, numeric_from=3))
    if any(sh.composition is None for sh in m.shards):
        parts.append('<p class="note">Split sizes: this manifest has no per-shard composition (an older build).</p>')

    parts.append("<h2>Pair offset k</h2>")
    parts.append(_img(plots.k_histograms(m.sources), "image/png", "k histogram per source"))

    parts.append("<h2>Motion</h2>")
    static = ((m.pipeline.get("filters") or {}).get("static") or {}).get("min_motion")
    motion = {n: s.motion for n, s in f.samples.items()}
    parts.append(_img(plots.motion_histogram(motion, static), "image/png", "pair motion histogram"))
    read = ", ".join(f"{escape(n)} {s.episodes}" for n, s in f.samples.items())
    parts.append(
        f'<p class="note">Motion of the stored pairs of the first {f.episodes_per_source} episodes per source '
        f"({read} read): mean absolute difference of 16x16 grey thumbnails, as the static filter measures it.</p>"
    )

    parts.append("<h2>Filters</h2>")
    parts.append(_filters(m))

    parts.append("<h2>Random pairs</h2>")
    for name, s in f.samples.items():
        parts.append(f"<h3>{escape(name)}</h3>")
        parts.append(_strip(s.strip) if s.strip else '<p class="note">no pairs read</p>')

    parts.append("<h2>Rejects</h2>")
    if m.report.rejects is None:
        parts.append('<p class="note">Built without filters.write_rejects: no reject thumbnails.</p>')
    elif not f.rejects:
        parts.append('<p class="note">Nothing was rejected (or rejects/ is missing beside the manifest).</p>')
    for source, by in f.rejects.items():
        for reason, items in sorted(by.items()):
            parts.append(f"<h3>{escape(source)}: {escape(reason)}</h3>{_strip(items)}")

    parts.append("<h2>Depth</h2>")
    parts.append(_depth(m))
    body = "\n".join(parts)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>uniskill-data report</title><style>{CSS}</style></head><body>\n{body}\n</body></html>\n"
    )


def _filters(m) -> str:
    if not m.report.filters:
        return '<p class="note">Built without filters.</p>'
    rows, frames, pairs, episodes = [], {}, {}, {}
    for name, c in m.report.filters.items():
        for level, counts in (("frames", c.frames), ("pairs", c.pairs), ("episodes", c.episodes)):
            for reason, n in sorted(counts.items()):
                rows.append([name, level, reason, n])
        if c.candidate_pairs:  # 0 when every episode of the source was skipped
            share = c.kept_pairs / c.candidate_pairs
            rows.append([name, "pairs", "(kept of candidates)", f"{c.kept_pairs:,} of {c.candidate_pairs:,} ({share:.1%})"])
        for what, counts in ((frames, c.frames), (pairs, c.pairs), (episodes, c.episodes)):
            if counts:  # a bar per source that has one
                what[name] = counts
    out = [_table(["source", "level", "reason", "count"], rows, numeric_from=3)]
    for what, counts in (("pairs", pairs), ("episodes", episodes), ("frames", frames)):
        if any(counts.values()):
            out.append(_img(plots.reason_bars(counts, what), "image/png", f"{what} rejected by reason"))
    return "".join(out)


def _depth(m) -> str:
    rows = []
    for s in m.sources:
        d = (s.extra or {}).get("depth")
        if d:
            rows.append([s.name, float(d["raw_min"]), float(d["raw_max"]), int(d.get("flat_frames", 0))])
    if not rows:
        return '<p class="note">This dataset has no depth maps.</p>'
    counts = m.report.depth or {}
    note = ", ".join(f"{k} {v:,}" for k, v in counts.items())
    return _table(["source", "raw min", "raw max", "flat frames"], rows) + f'<p class="note">Depth frames: {escape(note)}.</p>'
