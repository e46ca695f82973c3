"""The pipeline schema: typed, frozen, validated once. An unknown or bad key fails with an error
that names it (e.g. ``pairs.per_episod: unknown key``)."""

from __future__ import annotations

import copy
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from uniskill_data.errors import ConfigError
from uniskill_data.overrides import apply_overrides, read_pipeline_file, resolve_paths  # noqa: F401 - apply_overrides re-exported
from uniskill_data.sources import SourceOptions, source_class
from uniskill_data.curation.filters_config import FiltersConfig
from uniskill_data.curation.splits import HoldoutConfig, SplitsConfig


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PairsConfig(_Strict):
    """How frame pairs (t, t+k) are drawn from each episode.

    Exactly one of ``per_episode``, ``stride`` and ``sliding`` chooses the anchors; with none,
    ``per_episode: 8``. k is given in seconds (``k_seconds``: a range or one value) and turned
    into a frame offset with the episode's real timestamps, or directly in frames (``k_frames``).
    """

    k_seconds: tuple[float, float] | float = Field(
        default=(1.0, 2.0), description="k in seconds: [min, max] drawn uniformly, or one value."
    )
    k_frames: int | None = Field(default=None, ge=1, description="Fixed k in frames; overrides k_seconds.")
    per_episode: int | None = Field(default=None, ge=1, description="Draw N random pairs per episode.")
    stride: int | None = Field(default=None, ge=1, description="One anchor every S frames, k drawn per anchor.")
    sliding: bool = Field(default=False, description="Every frame t paired with min(t+k, last) (inference pairs).")
    skip_front: float = Field(default=0.0, ge=0.0, lt=1.0, description="Never anchor in this leading fraction.")
    seed: int = Field(default=0, description="Seed for pair draws (and for nothing else).")

    @field_validator("k_seconds", mode="before")
    @classmethod
    def _range(cls, v: Any) -> Any:
        if isinstance(v, list | tuple):
            if len(v) != 2:
                raise ValueError("give [min, max] or a single number")
            if not (0 < float(v[0]) <= float(v[1])):
                raise ValueError(f"need 0 < min <= max, got {list(v)}")
            return (float(v[0]), float(v[1]))
        if float(v) <= 0:
            raise ValueError(f"must be positive, got {v}")
        return float(v)

    @model_validator(mode="after")
    def _one_anchor_mode(self) -> PairsConfig:
        chosen = [n for n in ("per_episode", "stride") if getattr(self, n) is not None] + (
            ["sliding"] if self.sliding else []
        )
        if len(chosen) > 1:  # each one chooses the anchors: together they contradict
            keys = " and ".join(f"pairs.{n}" for n in chosen)
            raise ValueError(f"{keys} conflict: choose one of per_episode, stride, sliding")
        if self.sliding and self.k_frames is None and isinstance(self.k_seconds, tuple) and (
            self.k_seconds[0] != self.k_seconds[1]
        ):
            raise ValueError("sliding pairs need one k: set pairs.k_seconds to one number or pairs.k_frames")
        return self

    @property
    def mode(self) -> Literal["per_episode", "stride", "sliding"]:
        if self.sliding:
            return "sliding"
        return "stride" if self.stride is not None else "per_episode"

    @property
    def k_range(self) -> tuple[float, float]:
        k = self.k_seconds
        return k if isinstance(k, tuple) else (k, k)

    @property
    def n_per_episode(self) -> int:
        return self.per_episode if self.per_episode is not None else 8


DEFAULT_MAX_PIXELS = 40_000_000  # 40 MP: above any camera we read (DROID's 1280x720 is 0.9 MP)
DEFAULT_MAX_FRAMES = 108_000  # one hour at 30 fps


class FramesConfig(_Strict):
    """How stored frames are sized and encoded.

    ``aspect`` defaults to ``squash`` (resize both sides to ``size``, ignoring aspect ratio): it is
    what the official UniSkill code does, so models pretrained with it see the same geometry.
    ``center_crop`` keeps geometry by cropping the long side; ``pad`` letterboxes with black.
    """

    size: int = Field(default=256, ge=8, le=4096)
    aspect: Literal["squash", "center_crop", "pad"] = "squash"
    format: Literal["jpg", "png"] = Field(default="jpg", description="jpg (lossy, small) or png (lossless).")
    quality: int = Field(default=90, ge=1, le=100, description="JPEG quality.")
    # Checked before anything is decoded (image headers, video stream size, timestamp count).
    max_pixels: int = Field(default=DEFAULT_MAX_PIXELS, ge=1, description="Skip an episode whose frames exceed this.")
    max_frames: int = Field(default=DEFAULT_MAX_FRAMES, ge=1, description="Skip an episode with more frames.")


