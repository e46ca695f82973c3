"""Typed trainer configs (pydantic, frozen, unknown keys rejected), read from YAML with
``--set key.path=value`` overrides. The resolved config is saved in RUN/config.yaml and in every
checkpoint."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from uniskill_training.errors import TrainError

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ISDConfig(_Model):
    """Inverse skill dynamics: z = ISD(I_t, I_t+k, D_t, D_t+k)."""

    resnet_layers: int = Field(4, ge=1, le=4, description="ResNet-18 stages used (4: 512 channels at stride 32)")
    tokens: int = Field(14, ge=1, description="token grid side: features are resized to tokens x tokens")
    depth: bool = Field(True, description="add depth patch tokens (the manifest must be built with depth:)")
    depth_dim: int = Field(64, ge=1, description="channels of a depth patch token before the projection")
    dim: int = Field(256, ge=8, description="transformer width d")
    blocks: int = Field(8, ge=1, description="ST-Transformer blocks")
    heads: int = Field(4, ge=1)
    mlp_ratio: float = Field(4.0, gt=0)
    dropout: float = Field(0.0, ge=0, lt=1)
    skill_dim: int = Field(64, ge=1, description="size of z: 64 (the official code) or 256 (the paper)")


class UNetConfig(_Model):
    """The UNet2DConditionModel built from config when ``init: random`` (ignored when pretrained)."""

    block_out_channels: tuple[int, ...] = (320, 640, 1280, 1280)
    cross_attention: tuple[bool, ...] = Field(
        (True, True, True, False), description="per level: a cross-attention block (z) or a plain one; "
        "attention at a high resolution is what costs most")
    layers_per_block: int = 2
    cross_attention_dim: int = 768
    attention_head_dim: int = 8
    norm_num_groups: int = 32


class VAEConfig(_Model):
    """The AutoencoderKL built from config when ``init: random`` (ignored when pretrained)."""

    block_out_channels: tuple[int, ...] = (128, 256, 512, 512)
    latent_channels: int = 4
    layers_per_block: int = 2
    norm_num_groups: int = 32
    scaling_factor: float = 0.18215


class FSDConfig(_Model):
    """Forward skill dynamics: InstructPix2Pix with z in place of the text embedding."""

    space: Literal["latent", "pixel"] = Field(
        "latent", description="latent: a frozen AutoencoderKL (the paper); pixel: diffusion on the image itself")
    unet: UNetConfig = UNetConfig()
    vae: VAEConfig = VAEConfig()
    drop_image: float = Field(0.05, ge=0, le=1, description="CFG: share of pairs with the I_t condition dropped only")
    drop_skill: float = Field(0.05, ge=0, le=1, description="CFG: share with z dropped only")
    drop_both: float = Field(0.05, ge=0, le=1, description="CFG: share with both dropped")
    train_timesteps: int = Field(1000, ge=2)
    beta_schedule: Literal["linear", "scaled_linear", "squaredcos_cap_v2"] = "scaled_linear"
    sample_steps: int = Field(20, ge=1, description="DDIM steps for sample grids and eval")
    guidance_image: float = Field(1.0, ge=0, description="image guidance scale s_I (1: none)")
    guidance_skill: float = Field(1.0, ge=0, description="skill guidance scale s_z (1: none)")


class WeightsConfig(_Model):
    """Local paths of pretrained weights (``init: pretrained``); never downloaded."""

    instruct_pix2pix: str | None = Field(None, description="folder with unet/ and vae/ (diffusers layout)")
    resnet18: str | None = Field(None, description="torchvision resnet18 state_dict (.pth)")


class OptimConfig(_Model):
    lr: float = Field(1e-4, gt=0)
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = Field(0.01, ge=0)
    warmup_steps: int = Field(0, ge=0, description="linear warm-up, then constant (the paper's lr)")
    grad_clip: float = Field(1.0, ge=0, description="max grad norm (0: off)")


class DataConfig(_Model):
    image_size: int = Field(256, ge=8, description="pairs are resized to this (the paper: 256)")
    batch_size: int = Field(32, ge=1, description="per rank")
    num_workers: int = Field(2, ge=0)
    k_seconds: tuple[float, float] | None = Field(None, description="null: each source's own k range, as built")
    shuffle_buffer: int = Field(1000, ge=1)


class TrainConfig(_Model):
    init: Literal["pretrained", "random"] = Field(
        "pretrained", description="random: no weights are loaded (tests, speed runs); pretrained: weights.*")
    seed: int = 0
    max_steps: int = Field(1000, ge=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    bf16: bool = Field(True, description="bf16 autocast on CUDA (ignored on CPU)")
    log_every: int = Field(10, ge=1)
    ckpt_every: int = Field(500, ge=1)
    keep_checkpoints: int = Field(3, ge=1)
    sample_every: int = Field(500, ge=0, description="0: no sample grids")
    sample_pairs: int = Field(4, ge=1)
    isd: ISDConfig = ISDConfig()
    fsd: FSDConfig = FSDConfig()
    weights: WeightsConfig = WeightsConfig()
    optim: OptimConfig = OptimConfig()
    data: DataConfig = DataConfig()


def resolve_config_path(name: str | Path) -> Path:
    """A file path, or the bare name of a config in training/configs (``skills_tiny``)."""
    p = Path(name).expanduser()
    if p.exists() or p.suffix:
        return p
    return CONFIG_DIR / f"{name}.yaml"


def read_yaml(path: str | Path) -> dict[str, Any]:
    p = resolve_config_path(path)
    try:
        data = yaml.safe_load(p.read_text()) or {}
    except FileNotFoundError:
        raise TrainError(f"config file not found: {p} (configs shipped: {', '.join(sorted(x.stem for x in CONFIG_DIR.glob('*.yaml')))})") from None
    except yaml.YAMLError as exc:
        raise TrainError(f"{p}: not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise TrainError(f"{p}: expected a mapping of config keys, got {type(data).__name__}")
    return data


def load_config(data: dict[str, Any], overrides: list[str] = (), *, where: str = "config") -> TrainConfig:
    """Validate plain data after ``--set`` overrides; a bad key or value names its dotted path."""
    return validate_config(TrainConfig, data, overrides, where)


def validate_config(cls: type[BaseModel], data: dict[str, Any], overrides: list[str] = (), where: str = "config"):
    """Any of the trainers' config models (skills, policy) from plain data and ``--set`` overrides."""
    from uniskill_data.overrides import apply_overrides

    data = apply_overrides(_thaw(data), list(overrides))
    try:
        return cls.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(": ".join(x for x in (".".join(str(p) for p in e["loc"]), e["msg"]) if x)
                             for e in exc.errors())
        raise TrainError(f"{where}: {problems}") from None


def dump_config(cfg: TrainConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def config_diff(a: TrainConfig, b: TrainConfig, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ."""
    da, db = a.model_dump(mode="json"), b.model_dump(mode="json")
    return _diff(da, db, prefix)


def _diff(a: Any, b: Any, prefix: str) -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [prefix.rstrip(".")]


def _thaw(data: Any) -> Any:
    """A deep plain copy (overrides mutate; tuples from a dumped model become lists)."""
    if isinstance(data, dict):
        return {k: _thaw(v) for k, v in data.items()}
    if isinstance(data, list | tuple):
        return [_thaw(v) for v in data]
    return data
