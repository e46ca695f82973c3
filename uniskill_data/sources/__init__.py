"""Format readers, one module per pipeline ``kind``.

A module ``uniskill_data/sources/<kind>.py`` defines a ``Source`` subclass and names it in a
module-level ``SOURCE``; that is all it takes to add a format.
"""

from __future__ import annotations

import importlib
import pkgutil

from uniskill_data.errors import ConfigError
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions

__all__ = ["EpisodeRef", "Skipped", "Source", "SourceOptions", "available_kinds", "source_class"]

_NOT_FORMATS = {"base"}


def available_kinds() -> list[str]:
    return sorted(
        m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_") and m.name not in _NOT_FORMATS
    )


def source_class(kind: str) -> type[Source]:
    if kind not in available_kinds():
        raise ConfigError(f"unknown source kind {kind!r}; known kinds: {', '.join(available_kinds())}")
    module = importlib.import_module(f"uniskill_data.sources.{kind}")
    return module.SOURCE
