"""The per-episode work unit, shared by every engine: open the episode, draw pairs, decode and
encode its frames. Any failure of one episode becomes a skip record, never a failed build."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from uniskill_data.config import PipelineConfig
from uniskill_data.curation.episode import curated
from uniskill_data.errors import SourceError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.shards.spool import SpoolWriter
from uniskill_data.sources import Source, source_class
from uniskill_data.sources.base import EpisodeRef
from uniskill_data.stages.encode import EncodeEpisode

log = logging.getLogger(__name__)


@dataclass
class UnitResult:
    unit: int
    source_index: int
    sample: EpisodeSample | None = None
    skip: dict | None = None  # SkipEntry fields
    aside: dict | None = None  # a skipped episode's report material (filters.write_rejects)


def make_sources(cfg: PipelineConfig) -> list[Source]:
    return [source_class(o.kind)(o, i) for i, o in enumerate(cfg.sources)]


def episode_key(unit: int) -> str:
    """The WebDataset ``__key__`` of the unit-th episode (no dots: WebDataset splits on them)."""
    return f"e{unit:08d}"


class EpisodeTask:
    """``spool_dir``: write each episode's encoded frames to a spool file there as they are made
    (see shards/spool.py) instead of holding them in the sample."""

    def __init__(self, cfg: PipelineConfig, spool_dir: str | Path | None = None):
        self.sources = make_sources(cfg)
        from_source = cfg.depth is not None and cfg.depth.from_ == "source"
        self.encoders = [
            curated(EncodeEpisode(cfg.frames, cfg.pairs_for(o), kind=o.kind, source_depth=from_source), cfg)
            for o in cfg.sources
        ]
        self.spool_dir = Path(spool_dir) if spool_dir is not None else None

    @classmethod
    def from_pipeline(cls, pipeline: dict, spool_dir: str | Path | None = None) -> EpisodeTask:
        return cls(PipelineConfig.model_validate(pipeline), spool_dir)

    def __call__(self, unit: int, ref: EpisodeRef) -> UnitResult:
        source = self.sources[ref.source_index]
        key = episode_key(unit)
        sink = SpoolWriter(self.spool_dir / f"{key}.frames") if self.spool_dir is not None else None
        aside = None
        try:
            episode = source.open_episode(ref)
            if sink is None:
                sample = self.encoders[ref.source_index](episode, key)
            else:
                sample = self.encoders[ref.source_index](episode, key, sink=sink)
                sample.frames = sink.finish()
            return UnitResult(unit, ref.source_index, sample=sample)
        except SourceError as exc:
            reason, aside = exc.reason, getattr(exc, "aside", None)
        except Exception as exc:  # a decoder or library failure on one bad input must not stop the build
            log.debug("unexpected error on %s", ref, exc_info=True)
            reason = f"{type(exc).__name__}: {exc}"
        if sink is not None:
            sink.discard()
        return UnitResult(
            unit, ref.source_index, skip={"source": source.label, "path": ref.path, "episode": ref.key, "reason": reason},
            aside=aside,
        )
