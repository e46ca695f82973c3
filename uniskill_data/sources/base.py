"""The `Source` interface: one small class per format.

A source lists its episodes cheaply (``list_episodes``) and opens one on demand
(``open_episode``). Engines own all parallelism: they call ``list_episodes`` once, in the main
process, and send the picklable ``EpisodeRef``s to workers, each of which rebuilds the source
from its options and opens refs. The order of ``list_episodes`` is the order of the dataset, so
it must be deterministic (sorted), whatever the file system returns.

Bad input never stops a build: ``list_episodes`` yields a ``Skipped`` for an input it cannot
even enumerate, and ``open_episode`` (or the frame iterator) raises ``SourceError``; the engine
records either in the build report and goes on.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import importlib
import re

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

from uniskill_data.episode import Episode
from uniskill_data.errors import MissingDependencyError


class SourceOptions(BaseModel):
    """Keys common to every entry of ``sources:`` in a pipeline. Formats subclass this and add
    their own keys; unknown keys are rejected with their name."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: str
    path: str = Field(description="Root directory or file of the dataset as released.")
    embodiment: str | None = Field(
        default=None, validate_default=True,
        description="Who acts in the video: e.g. human, franka, widowx. Defaults to the format's own where "
        "the format fixes it (ssv2, h2o: human; droid, libero: franka; bridge: widowx); required otherwise.",
    )
    name: str | None = Field(default=None, description="Label in manifests; defaults to kind.")
    cameras: list[str] | None = Field(default=None, description="Cameras to read; None = the format's default.")
    max_episodes: int | None = Field(default=None, ge=1, description="Read at most this many episodes (debugging).")
    pairs: dict[str, Any] | None = Field(
        default=None, description="Per-source overrides of the pipeline's `pairs:` keys (e.g. k_seconds, skip_front)."
    )

    # Formats with a fixed camera set name it here (a regex over camera names); `cameras:` is
    # then checked against it, and the error lists what the format has.
    camera_pattern: ClassVar[str | None] = None
    camera_help: ClassVar[str] = ""
    # The embodiment every dataset of the format has (SSv2 is always human hands, DROID always a
    # Franka); None where it varies per dataset, which makes `embodiment:` required.
    default_embodiment: ClassVar[str | None] = None

    @classmethod
    def embodiment_from_dataset(cls, path: str | None) -> tuple[str | None, str]:
        """(embodiment the dataset itself declares, or None; why none, for the error). Formats
        whose metadata names the robot (LeRobot's ``robot_type``) override this."""
        return None, ""

    @field_validator("embodiment")
    @classmethod
    def _embodiment_default(cls, v: str | None, info: ValidationInfo) -> str:
        if v is not None:
            if not str(v).strip():
                raise ValueError("must not be empty")
            return v
        if cls.default_embodiment is not None:
            return cls.default_embodiment
        found, why = cls.embodiment_from_dataset(info.data.get("path"))
        if found:
            return found
        kind = info.data.get("kind") or cls.model_fields["kind"].default
        raise ValueError(
            f"required for `{kind}` sources{f' ({why})' if why else ''}: say who acts in the video, "
            "e.g. embodiment: human, franka, widowx"
        )

    @field_validator("cameras")
    @classmethod
    def _known_cameras(cls, v: list[str] | None) -> list[str] | None:
        if v is not None and cls.camera_pattern is not None:
            bad = [c for c in v if not re.fullmatch(cls.camera_pattern, c)]
            if bad or not v:
                raise ValueError(f"{cls.__name__.removesuffix('Options')} cameras are {cls.camera_help}; got {v}")
        return v

    @property
    def label(self) -> str:
        return self.name or self.kind


def require(module: str, kind: str, package: str | None = None):
    """Import a format's optional dependency, or fail that source only, saying what to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(f"the {kind} source needs {module}: pip install {package or module}") from None


@dataclass(frozen=True)
class EpisodeRef:
    """A picklable handle on one episode: which source (by index in the pipeline) and a key the
    source understands (usually a relative path plus camera)."""

    source_index: int
    key: str
    path: str


@dataclass(frozen=True)
class Skipped:
    """An input the source could not enumerate; it goes to the build report."""

    path: str
    reason: str
    episode: str | None = None


class Source(ABC):
    """Base class of every format reader. Subclasses set ``kind`` and ``Options`` and implement
    the two methods. Heavy format packages are imported inside the methods, so a missing optional
    package fails only that source (raise ``MissingDependencyError`` saying what to install)."""

    kind: ClassVar[str]
    Options: ClassVar[type[SourceOptions]] = SourceOptions

    def __init__(self, options: SourceOptions, source_index: int = 0):
        self.options = options
        self.source_index = source_index

    @property
    def root(self) -> Path:
        return Path(self.options.path).expanduser()

    @property
    def label(self) -> str:
        return self.options.label

    def ref(self, key: str, path: str | Path) -> EpisodeRef:
        return EpisodeRef(self.source_index, key, str(path))

    def check(self) -> Iterator[tuple[str, str]]:
        """Configuration mistakes, found cheaply before a build starts: ``(key, message)`` per
        problem, the key being this source's option (``path``, ``cameras``, ``topics``). A root
        that does not exist is one; formats whose cameras are only known from the data override
        this to check them too. Bad inputs *inside* a dataset are not mistakes of the pipeline:
        ``list_episodes`` and ``open_episode`` report those."""
        if not self.root.exists():
            yield "path", f"{self.root} does not exist"

    def has_depth(self) -> tuple[bool, str]:
        """Whether this source yields ``Episode.depth`` (``depth: {from: source}``), and if not, why.
        Sources that read recorded depth override it; the rest say they do not yet."""
        return False, (f"the {self.kind} source does not read recorded depth (yet); depth.from: source supports "
                       "lerobot datasets with observation.depth.<camera> (robosuite-demos --depth)")

    @abstractmethod
    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        """Every episode of the dataset, in a deterministic order."""

    @abstractmethod
    def open_episode(self, ref: EpisodeRef) -> Episode:
        """The episode behind ``ref``, frames not yet read. Raises SourceError on bad input."""


