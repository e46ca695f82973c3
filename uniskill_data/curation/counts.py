"""Every filter rejection counted under its reason, per source, for the manifest's report.

Frame and pair counts come with each built episode (``meta.filters.counts``) and are added up in
the source's stats (journaled, so a resumed build counts them all); episode counts come from the
skip reasons, which the filters word as ``filtered (<reason>): ...``."""

from __future__ import annotations

import re

from uniskill_data.curation.episode import HELD_OUT

_FILTERED = re.compile(r"^filtered \(([a-z_ ]+)\)")


def add_episode_counts(extra: dict, meta: dict) -> None:
    """Add one built episode's filter counts to its source's ``stats.extra``."""
    counts = (meta.get("filters") or {}).get("counts")
    if not counts:
        return
    total = extra.setdefault("filters", {"frames": {}, "pairs": {}, "candidate_pairs": 0, "kept_pairs": 0})
    for level in ("frames", "pairs"):
        for reason, n in counts[level].items():
            total[level][reason] = total[level].get(reason, 0) + int(n)
    total["candidate_pairs"] += int(counts["candidate_pairs"])
    total["kept_pairs"] += int(counts["kept_pairs"])


def filter_reason(skip_reason: str) -> str | None:
    m = _FILTERED.match(skip_reason)
    return m.group(1) if m else None


def filter_report(sources, skips) -> dict[str, dict]:
    """{source: {frames, pairs, episodes: {reason: n}, candidate_pairs, kept_pairs}}; only
    sources that any filter touched."""
    out: dict[str, dict] = {}
    for s in sources:
        f = (s.extra or {}).get("filters")
        if f:
            out[s.name] = {**f, "frames": dict(f["frames"]), "pairs": dict(f["pairs"]), "episodes": {}}
    for e in skips:
        reason = filter_reason(e.reason)
        if reason is None:
            continue
        entry = out.setdefault(e.source, {"frames": {}, "pairs": {}, "episodes": {}, "candidate_pairs": 0, "kept_pairs": 0})
        entry["episodes"][reason] = entry["episodes"].get(reason, 0) + 1
    return out


def split_holdout(skips: list) -> tuple[list, list]:
    """(real skips, held-out episodes): held-out prompts are no failure, and are listed apart."""
    held = [e for e in skips if e.reason.startswith(HELD_OUT)]
    return [e for e in skips if not e.reason.startswith(HELD_OUT)], held
