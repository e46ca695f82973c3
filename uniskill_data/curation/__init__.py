"""Curation around the filters: splits, held-out prompts, the per-episode curation step and the
report's counts. Filters themselves are stages (``uniskill_data.stages.filters``)."""
