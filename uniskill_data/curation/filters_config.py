"""The ``filters:`` pipeline key (schema: no stage imports): one typed model per filter, every one optional.

A filter is on when its key is present (``filters: {static: {}}`` turns ``static`` on with its
defaults) and off when absent or ``null``. Defaults were checked on the real videos in
``../shared/data`` (see the README's Curation section): under them those clips keep their pairs.
Thresholds are on 32x32 grey thumbnails of the *stored* frames (0-255 grey levels), so they do
not depend on the source resolution.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ExposureFilter(_Strict):
    """Frame-level: too dark or too bright (mean luma), or mostly clipped pixels."""

    min_luma: float = Field(default=16.0, ge=0, le=255, description="Mean grey level below this: too dark.")
    max_luma: float = Field(default=240.0, ge=0, le=255, description="Mean grey level above this: too bright.")
    max_clipped: float = Field(
        default=0.6, gt=0, le=1, description="Fraction of pixels at <= 4 or >= 251 above this: blown out or crushed."
    )

    @model_validator(mode="after")
    def _order(self) -> ExposureFilter:
        if self.min_luma >= self.max_luma:
            raise ValueError(f"min_luma ({self.min_luma}) must be below max_luma ({self.max_luma})")
        return self


class FrozenFilter(_Strict):
    """Frame-level: a frame (near-)identical to the one before it, as a stalled camera repeats."""

    max_diff: float = Field(
        default=0.02, ge=0, description="Mean absolute grey difference to the previous frame at or below this: frozen."
    )


class StaticFilter(_Strict):
    """Pair-level: too little motion between t and t+k (mean absolute grey difference of 16x16
    thumbnails, stored with the episode so the loader's redraw applies the same test)."""

    min_motion: float = Field(default=1.0, ge=0, description="Pairs whose thumbnails differ by less than this are static.")


class SceneCutFilter(_Strict):
    """Pair-level: a shot boundary or abrupt viewpoint jump between t and t+k. A cut is found
    between consecutive frames by colour-histogram distance or a grey-level jump."""

    max_hist_distance: float = Field(
        default=0.2, gt=0, le=1, description="Colour histogram distance (0-1) between consecutive frames above this: a cut."
    )
    max_jump: float = Field(
        default=40.0, gt=0, description="Mean absolute grey difference between consecutive frames above this: a jump."
    )
    split_episodes: bool = Field(
        default=False, description="Split an episode at its cuts into one episode per shot (ids `<id>#seg<N>`)."
    )


class DuplicatesFilter(_Strict):
    """Episode-level: near-duplicate episodes across the whole build (perceptual hashes of
    sampled frames); the first in build order is kept, the others are skipped naming it."""

    frames: int = Field(default=8, ge=1, le=64, description="Frames sampled (evenly) per episode for its hash.")
    max_distance: float = Field(
        default=6.0, ge=0, le=64, description="Mean Hamming distance (of 64 bits) at or below this: a duplicate."
    )


class MinDurationFilter(_Strict):
    """Episode-level: shorter episodes are skipped before anything is decoded."""

    seconds: float = Field(default=1.0, ge=0, description="Minimum episode duration (last - first timestamp).")


class FiltersConfig(_Strict):
    exposure: ExposureFilter | None = None
    frozen: FrozenFilter | None = None
    static: StaticFilter | None = None
    scene_cut: SceneCutFilter | None = None
    duplicates: DuplicatesFilter | None = None
    min_duration: MinDurationFilter | None = None
    write_rejects: bool = Field(
        default=False, description="Keep a few rejected pairs/frames per reason and episode (indices) for the report."
    )

    @property
    def frame_level(self) -> bool:
        return any(f is not None for f in (self.exposure, self.frozen, self.static, self.scene_cut, self.duplicates))

    @property
    def any(self) -> bool:
        return self.frame_level or self.min_duration is not None


def all_filters() -> FiltersConfig:
    """Every filter on with its defaults (the bench and the README's measurements)."""
    return FiltersConfig(
        exposure=ExposureFilter(), frozen=FrozenFilter(), static=StaticFilter(), scene_cut=SceneCutFilter(),
        duplicates=DuplicatesFilter(), min_duration=MinDurationFilter(),
    )
