"""Mixture weights for the loader: which source each sample comes from.

``weights={"ssv2": 0.3, "libero": 0.7}`` names every source; ``temperature=T`` gives each a
weight proportional to size^(1/T) (T=1 is the natural mix, larger T flattens it, as in
multilingual LM mixing). Sizes are the pairs of the chosen split, from the manifest's per-shard
composition, so nothing is read to plan."""

from __future__ import annotations

from uniskill_data.errors import UniskillError

SPLITS = ("train", "val", "test")


def composition(manifest, what: str) -> list[dict[str, dict[str, int]]]:
    """Every shard's {source: {split: pairs}}; refuses a manifest written before it was recorded."""
    comps = [s.composition for s in manifest.shards]
    if any(c is None for c in comps):
        raise UniskillError(
            f"PairDataset({what}): this dataset's manifest has no per-shard composition (built by an older "
            "uniskill-data); rebuild it to use split= or weights="
        )
    return comps


def source_sizes(comps: list[dict], split: str | None) -> dict[str, int]:
    sizes: dict[str, int] = {}
    for comp in comps:
        for src, by_split in comp.items():
            n = sum(by_split.values()) if split is None else by_split.get(split, 0)
            sizes[src] = sizes.get(src, 0) + n
    return sizes


def resolve_weights(sizes: dict[str, int], weights: dict[str, float] | None, temperature: float | None) -> dict[str, float]:
    """Normalised weights over the sources that have pairs."""
    if weights is not None and temperature is not None:
        raise UniskillError("PairDataset: give weights= or temperature=, not both")
    present = {s: n for s, n in sizes.items() if n > 0}
    if weights is not None:
        unknown = sorted(set(weights) - set(sizes))
        if unknown:
            raise UniskillError(f"PairDataset weights: unknown sources {unknown}; the dataset has {sorted(sizes)}")
        missing = sorted(set(present) - set(weights))
        if missing:
            raise UniskillError(f"PairDataset weights: no weight for {missing} (give 0 to leave a source out)")
        bad = {s: w for s, w in weights.items() if not (float(w) >= 0)}
        if bad:
            raise UniskillError(f"PairDataset weights must be >= 0, got {bad}")
        empty = sorted(s for s, w in weights.items() if w > 0 and s not in present)
        if empty:
            raise UniskillError(f"PairDataset weights: {empty} have no pairs in this split")
        raw = {s: float(w) for s, w in weights.items() if w > 0}
    else:
        t = 1.0 if temperature is None else float(temperature)
        if not t > 0:
            raise UniskillError(f"PairDataset temperature must be > 0, got {temperature}")
        raw = {s: float(n) ** (1.0 / t) for s, n in present.items()}
    total = sum(raw.values())
    if not total > 0:
        raise UniskillError("PairDataset weights: every weight is 0")
    return {s: w / total for s, w in sorted(raw.items())}
