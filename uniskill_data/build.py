"""Build a dataset: list episodes, run the per-episode task on an engine, write shards, then the
manifest. Resumable: each completed shard is journaled, and a re-run of the same pipeline into
the same directory continues after the last completed shard, producing the same bytes as an
uninterrupted build."""

from __future__ import annotations

import contextlib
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
from uniskill_data.build_outdir import (
    REPORT,
    SPOOL,
    OutDirLock,
    build_record,
    check_out_dir,
    describe_difference,
    discard_our_build,
    our_shard_files,
    read_record,
    write_record,
)
from uniskill_data.build_task import make_sources
from uniskill_data.config import PipelineConfig
from uniskill_data.errors import BuildError, ShardError
from uniskill_data.shards.layout import JOURNAL, MANIFEST
from uniskill_data.shards.manifest import FilterCounts, Manifest, load_manifest, RejectEntry, Report, ShardEntry, SkipEntry, SourceStats, ToolInfo, Totals
from uniskill_data.shards.remote import default_staging, is_remote, open_remote, publish
from uniskill_data.shards.spool import release
from uniskill_data.shards.writer import ShardInfo, ShardWriter
from uniskill_data.sources.base import EpisodeRef, Skipped
from uniskill_data.stats import BuildStats
from uniskill_data.curation.counts import filter_report, split_holdout
from uniskill_data.curation.rejects import RejectStore, discard as discard_rejects
from uniskill_data.curation.segments import split_sample
from uniskill_data.build_task import episode_key
from uniskill_data.stages.filters.rejects import duplicate_thumbnail
from uniskill_data.stages.filters.duplicates import DuplicateIndex

log = logging.getLogger(__name__)


def build_hash(cfg: PipelineConfig, refs: list[EpisodeRef]) -> str:
    """Identifies a build: pipeline, tool version and the exact list of inputs. A partial build
    resumes only if this matches."""
    h = hashlib.sha256(json.dumps({"pipeline": cfg.resolved(), "version": __version__}, sort_keys=True).encode())
    for r in refs:
        h.update(f"\0{_ref_id(r)}".encode())
    return h.hexdigest()


