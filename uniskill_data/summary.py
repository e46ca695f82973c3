"""Human-readable summary of a manifest (used by `build` and `info`)."""

from __future__ import annotations

from pathlib import Path

from uniskill_data.shards.manifest import Manifest


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def summarize(m: Manifest, directory: str | Path) -> str:
    t = m.totals
    p = m.pipeline
    k = p["pairs"]["k_seconds"]
    lines = [
        f"dataset   {Path(directory).resolve()}",
        f"totals    {t.episodes} episodes, {t.pairs} pairs, {t.frames} frames, {len(m.shards)} shards, {_mb(t.bytes)}",
        f"frames    {p['frames']['size']}px {p['frames']['aspect']} {p['frames']['format']}"
        + (f" (quality {p['frames']['quality']})" if p["frames"]["format"] == "jpg" else " (lossless)"),
        f"pairs     k_seconds {k}, seed {m.seed}",
        "",
        f"{'source':<20} {'kind':<13} {'embodiment':<12} {'episodes':>8} {'skipped':>7} {'frames':>9} {'pairs':>8} {'hours':>7}",
    ]
    for s in m.sources:
        lines.append(
            f"{s.name:<20} {s.kind:<13} {s.embodiment:<12} {s.episodes:>8} {s.skipped:>7} {s.frames:>9} {s.pairs:>8} {s.duration_s / 3600:>7.3f}"
        )
    if m.report.depth:
        d = m.report.depth
        lines.append(f"\ndepth     {d.get('frames', 0)} frames: {d.get('computed', 0)} computed, {d.get('cache_hits', 0)} cache hits")
    if m.report.skipped:
        lines.append(f"\nskipped {len(m.report.skipped)} of {m.report.inputs} inputs:")
        for e in m.report.skipped[:10]:
            lines.append(f"  {e.path}{f' [{e.episode}]' if e.episode else ''}: {e.reason}")
        if len(m.report.skipped) > 10:
            lines.append(f"  ... {len(m.report.skipped) - 10} more in manifest.json report.skipped")
    return "\n".join(lines)
