"""Build a dataset: list episodes, run the per-episode task on an engine, write shards, then the
manifest. Resumable: each completed shard is journaled, and a re-run of the same pipeline into
the same directory continues after the last completed shard, producing the same bytes as an
uninterrupted build."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import sys
from collections import deque
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

from uniskill_data import __version__
from uniskill_data.build_task import UnitResult, make_sources
from uniskill_data.config import PipelineConfig
from uniskill_data.errors import BuildError
from uniskill_data.shards.layout import JOURNAL, MANIFEST, SHARD_DIR
from uniskill_data.shards.manifest import Manifest, Report, ShardEntry, SkipEntry, SourceStats, ToolInfo, Totals
from uniskill_data.shards.writer import ShardInfo, ShardWriter
from uniskill_data.sources.base import EpisodeRef, Skipped
from uniskill_data.stats import BuildStats

log = logging.getLogger(__name__)


def build_hash(cfg: PipelineConfig, refs: list[EpisodeRef]) -> str:
    """Identifies a build: pipeline, tool version and the exact list of inputs. A partial build
    resumes only if this matches."""
    h = hashlib.sha256(json.dumps({"pipeline": cfg.resolved(), "version": __version__}, sort_keys=True).encode())
    for r in refs:
        h.update(f"\0{r.source_index}\0{r.key}\0{r.path}".encode())
    return h.hexdigest()


def list_units(cfg: PipelineConfig) -> tuple[list[EpisodeRef], list[tuple[int, SkipEntry]]]:
    """Every episode of every source, in pipeline order, plus the inputs that failed listing."""
    refs, skipped = [], []
    for src in make_sources(cfg):
        n = 0
        for item in src.list_episodes():
            if isinstance(item, Skipped):
                skipped.append((src.source_index, SkipEntry(source=src.label, path=item.path, episode=item.episode, reason=item.reason)))
                log.warning("skipping %s%s: %s", item.path, f" [{item.episode}]" if item.episode else "", item.reason)
                continue
            refs.append(item)
            n += 1
    return refs, skipped


class _Journal:
    """``.build/journal.jsonl``: one line per completed shard, appended and fsynced."""

    def __init__(self, out: Path, phash: str):
        self.path = out / JOURNAL
        self.phash = phash

    def load(self) -> list[dict]:
        if not self.path.exists():
            return []
        lines = []
        for raw in self.path.read_text().splitlines():
            try:
                lines.append(json.loads(raw))
            except json.JSONDecodeError:
                break  # a line torn by a kill: everything before it is intact
        return lines

    def append(self, entry: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(entry, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())


def _file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _prepare_out(out: Path, phash: str, overwrite: bool, journal: _Journal) -> list[dict]:
    """Decide between a fresh build and a resume; returns the journal lines to resume from."""
    if overwrite and out.exists():
        for name in (MANIFEST, SHARD_DIR, ".build"):
            p = out / name
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    lines = journal.load()
    if (out / MANIFEST).exists() and not lines:
        raise BuildError(f"{out} already holds a finished dataset; pass --overwrite to rebuild it")
    if lines and lines[0].get("pipeline_hash") != phash:
        raise BuildError(
            f"{out} holds a partial build of a different pipeline, tool version or input list; "
            "pass --overwrite to discard it, or choose another --out"
        )
    if (out / MANIFEST).exists():
        (out / MANIFEST).unlink()  # rebuilding the tail: the old manifest must not outlive it
    # Keep the journaled shards that are intact; drop everything after the first bad one.
    good = []
    for line in lines:
        p = out / line["shard"]["path"]
        if p.exists() and p.stat().st_size == line["shard"]["bytes"] and _file_sha256(p) == line["shard"]["sha256"]:
            good.append(line)
        else:
            log.warning("journaled shard %s is missing or changed; rebuilding from there", p)
            break
    keep = {line["shard"]["path"] for line in good}
    for p in sorted((out / SHARD_DIR).glob("*")) if (out / SHARD_DIR).exists() else []:
        rel = p.relative_to(out).as_posix()
        if rel not in keep:
            p.unlink()
    if len(good) != len(lines):
        journal.path.write_text("".join(json.dumps(x, sort_keys=True) + "\n" for x in good))
    return good


def _progress(total: int, initial: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="ep", desc="build", disable=not enabled, file=sys.stderr, dynamic_ncols=True)


def run_build(
    cfg: PipelineConfig,
    out: str | Path,
    *,
    workers: int | None = None,
    engine: str = "embedded",
    overwrite: bool = False,
    progress: bool | None = None,
    depth_cache: str | Path | None = None,
) -> Manifest:
    out = Path(out)
    refs, listing_skips = list_units(cfg)
    phash = build_hash(cfg, refs)
    journal = _Journal(out, phash)
    resumed = _prepare_out(out, phash, overwrite, journal)
    stats = BuildStats(
        [
            SourceStats(name=o.label, kind=o.kind, path=o.path, embodiment=o.embodiment)
            for o in cfg.sources
        ]
    )
    skipped: list[tuple[int, SkipEntry]] = []  # (unit or -1 for listing, entry)
    start, shards = 0, []
    if resumed:
        last = resumed[-1]
        start = last["next_unit"]
        stats = BuildStats.from_json(last["stats"])
        skipped = [(u, SkipEntry.model_validate(e)) for u, e in last["skipped"]]
        shards = [ShardInfo(**line["shard"]) for line in resumed]
        log.info("resuming %s after %d complete shards (%d/%d episodes done)", out, len(shards), start, len(refs))
    else:
        for si, entry in listing_skips:
            stats.add_skip(si)

    if not refs:
        _fail_all(out, listing_skips, "no episodes found in any source")

    eng = _engine(engine, workers)
    writer = ShardWriter(out, cfg.shards.max_bytes, first_index=len(shards))
    depth = _depth_stage(cfg, depth_cache)
    # (unit, source) of each sample handed to the (order-preserving) depth stage, oldest first
    pending_units: deque[tuple[int, int]] = deque()

    def results() -> Iterator[UnitResult]:
        yield from eng.map(cfg.resolved(), ((i, refs[i]) for i in range(start, len(refs))))

    def samples():
        for res in results():
            bar.update(1)
            if res.skip is not None:
                entry = SkipEntry.model_validate(res.skip)
                log.warning("skipping %s [%s]: %s", entry.path, entry.episode, entry.reason)
                skipped.append((res.unit, entry))
                stats.add_skip(res.source_index)
                continue
            pending_units.append((res.unit, res.source_index))
            yield res.sample

    show = sys.stderr.isatty() if progress is None else progress
    bar = _progress(len(refs), start, show)
    stream = depth.process(samples()) if depth is not None else samples()
    try:
        for sample in stream:
            unit, source_index = pending_units.popleft()
            writer.write(sample)
            stats.add_episode(source_index, sample)
            if writer.shard_is_full:  # close right after the episode that filled it
                info = writer.close_shard()
                shards.append(info)
                journal.append(_journal_line(phash, info, unit + 1, stats, skipped))
        info = writer.close_shard()
        if info is not None:
            shards.append(info)
            journal.append(_journal_line(phash, info, len(refs), stats, skipped))
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
        if depth is not None:
            depth.close()

    all_skips = [e for _, e in listing_skips] + [e for _, e in skipped]
    if not shards:
        _fail_all(out, [(0, e) for e in all_skips], "every input failed")
    report = Report(inputs=len(refs) + len(listing_skips), skipped=all_skips)
    if depth is not None:
        report.depth = {k: int(depth.stats[k]) for k in ("frames", "computed", "cache_hits")}
    manifest = Manifest(
        tool=ToolInfo(version=__version__),
        seed=cfg.pairs.seed,
        pipeline=cfg.resolved(),
        sources=stats.sources,
        shards=[ShardEntry(**asdict(s)) for s in shards],
        totals=Totals(
            episodes=sum(s.episodes for s in shards),
            pairs=sum(s.pairs for s in shards),
            frames=sum(s.frames for s in shards),
            bytes=sum(s.bytes for s in shards),
        ),
        report=report,
    )
    manifest.write(out)
    return manifest


def _journal_line(phash: str, info: ShardInfo, next_unit: int, stats: BuildStats, skipped) -> dict:
    return {
        "pipeline_hash": phash,
        "shard": asdict(info),
        "next_unit": next_unit,
        "stats": stats.to_json(),
        "skipped": [(u, e.model_dump(mode="json")) for u, e in skipped if u < next_unit],
    }


def _fail_all(out: Path, skips, why: str):
    report = out / "report.json"
    report.write_text(json.dumps([e.model_dump(mode="json") for _, e in skips], indent=1) + "\n")
    lines = "\n".join(f"  {e.path}{f' [{e.episode}]' if e.episode else ''}: {e.reason}" for _, e in skips[:20])
    more = f"\n  ... and {len(skips) - 20} more" if len(skips) > 20 else ""
    raise BuildError(f"{why}; nothing was built. Skipped inputs (also in {report}):\n{lines}{more}")


def _engine(name: str, workers: int | None):
    if name == "embedded":
        from uniskill_data.engines.embedded import EmbeddedEngine

        return EmbeddedEngine(workers)
    raise BuildError(f"unknown engine {name!r}; available: embedded")


def _depth_stage(cfg: PipelineConfig, cache_dir):
    depth_cfg = getattr(cfg, "depth", None)
    if depth_cfg is None:
        return None
    from uniskill_data.stages.depth import DepthStage

    return DepthStage(depth_cfg, cache_dir)
