"""The ``splits:`` and ``holdout:`` pipeline keys.

A split is assigned to a whole episode by a stable hash of (source, group key), so adding data
never moves an episode, and a group (an H2O subject, a DROID lab) never spans two splits.
Held-out episodes (prompts) are built into no split at all and are listed in the manifest."""

from __future__ import annotations

import fnmatch
import hashlib
import re

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

SPLITS = ("train", "val", "test")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SplitsConfig(_Strict):
    val: float = Field(default=0.05, ge=0, le=1, description="Share of groups in the val split.")
    test: float = Field(default=0.0, ge=0, le=1, description="Share of groups in the test split.")
    group_by: str | None = Field(
        default=None, description="An `extra` field whose value keeps a group in one split (default: the episode id)."
    )

    @model_validator(mode="after")
    def _sum(self) -> SplitsConfig:
        if self.val + self.test > 1:
            raise ValueError(f"val + test must be at most 1, got {self.val} + {self.test}")
        return self


class HoldoutConfig(_Strict):
    episodes: list[str] = Field(default_factory=list, description="Episode ids or globs (also `source/id`).")
    language: list[str] = Field(default_factory=list, description="Regexes searched in the episode's language.")

    @field_validator("language")
    @classmethod
    def _regex(cls, v: list[str]) -> list[str]:
        for r in v:
            try:
                re.compile(r)
            except re.error as exc:
                raise ValueError(f"{r!r} is not a regular expression: {exc}") from None
        return v


def unit_hash(*parts: object) -> float:
    """A stable number in [0, 1) from ``parts`` (sha256; Python's hash() is salted per process)."""
    digest = hashlib.sha256("\0".join(map(str, parts)).encode()).digest()
    return int.from_bytes(digest[:8], "little") / 2.0**64


def group_key(episode_id: str, extra: dict, cfg: SplitsConfig) -> str:
    if cfg.group_by is None:
        return episode_id
    if cfg.group_by not in (extra or {}):
        have = ", ".join(sorted(extra or {})) or "none"
        raise KeyError(f"splits.group_by: this episode has no extra field {cfg.group_by!r} (it has: {have})")
    return str(extra[cfg.group_by])


def assign_split(source: str, key: str, cfg: SplitsConfig) -> str:
    u = unit_hash("split", source, key)
    if u < cfg.test:
        return "test"
    if u < cfg.test + cfg.val:
        return "val"
    return "train"


def holdout_reason(source: str, episode_id: str, language: str | list | None, cfg: HoldoutConfig) -> str | None:
    """Why an episode is held out, or None."""
    for pat in cfg.episodes:
        if fnmatch.fnmatchcase(episode_id, pat) or fnmatch.fnmatchcase(f"{source}/{episode_id}", pat):
            return f"held out (holdout.episodes {pat!r})"
    text = "; ".join(language) if isinstance(language, list) else (language or "")
    for r in cfg.language:
        if re.search(r, text):
            return f"held out (holdout.language {r!r}): {text!r}"
    return None
