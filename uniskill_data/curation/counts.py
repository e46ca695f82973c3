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
    old = extra.get("filters") or {"candidate_pairs": 0, "frames": {}, "kept_pairs": 0, "pairs": {}}
    # Every key in sorted order, as the journal (sort_keys) gives them back on a resume: a resumed
    # build's manifest must be byte-identical to an uninterrupted one's.
    total = {"candidate_pairs": int(old["candidate_pairs"]) + int(counts["candidate_pairs"])}
    for level in ("frames", "pairs"):
        merged = dict(old[level])
        for reason, n in counts[level].items():
            merged[reason] = merged.get(reason, 0) + int(n)
        total[level] = dict(sorted(merged.items()))
    total["kept_pairs"] = int(old["kept_pairs"]) + int(counts["kept_pairs"])
    extra["filters"] = {k: total[k] for k in sorted(total)}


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