def _ref_id(r: EpisodeRef) -> str:
    return f"{r.source_index}\0{r.key}\0{r.path}"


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

    def rewrite(self, lines: list[dict]) -> None:
        """Replace the journal by exactly ``lines`` (atomically), dropping any torn tail."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text("".join(json.dumps(x, sort_keys=True) + "\n" for x in lines))
        os.replace(tmp, self.path)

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


def _prepare_out(out: Path, phash: str, overwrite: bool, journal: _Journal, record: dict) -> list[dict]:
    """Decide between a fresh build and a resume (the out-dir lock is held); returns the intact
    journal lines to resume from. Touches nothing a finished dataset's readers use (the
    manifest) unless work remains, and deletes only files a build of ours wrote."""
    if overwrite:
        discard_our_build(out)
        discard_rejects(out)
    lines = journal.load()
    complete = (out / MANIFEST).exists()
    if (complete and not lines) or (lines and lines[0].get("pipeline_hash") != phash):
        old = read_record(out)
        if complete:
            state = "a complete build"
        else:
            total = ((old or {}).get("inputs") or {}).get("count", "?")
            state = f"a partial build ({lines[-1].get('next_unit', 0)} of {total} episodes done; it was killed or failed)"
        if lines:
            why = f"that differs from this one: {describe_difference(old, record)}"
        else:
            why = f"with no journal ({JOURNAL}) to resume or check it against ({describe_difference(old, record)})"
        raise BuildError(f"{out} holds {state} {why}; pass --overwrite to replace it, or choose another --out")
    # Keep the journaled shards that are intact; drop everything after the first bad one.
    good = []
    for line in lines:
        shard = line.get("shard")
        if shard is not None:
            p = out / shard["path"]
            if not (p.exists() and p.stat().st_size == shard["bytes"] and _file_sha256(p) == shard["sha256"]):
                log.warning("journaled shard %s is missing or changed; rebuilding from there", p)
                break
        good.append(line)
    keep = {line["shard"]["path"] for line in good if line.get("shard")}
    for p in our_shard_files(out):  # an unjournaled tail of ours; never anyone else's file
        if p.relative_to(out).as_posix() not in keep:
            p.unlink()
    shutil.rmtree(out / SPOOL, ignore_errors=True)  # episodes in flight when the last run died
    if lines or journal.path.exists():
        journal.rewrite(good)  # also cuts a line torn by a kill, so later appends stay readable
    write_record(out, record)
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
    engine_options: dict | None = None,
    staging: str | Path | None = None,
) -> Manifest:
    """``engine_options``: the Ray engine's ``address`` and ``gpus_per_depth_actor``. ``out`` may
    be an object-store URI (``s3://...``): the build is staged in ``staging`` (default: under the
    cache) and published there, the manifest last (shards/remote.py)."""
    if is_remote(out):
        url = str(out)
        open_remote(url)  # a bad URI or bucket answers before any work
        local = Path(staging).expanduser() if staging is not None else default_staging(url)
        manifest = run_build(cfg, local, workers=workers, engine=engine, overwrite=overwrite, progress=progress,
                             depth_cache=depth_cache, engine_options=engine_options)
        publish(local, url, [(s.path, s.sha256) for s in manifest.shards])
        return manifest
    out = Path(out)
    check_out_dir(out, overwrite)
    refs, listing_skips = list_units(cfg)
    phash = build_hash(cfg, refs)
    record = build_record(cfg.resolved(), __version__, [_ref_id(r) for r in refs])
    out.mkdir(parents=True, exist_ok=True)
    opts = dict(engine_options or {})
    with OutDirLock(out), _runtime(engine, workers, opts):
        return _build_locked(cfg, out, refs, listing_skips, phash, record, workers=workers, engine=engine,
                             overwrite=overwrite, progress=progress, depth_cache=depth_cache, opts=opts)


def _build_locked(cfg, out, refs, listing_skips, phash, record, *, workers, engine, overwrite, progress, depth_cache, opts):
    journal = _Journal(out, phash)
    resumed = _prepare_out(out, phash, overwrite, journal, record)
    stats = BuildStats(
        [
            SourceStats(name=o.label, kind=o.kind, path=o.path, embodiment=o.embodiment)
            for o in cfg.sources
        ]
    )
    skipped: list[tuple[int, SkipEntry]] = []  # (unit, entry), in unit order
    # Per model stage (depth, latents): its counters, summed over written episodes and journaled.
    model_counts = {n: {"frames": 0, "computed": 0, "cache_hits": 0} for n in MODEL_STAGES if getattr(cfg, n, None)}
    dedup = DuplicateIndex(cfg.filters.duplicates if cfg.filters else None)
    rejects = RejectStore(out, bool(cfg.filters and cfg.filters.write_rejects))
    start, shards = 0, []
    if resumed:
        last = resumed[-1]
        start = last["next_unit"]
        stats = BuildStats.from_json(last["stats"])
        skipped = [(u, SkipEntry.model_validate(e)) for u, e in last["skipped"]]
        model_counts = {name: dict(last.get(name) or c) for name, c in model_counts.items()}
        dedup = DuplicateIndex(dedup.cfg, last.get("dedup"))
        rejects = RejectStore(out, rejects.enabled, last.get("rejects"))
        shards = [ShardInfo(**line["shard"]) for line in resumed if line.get("shard")]
        if start == len(refs) and (out / MANIFEST).exists():
            try:
                manifest, _ = load_manifest(out)
                log.info("%s is complete and intact; nothing to do", out)
                return manifest
            except ShardError:
                pass  # rewrite it below
        log.info("resuming %s after %d complete shards (%d/%d episodes done)", out, len(shards), start, len(refs))
    else:
        for si, entry in listing_skips:
            stats.add_skip(si)
    (out / MANIFEST).unlink(missing_ok=True)  # work remains: no manifest may outlive the old tail

    if not refs:
        _fail_all(out, listing_skips, "no episodes found in any source")

    spool = out / SPOOL / str(os.getpid())  # this run's in-flight episodes (shards/spool.py)
    eng = _engine(engine, workers, spool)
    writer = ShardWriter(out, cfg.shards.max_bytes, first_index=len(shards))
    stages = _model_stages(cfg, depth_cache, spool, engine, opts)
    # Every unit's outcomes in unit order: (unit, source, skip entry, or for a sample whether it
    # is its unit's last (a split episode yields several), a skip's reject thumbnails). The model
    # stages read ahead, so outcomes are settled only as the writer reaches them; that keeps the
    # journal's counts consistent with its `next_unit` whatever is in flight, and a shard closes
    # (and the journal moves on) only between units.
    outcomes: deque[tuple[int, int, SkipEntry | bool, list | None]] = deque()

    def samples() -> Iterator:
        for res in eng.map(cfg.resolved(), ((i, refs[i]) for i in range(start, len(refs)))):
            bar.update(1)
            if res.skip is not None:
                entry = SkipEntry.model_validate(res.skip)
                log.warning("skipping %s [%s]: %s", entry.path, entry.episode, entry.reason)
                outcomes.append((res.unit, res.source_index, entry, (res.aside or {}).get("rejects")))
                continue
            sample = res.sample
            dup = dedup.check(sample.meta["source"], sample.meta["episode_id"], (sample.meta.get("filters") or {}).get("phash"), res.unit)
            if dup is not None:  # in build order, so the first copy is kept at any worker count; before depth, so
                # a duplicate's frames get no depth computed
                entry = SkipEntry(source=sample.meta["source"], path=sample.meta["path"], episode=sample.meta["episode_id"], reason=dup)
                thumbs = duplicate_thumbnail(sample) if rejects.enabled else None
                outcomes.append((res.unit, res.source_index, entry, thumbs))
                release(sample)  # its spooled frames are never written
                continue
            parts = split_sample(sample)  # itself, or its shots (scene_cut.split_episodes)
            for part in (p for p in parts if isinstance(p, dict)):  # shots with no pair, settled first
                entry = SkipEntry(source=sample.meta["source"], path=sample.meta["path"], **part)
                outcomes.append((res.unit, res.source_index, entry, None))
            kept = [p for p in parts if not isinstance(p, dict)]
            for i, part in enumerate(kept):
                outcomes.append((res.unit, res.source_index, i == len(kept) - 1, None))
                yield part

    def settle_skips() -> None:
        while outcomes and isinstance(outcomes[0][2], SkipEntry):
            unit, source_index, entry, thumbs = outcomes.popleft()
            rejects.add(entry.source, episode_key(unit), entry.episode or entry.path, thumbs)
            skipped.append((unit, entry))
            stats.add_skip(source_index)

    def journal_line(info: ShardInfo | None, next_unit: int) -> dict:
        return {
            "pipeline_hash": phash,
            "shard": asdict(info) if info is not None else None,
            "next_unit": next_unit,
            "stats": stats.to_json(),
            "skipped": [(u, e.model_dump(mode="json")) for u, e in skipped],
            **{name: dict(c) for name, c in model_counts.items()},
            "dedup": dedup.state(before=next_unit),
            "rejects": rejects.state(),
        }

    show = sys.stderr.isatty() if progress is None else progress
    bar = _progress(len(refs), start, show)
    stream = samples()
    chain = [stream]
    for st in stages:  # depth, then latents: each reads ahead of the writer on its own
        stream = st.process(stream)
        chain.append(stream)
    last_journaled = start
    try:
        for sample in stream:
            settle_skips()
            unit, source_index, unit_done, _ = outcomes.popleft()
            writer.write(sample)
            release(sample)
            rejects.add(sample.meta["source"], sample.key, sample.meta["episode_id"], sample.aside.get("rejects"))
            stats.add_episode(source_index, sample)
            for name, c in model_counts.items():
                for k in c:
                    c[k] += sample.counters.get(f"{name}_{k}", 0)
            if writer.shard_is_full and unit_done:  # close after the episode (all its shots) that filled it
                shards.append(writer.close_shard())
                journal.append(journal_line(shards[-1], unit + 1))
                last_journaled = unit + 1
        settle_skips()
        info = writer.close_shard()
        if info is not None:
            shards.append(info)
        if info is not None or last_journaled < len(refs):  # trailing skips need a line too
            journal.append(journal_line(info, len(refs)))
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
        # Close the generator chain first: it shuts the worker pool down while the lock is still
        # held, so no worker writes a spool file after the cleanup below.
        for gen in reversed(chain):
            gen.close()
        for st in stages:
            st.close()
        shutil.rmtree(spool, ignore_errors=True)

    all_skips = [e for _, e in listing_skips] + [e for _, e in skipped]
    if not shards:
        # Nothing to resume from: a re-run after fixing the inputs must read them again.
        journal.path.unlink(missing_ok=True)
        _fail_all(out, [(0, e) for e in all_skips], "every input failed")
    real_skips, held_out = split_holdout(all_skips)
    report = Report(inputs=len(refs) + len(listing_skips), skipped=real_skips, holdout=held_out)
    if cfg.filters is not None:
        report.filters = {k: FilterCounts(**v) for k, v in filter_report(stats.sources, all_skips).items()}
    index = rejects.finish()
    if index is not None:
        report.rejects = {s: {r: [RejectEntry(**e) for e in es] for r, es in by.items()} for s, by in index.items()}
    if cfg.depth is not None:
        # Counted per written episode (and journaled), so a resumed build reports all its frames.
        report.depth = model_counts["depth"]
    if cfg.latents is not None:
        report.latents = model_counts["latents"]
    manifest = Manifest(
        tool=ToolInfo(version=__version__),
        seed=cfg.pairs.seed,
        pipeline=cfg.resolved(),
        # Key order as a resumed build has it (the journal stores its stats with sorted keys), so an
        # interrupted build's manifest is byte-identical to an uninterrupted one's.
        sources=[src.model_copy(update={"extra": _sorted_keys(src.extra)}) for src in stats.sources],
        shards=[ShardEntry(**asdict(s)) for s in shards],
        totals=Totals(
            episodes=sum(s.episodes for s in shards),
            pairs=sum(s.pairs for s in shards),
            frames=sum(s.frames for s in shards),
            bytes=sum(s.bytes for s in shards),
        ),
        report=report,
        latents=next((st.info() for st in stages if st.name == "latents"), None),
    )
    (out / REPORT).unlink(missing_ok=True)  # a failed earlier build's report no longer applies
    manifest.write(out)
    return manifest


def _fail_all(out: Path, skips, why: str):
    report = out / REPORT
    report.write_text(json.dumps([e.model_dump(mode="json") for _, e in skips], indent=1) + "\n")
    lines = "\n".join(f"  {e.path}{f' [{e.episode}]' if e.episode else ''}: {e.reason}" for _, e in skips[:20])
    more = f"\n  ... and {len(skips) - 20} more" if len(skips) > 20 else ""
    raise BuildError(f"{why}; nothing was built. Skipped inputs (also in {report}):\n{lines}{more}")


def _engine(name: str, workers: int | None, spool: Path):
    if name == "embedded":
        from uniskill_data.engines.embedded import EmbeddedEngine

        return EmbeddedEngine(workers, spool_dir=str(spool))
    if name == "ray":
        from uniskill_data.engines.ray import RayEngine

        return RayEngine(workers, spool_dir=str(spool))
    raise BuildError(f"unknown engine {name!r}; available: embedded, ray")


def _sorted_keys(value):
    if isinstance(value, dict):
        return {k: _sorted_keys(value[k]) for k in sorted(value)}
    if isinstance(value, list):
        return [_sorted_keys(v) for v in value]
    return value


def _runtime(engine: str, workers: int | None, opts: dict):
    """The engine's runtime for the whole build (Ray: started or joined here, stopped after)."""
    if engine != "ray":
        return contextlib.nullcontext()
    from uniskill_data.engines.ray import RayRuntime

    return RayRuntime(opts.get("address"), workers)