class ShardsConfig(_Strict):
    max_bytes: int = Field(
        default=256 * 1024 * 1024, ge=1024, description="Roll over to a new shard after this many bytes."
    )


DEPTH_HF_REPO = "depth-anything/Depth-Anything-V2-Small-hf"


def _expand_user(v: Any) -> Any:
    """A model path as given, with ``~`` expanded (shared by the per-frame model configs)."""
    return Path(v).expanduser() if isinstance(v, str | Path) else v


def _check_device(v: str) -> str:
    if not re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", v):
        raise ValueError(f"must be auto, cpu, cuda, cuda:N or mps, got {v!r}")
    return v


class DepthConfig(BaseModel):
    """Pipeline key ``depth:``. Without it, no depth is computed. ``from: model`` (the default)
    runs Depth-Anything-V2 on every stored frame; ``from: source`` stores the depth the source
    itself recorded (``stages/depth_source.py``), in the same form, and needs no model."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True, serialize_by_alias=True)

    from_: Literal["model", "source"] = Field(
        default="model", alias="from",
        description="model: Depth-Anything-V2 (depth.model); source: the source's own recorded depth.")
    model: Path | None = Field(
        default=None, description=f"Local directory with a transformers checkpoint of {DEPTH_HF_REPO} (from: model).")
    resolution: int = Field(default=518, ge=14, le=2044, description="Model input size, a multiple of 14.")
    batch_size: int = Field(default=8, ge=1, le=4096, description="Frames per forward pass (across episodes).")
    device: str = Field(default="auto", description="auto (cuda if available, else cpu), cpu, cuda, cuda:N, mps.")
    precision: Literal["auto", "fp32", "fp16", "bf16"] = Field(
        default="auto", description="auto: fp16 on cuda, fp32 elsewhere."
    )
    store: Literal["png16"] = Field(default="png16", description="uint16 grey PNG of the [0, 1] value.")
    threads: int | None = Field(
        default=None, ge=1, le=1024,
        description="CPU inference threads (default: all cores). Lower it when other processes share the "
        "cores: torch's threads stall each other when oversubscribed.",
    )

    _expand = field_validator("model", mode="before")(staticmethod(_expand_user))

    @field_validator("resolution")
    @classmethod
    def _multiple_of_14(cls, v: int) -> int:
        if v % 14:
            lo, hi = v // 14 * 14, (v // 14 + 1) * 14
            raise ValueError(f"must be a multiple of 14 (the ViT patch size), got {v}; use {max(lo, 14)} or {hi}")
        return v

    _device = field_validator("device")(staticmethod(_check_device))

    @model_validator(mode="after")
    def _model_given(self) -> DepthConfig:
        if self.from_ == "model" and self.model is None:
            raise ValueError("depth.model is required with depth.from: model (a local Depth-Anything-V2 "
                             "checkpoint folder); or set depth.from: source to store the source's own depth")
        return self


VAE_HF_REPO = "timbrooks/instruct-pix2pix"  # the FSD's VAE: Stable Diffusion 1.5's, in InstructPix2Pix's vae/


class LatentsConfig(_Strict):
    """Pipeline key ``latents:``: a frozen VAE's latent of every stored frame (README "Latents").
    Without it, no latents are computed."""

    model: Path = Field(description="A diffusers AutoencoderKL folder, or a checkpoint folder with a vae/ subfolder "
                        f"(InstructPix2Pix: {VAE_HF_REPO}).")
    resolution: int = Field(default=256, ge=8, le=4096, description="VAE input size (frames resized to it), a multiple of 8.")
    dtype: Literal["fp16", "fp32"] = Field(default="fp16", description="Stored dtype of the latents.")
    scale: float | None = Field(default=None, gt=0, description="Latent scale; null: the VAE config's scaling_factor.")
    logvar: bool = Field(default=False, description="Also store the log-variance (to sample as InstructPix2Pix does).")
    batch_size: int = Field(default=8, ge=1, le=4096, description="Frames gathered (across episodes) per step.")
    device: str = Field(default="auto", description="auto (cuda if available, else cpu), cpu, cuda, cuda:N, mps.")
    precision: Literal["fp32", "fp16", "bf16"] = Field(
        default="fp32", description="Compute dtype of the encoder (fp32: the VAE's fp16 overflows on some inputs).")
    threads: int | None = Field(default=None, ge=1, le=1024, description="CPU inference threads (default: all cores).")

    _expand = field_validator("model", mode="before")(staticmethod(_expand_user))

    @field_validator("resolution")
    @classmethod
    def _multiple_of_8(cls, v: int) -> int:
        if v % 8:
            raise ValueError(f"must be a multiple of 8 (the VAE downsamples by 8), got {v}; use {max(8, v // 8 * 8)} or {v // 8 * 8 + 8}")
        return v

    _device = field_validator("device")(staticmethod(_check_device))


class PipelineConfig(_Strict):
    """A whole pipeline file."""

    sources: list[SourceOptions] = Field(min_length=1)
    pairs: PairsConfig = PairsConfig()
    frames: FramesConfig = FramesConfig()
    shards: ShardsConfig = ShardsConfig()
    depth: DepthConfig | None = Field(default=None, description="Depth-Anything-V2 depth per stored frame.")
    latents: LatentsConfig | None = Field(default=None, description="VAE latents per stored frame.")
    # Curation (README "Curation"): each absent by default, so a plain build is unchanged.
    filters: FiltersConfig | None = Field(default=None, description="Frame, pair and episode filters.")
    splits: SplitsConfig | None = Field(default=None, description="train/val/test by a stable hash of (source, group).")
    holdout: HoldoutConfig | None = Field(default=None, description="Episodes built into no split (prompts).")

    @field_validator("sources", mode="before")
    @classmethod
    def _typed_sources(cls, raw: Any) -> Any:
        # Each entry is validated by its own format's Options model, chosen by `kind`.
        if not isinstance(raw, list):
            raise ValueError("must be a list of {kind, path, embodiment, ...}")
        typed = []
        for i, entry in enumerate(raw):
            if isinstance(entry, SourceOptions):
                typed.append(entry)
                continue
            if not isinstance(entry, dict) or "kind" not in entry:
                raise ValueError(f"sources[{i}] needs a `kind`")
            try:
                options_cls = source_class(entry["kind"]).Options
            except ConfigError as exc:
                raise ValueError(f"sources[{i}].kind: {exc}") from None
            try:
                typed.append(options_cls.model_validate(entry))
            except ValidationError as exc:
                raise ValueError(f"sources[{i}] ({entry['kind']}): " + _describe(exc, prefix="")) from None
        labels = [s.label for s in typed]
        dupes = sorted({x for x in labels if labels.count(x) > 1})
        if dupes:
            raise ValueError(f"source names must be unique; repeated: {dupes} (set `name:` on each)")
        return typed

    @model_validator(mode="after")
    def _source_pairs(self) -> PipelineConfig:
        for i, src in enumerate(self.sources):
            try:
                self.pairs_for(src)
            except ValidationError as exc:
                raise ValueError(_describe(exc, prefix=f"sources[{i}].pairs.")) from None
        return self

    def pairs_for(self, source: SourceOptions) -> PairsConfig:
        """The pair settings of one source: the pipeline's, with the source's overrides."""
        return merge_pairs(self.pairs, source.pairs)

    def resolved(self) -> dict[str, Any]:
        """The full pipeline with every default filled in, as JSON-able data."""
        return self.model_dump(mode="json", serialize_as_any=True)


def merge_pairs(base: PairsConfig, overrides: dict[str, Any] | None) -> PairsConfig:
    """``base`` with one source's ``pairs:`` overrides (also used to describe a built manifest)."""
    if not overrides:
        return base
    merged = {**base.model_dump(exclude_unset=True), **overrides}
    if any(k in overrides for k in ("per_episode", "stride", "sliding")):
        for k in ("per_episode", "stride", "sliding"):  # a source's anchor mode replaces the global one
            if k not in overrides:
                merged.pop(k, None)
    return PairsConfig.model_validate(merged)


def _describe(exc: ValidationError, prefix: str = "") -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        msg = "unknown key" if err["type"] == "extra_forbidden" else err["msg"]
        parts.append(f"{prefix}{loc}: {msg}")
    return "; ".join(parts)


def load_pipeline(path: str | Path | None = None, overrides: list[str] | None = None, data: dict | None = None) -> PipelineConfig:
    """Read and validate a pipeline YAML file. Relative paths in the file (``sources[].path``,
    ``depth.model``) resolve against the file's directory, so recipes work from any working
    directory; relative paths given in ``overrides`` (``--set sources.0.path=data``) resolve
    against the current directory, as any command-line path does."""
    if data is None:
        data, base = read_pipeline_file(path), Path(path).resolve().parent
    else:
        data, base = copy.deepcopy(data), Path.cwd()
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a pipeline is a mapping with `sources:` and optional pairs/frames/shards")
    resolve_paths(data, base)  # the file's own paths, before --set can add relative ones
    data = apply_overrides(data, overrides or [])
    resolve_paths(data, Path.cwd())  # only --set values can still be relative here
    try:
        return PipelineConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path or 'pipeline'}: " + _describe(exc)) from None
