"""Domain exceptions. Every message says what is wrong, where (file, episode, key) and, where
there is one, which setting to change."""

from __future__ import annotations


class UniskillError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(UniskillError):
    """A pipeline file or option is invalid; the message names the bad key."""


class SourceError(UniskillError):
    """An input (file, episode) cannot be read. The build skips it and records it in the report."""

    def __init__(self, reason: str, *, path: str | None = None, episode: str | None = None):
        self.reason = reason
        self.path = path
        self.episode = episode
        where = ", ".join(p for p in (f"file {path}" if path else "", f"episode {episode}" if episode else "") if p)
        super().__init__(f"{where}: {reason}" if where else reason)


class BuildError(UniskillError):
    """The build as a whole cannot go on (e.g. every input failed, or the output dir is foreign)."""


class ShardError(UniskillError):
    """A shard or manifest is missing, corrupt or inconsistent; the message names shard and sample."""


class MissingDependencyError(UniskillError):
    """An optional package a source or stage needs is not installed."""