MODEL_STAGES = ("depth", "latents")  # pipeline keys of the per-frame model stages, in the order they run


def _model_stages(cfg: PipelineConfig, cache_dir, spool: Path, engine: str = "embedded",
                  opts: dict | None = None) -> list:
    """The per-frame model stages the pipeline asks for, in the order they run. They share one
    cache directory (their entries differ by model fingerprint and variant). On Ray, depth's
    forward passes run on a pool of actors (engines/ray_depth.py); latents run in the driver."""
    stages = []
    try:
        # Source depth (depth.from: source) is stored by the encoder in the worker
        # (stages/depth_source.py): no model, no cache, no stage here.
        if getattr(cfg, "depth", None) is not None and cfg.depth.from_ != "source":
            if engine == "ray":
                from uniskill_data.engines.ray_depth import RayDepthStage

                stages.append(RayDepthStage(cfg.depth, cache_dir, spool_dir=spool,
                                            gpus_per_actor=(opts or {}).get("gpus_per_depth_actor")))
            else:
                from uniskill_data.stages.depth import DepthStage

                stages.append(DepthStage(cfg.depth, cache_dir, spool_dir=spool))
        if getattr(cfg, "latents", None) is not None:
            from uniskill_data.stages.latents import LatentsStage

            stages.append(LatentsStage(cfg.latents, cache_dir, spool_dir=spool))
    except BaseException:
        for st in stages:
            st.close()
        raise
    return stages
