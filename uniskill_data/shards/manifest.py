"""The manifest: the index of a built dataset, written last (``manifest.json``).

``manifests/schema.json`` is exported from ``Manifest`` (``python -m uniskill_data.shards.manifest``),
and a test keeps the two in step.
"""

from __future__ import annotations

import json
import os
from pathlib import Path, PurePosixPath
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from uniskill_data.errors import ShardError
from uniskill_data.shards.layout import MANIFEST, TMP_SUFFIX

SCHEMA_VERSION = 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ShardEntry(_Model):
    path: str = Field(description="Relative to the dataset directory; never absolute, never '..'.")
    episodes: int
    pairs: int
    frames: int
    bytes: int
    sha256: str
    composition: dict[str, dict[str, int]] | None = Field(
        default=None, description="Pairs per source and split ({source: {train: n, ...}}); absent in older builds."
    )

    @field_validator("path")
    @classmethod
    def _relative(cls, v: str) -> str:
        p = PurePosixPath(v)
        if p.is_absolute() or ".." in p.parts or "\\" in v:
            raise ValueError(f"shard path must be relative without '..', got {v!r}")
        return v


class SkipEntry(_Model):
    source: str
    path: str
    episode: str | None = None
    reason: str


class Histogram(_Model):
    edges: list[float]
    counts: list[int]


class SourceStats(_Model):
    name: str
    kind: str
    path: str
    embodiment: str
    episodes: int = 0
    frames: int = 0
    pairs: int = 0
    skipped: int = 0
    duration_s: float = 0.0
    fps_min: float | None = None
    fps_max: float | None = None
    duration_hist: Histogram | None = None
    k_seconds_hist: Histogram | None = None
    extra: dict[str, Any] = Field(default_factory=dict, description="Stage statistics, e.g. depth range.")


class Totals(_Model):
    episodes: int
    pairs: int
    frames: int
    bytes: int


class FilterCounts(_Model):
    """One source's filter rejections, each under its reason."""

    frames: dict[str, int] = Field(default_factory=dict, description="Frames marked bad, by reason (exposure, frozen).")
    pairs: dict[str, int] = Field(
        default_factory=dict, description="Candidate pairs rejected, by reason (exposure, frozen, scene_cut, static)."
    )
    episodes: dict[str, int] = Field(default_factory=dict, description="Episodes skipped, by reason.")
    candidate_pairs: int = Field(default=0, description="Every pair a draw could give in the built episodes.")
    kept_pairs: int = Field(default=0, description="Candidate pairs no filter rejects.")


class RejectEntry(_Model):
    file: str = Field(description="A JPEG under rejects/, relative to the dataset directory.")
    episode: str
    frames: list[int] = Field(description="The rejected frame [i], or pair [t, t+k] (stored-frame indices).")


class Report(_Model):
    inputs: int = Field(description="Episodes listed by the sources (built + skipped + held out).")
    skipped: list[SkipEntry] = Field(default_factory=list)
    depth: dict[str, int] | None = Field(default=None, description="{frames, computed, cache_hits}")
    latents: dict[str, int] | None = Field(default=None, description="{frames, computed, cache_hits}")
    filters: dict[str, FilterCounts] | None = Field(default=None, description="Per source, when `filters:` is set.")
    holdout: list[SkipEntry] = Field(default_factory=list, description="Held-out episodes (prompts), in no split.")
    rejects: dict[str, dict[str, list[RejectEntry]]] | None = Field(
        default=None, description="With filters.write_rejects: per source and reason, the thumbnails in rejects/."
    )


class LatentsInfo(_Model):
    """How the stored latents were made (``latents:``): a reader uses them only for the same VAE."""

    model: str = Field(description="VAE fingerprint: sha256 of its config and weights as loaded (stages/latents.py).")
    resolution: int = Field(description="VAE input size: frames were resized to it before encoding.")
    dtype: str = Field(description="Stored dtype: fp16 or fp32.")
    shape: list[int] = Field(description="Per-frame array shape: (C, h, w), or (2, C, h, w) with the log-variance.")
    scale: float = Field(description="The latent mean is stored multiplied by this (the VAE's scaling_factor).")
    logvar: bool = Field(description="Whether the log-variance is stored (unscaled) after the mean.")
    member: str = Field(default="latent.npy", description="Per-frame member suffix: {key}.{i:06d}.latent.npy.")


class ToolInfo(_Model):
    name: str = "uniskill-data"
    version: str


class Manifest(_Model):
    schema_version: int = SCHEMA_VERSION
    tool: ToolInfo
    seed: int
    pipeline: dict[str, Any] = Field(description="The full resolved pipeline, every default filled in.")
    sources: list[SourceStats]
    shards: list[ShardEntry]
    totals: Totals
    report: Report
    latents: LatentsInfo | None = Field(default=None, description="The stored latents' VAE and layout, when built with latents:.")

    @property
    def k_range(self) -> tuple[float, float]:
        k = self.pipeline["pairs"]["k_seconds"]
        return (float(k[0]), float(k[1])) if isinstance(k, list) else (float(k), float(k))

    def write(self, directory: Path) -> Path:
        """Atomically: a reader sees the old manifest or the new one, never half of one."""
        path = Path(directory) / MANIFEST
        tmp = Path(str(path) + TMP_SUFFIX)
        tmp.write_text(json.dumps(self.model_dump(mode="json"), indent=1, sort_keys=False) + "\n")
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path


def load_manifest(path: str | Path) -> tuple[Manifest, Path]:
    """Read ``DIR/manifest.json`` (``path`` is the directory or the file); returns (manifest, dir)."""
    path = Path(path)
    file = path / MANIFEST if path.is_dir() else path
    if not file.exists():
        hint = " (the build did not finish, or this is not a dataset directory)" if path.is_dir() else ""
        raise ShardError(f"no manifest at {file}{hint}")
    try:
        data = json.loads(file.read_text())
    except json.JSONDecodeError as exc:
        raise ShardError(f"{file}: not valid JSON: {exc}") from None
    version = data.get("schema_version") if isinstance(data, dict) else None
    if version != SCHEMA_VERSION:
        raise ShardError(f"{file}: schema_version {version!r}, this uniskill-data reads {SCHEMA_VERSION}")
    try:
        return Manifest.model_validate(data), file.parent
    except Exception as exc:
        raise ShardError(f"{file}: invalid manifest: {exc}") from None


def json_schema() -> dict[str, Any]:
    return Manifest.model_json_schema()


if __name__ == "__main__":
    print(json.dumps(json_schema(), indent=2))
