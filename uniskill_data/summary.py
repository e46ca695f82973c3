"""Human-readable summary of a manifest (used by `build` and `info`): what was built, with which
pair settings per source, and the skipped inputs grouped by reason (the manifest keeps each one)."""

from __future__ import annotations

import re
from pathlib import Path

from uniskill_data.shards.manifest import Manifest, SkipEntry

EXAMPLES = 3  # skipped inputs shown per reason
GROUPS = 12  # reasons shown; the rest are counted


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def describe_pairs(p) -> str:
    """One line for a PairsConfig: anchors, k (frames or seconds), skip_front."""
    if p.k_frames is not None:
        k = f"k {p.k_frames} frames"
    else:
        lo, hi = p.k_range
        k = f"k {lo:g} s" if lo == hi else f"k {lo:g}-{hi:g} s"
    if p.mode == "sliding":
        anchors = "sliding (every frame)" if p.stride is None else f"sliding, an anchor every {p.stride} frames"
    elif p.mode == "stride":
        anchors = f"an anchor every {p.stride} frames"
    else:
        anchors = f"{p.n_per_episode} random pairs per episode"
    extra = f", skip_front {p.skip_front:g}" if p.skip_front else ""
    return f"{anchors}, {k}{extra}"


def source_pairs(m: Manifest) -> list[str] | None:
    """What each source was built with, from the manifest's resolved pipeline; None if the
    pipeline cannot be read back (a manifest of another version)."""
    from uniskill_data.config import PairsConfig, merge_pairs

    try:
        base = PairsConfig.model_validate(m.pipeline["pairs"])
        entries = m.pipeline["sources"]
        return [describe_pairs(merge_pairs(base, entries[i].get("pairs"))) for i in range(len(m.sources))]
    except Exception:  # noqa: BLE001 - any mismatch: fall back to the raw pipeline keys
        return None


def _pattern(reason: str) -> str:
    # Reasons that differ only in numbers (frame counts, durations, indices) are one group.
    return re.sub(r"\d+(?:\.\d+)?", "#", reason)


def group_skips(skips: list[SkipEntry]) -> list[tuple[str, str, list[SkipEntry]]]:
    """(source, reason, entries) per (source, reason up to numbers), in order of first occurrence.
    The reason is the entries' own when they all share it, else the pattern with # for numbers."""
    groups: dict[tuple[str, str], list[SkipEntry]] = {}
    for e in skips:
        groups.setdefault((e.source, _pattern(e.reason)), []).append(e)
    out = []
    for (source, pattern), entries in groups.items():
        same = all(e.reason == entries[0].reason for e in entries)
        out.append((source, entries[0].reason if same else pattern, entries))
    return out


def _skip_lines(m: Manifest) -> list[str]:
    skips = m.report.skipped
    lines = [f"\nskipped {len(skips)} of {m.report.inputs} inputs (each one is in manifest.json report.skipped):"]
    groups = group_skips(skips)
    for source, reason, entries in groups[:GROUPS]:
        n = len(entries)
        lines.append(f"  {source}: {n} input{'s' if n != 1 else ''}: {reason}")
        for e in entries[:EXAMPLES]:
            own = f": {e.reason}" if e.reason != reason else ""
            lines.append(f"    {e.path}{f' [{e.episode}]' if e.episode else ''}{own}")
        if n > EXAMPLES:
            lines.append(f"    ... and {n - EXAMPLES} more")
    if len(groups) > GROUPS:
        rest = groups[GROUPS:]
        lines.append(f"  ... {sum(len(g[2]) for g in rest)} more inputs for {len(rest)} other reasons")
    return lines


def summarize(m: Manifest, directory: str | Path) -> str:
    t = m.totals
    p = m.pipeline
    per_source = source_pairs(m)
    lines = [
        f"dataset   {Path(directory).resolve()}",
        f"totals    {t.episodes} episodes, {t.pairs} pairs, {t.frames} frames, {len(m.shards)} shards, {_mb(t.bytes)}",
        f"frames    {p['frames']['size']}px {p['frames']['aspect']} {p['frames']['format']}"
        + (f" (quality {p['frames']['quality']})" if p["frames"]["format"] == "jpg" else " (lossless)"),
    ]
    if per_source is None:
        lines.append(f"pairs     {p['pairs']}, seed {m.seed}")
    elif len(set(per_source)) <= 1:
        lines.append(f"pairs     {per_source[0] if per_source else '-'}, seed {m.seed}")
    else:
        lines.append(f"pairs     per source (below), seed {m.seed}")
    lines += [
        "",
        f"{'source':<20} {'kind':<13} {'embodiment':<12} {'episodes':>8} {'skipped':>7} {'frames':>9} {'pairs':>8} {'hours':>7}",
    ]
    for s in m.sources:
        lines.append(
            f"{s.name:<20} {s.kind:<13} {s.embodiment:<12} {s.episodes:>8} {s.skipped:>7} {s.frames:>9} {s.pairs:>8} {s.duration_s / 3600:>7.3f}"
        )
    if per_source is not None and len(set(per_source)) > 1:
        lines.append("\npairs by source (as built):")
        lines += [f"  {s.name:<20} {text}" for s, text in zip(m.sources, per_source)]
    empty = [s.name for s in m.sources if s.episodes == 0]
    if empty:
        lines.append(f"\nwarning: no episodes from {', '.join(empty)} (see the skipped inputs below)")
    if m.report.depth:
        d = m.report.depth
        if (m.pipeline.get("depth") or {}).get("from") == "source":
            lines.append(f"\ndepth     {d.get('frames', 0)} frames, from the sources' own depth (no model)")
        else:
            lines.append(f"\ndepth     {d.get('frames', 0)} frames: {d.get('computed', 0)} computed, {d.get('cache_hits', 0)} cache hits")
    if m.report.latents:
        d = m.report.latents
        lines.append(("" if m.report.depth else "\n") + f"latents   {d.get('frames', 0)} frames: {d.get('computed', 0)} computed, {d.get('cache_hits', 0)} cache hits"
                     + (f" (VAE {m.latents.model}, {m.latents.dtype} {m.latents.shape})" if m.latents else ""))
    if m.report.skipped:
        lines += _skip_lines(m)
    return "\n".join(lines)
