"""The curation step of one episode, wrapped around its encoder: held-out prompts and short
episodes are refused before anything is decoded, the filters run on the stored frames, and the
episode gets its split. With no ``filters:``, ``splits:`` or ``holdout:`` it is the bare encoder,
so such builds are byte-identical to builds without curation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uniskill_data.errors import SourceError
from uniskill_data.episode import Episode
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.curation.splits import HoldoutConfig, SplitsConfig, assign_split, group_key, holdout_reason
from uniskill_data.stages.filters.config import FiltersConfig
from uniskill_data.stages.filters.min_duration import too_short
from uniskill_data.stages.filters.stage import filter_sample

HELD_OUT = "held out"  # the prefix of a held-out episode's reason: the build lists these apart


class HeldOut(SourceError):
    """An episode matched ``holdout:``: built into no split, listed in the manifest."""


@dataclass(frozen=True)
class CuratedEncoder:
    encode: object  # stages.encode.EncodeEpisode
    filters: FiltersConfig | None
    splits: SplitsConfig | None
    holdout: HoldoutConfig | None

    def __call__(self, episode: Episode, key: str, sink=None) -> EpisodeSample:
        where = {"path": episode.path, "episode": episode.id}
        if self.holdout is not None:
            why = holdout_reason(episode.source, episode.id, episode.language, self.holdout)
            if why:
                raise HeldOut(why, **where)
        f = self.filters
        if f is not None and f.min_duration is not None:
            why = too_short(np.asarray(episode.timestamps, dtype=np.float64), f.min_duration)
            if why:
                raise SourceError(why, **where)
        if sink is None:
            sample = self.encode(episode, key)
        else:  # a spooled build: close the spool first, since the filters read the stored frames back
            sample = self.encode(episode, key, sink=sink)
            sample.frames = sink.finish()
        if f is not None and f.frame_level:
            try:
                sample = filter_sample(sample, f, self.encode.pairs, self.encode.frames.size)
            except SourceError as exc:
                named = SourceError(exc.reason, **where)
                named.aside = getattr(exc, "aside", None)  # reject thumbnails of a wholly rejected episode
                raise named from None
        if self.splits is not None:
            try:
                group = group_key(episode.id, sample.meta.get("extra") or {}, self.splits)
            except KeyError as exc:
                raise SourceError(str(exc.args[0]), **where) from None
            sample.meta["split"] = assign_split(episode.source, group, self.splits)
        return sample


def curated(encoder, cfg) -> object:
    """``encoder`` with the pipeline's curation around it (itself when there is none)."""
    filters, splits, holdout = getattr(cfg, "filters", None), getattr(cfg, "splits", None), getattr(cfg, "holdout", None)
    if not ((filters is not None and filters.any) or splits is not None or holdout is not None):
        return encoder
    return CuratedEncoder(encoder, filters, splits, holdout)
