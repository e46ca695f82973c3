"""The filters' options live in the schema (``uniskill_data.curation.filters_config``: imports
run schema <- stages); re-exported here for the filter modules."""

from uniskill_data.curation.filters_config import (  # noqa: F401
    DuplicatesFilter,
    ExposureFilter,
    FiltersConfig,
    FrozenFilter,
    MinDurationFilter,
    SceneCutFilter,
    StaticFilter,
    all_filters,
)
