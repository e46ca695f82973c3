"""Curation filters, one module per filter (see config.py for every key and default).

Frame-level (exposure, frozen) mark frames that are never an anchor or a partner; pair-level
(static, scene_cut) reject pairs; episode-level (duplicates, min_duration) skip whole episodes.
The signals a redraw needs are stored with each episode (mask.py), so the loader's random mode
draws under the same mask as the build."""

from uniskill_data.stages.filters.config import FiltersConfig, all_filters
from uniskill_data.stages.filters.mask import PairMask, mask_from_meta

__all__ = ["FiltersConfig", "PairMask", "all_filters", "mask_from_meta"]
