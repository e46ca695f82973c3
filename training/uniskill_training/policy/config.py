"""Typed policy configs (pydantic, frozen, unknown keys rejected), read from YAML in
training/configs (``policy_paper``, ``policy_tiny``) with ``--set key.path=value`` overrides."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JitterConfig(_Model):
    """torchvision ColorJitter ranges. One draw per pair (both frames): a colour change between
    I_t and I_t+k is not a skill, so the ISD must not see one."""

    brightness: float = Field(0.3, ge=0)
    contrast: float = Field(0.3, ge=0)
    saturation: float = Field(0.3, ge=0)
    hue: float = Field(0.05, ge=0, le=0.5)


class NetConfig(_Model):
    """lerobot DiffusionConfig fields (the policy network). Defaults are the paper's / lerobot's."""

    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    spatial_softmax_num_keypoints: int = 32
    use_group_norm: bool = Field(True, description="GroupNorm in the ResNet (lerobot requires BatchNorm with pretrained weights)")
    train_timesteps: int = Field(100, ge=2)
    inference_steps: int = Field(20, ge=1, description="DDIM steps at inference (the paper: 20)")


class PolicyConfig(_Model):
    conditioning: Literal["skill", "goal"] = Field(
        "skill", description="skill: z_t from the frozen ISD (UniSkill); goal: the frame k steps ahead (GCBC)")
    seed: int = 0
    max_steps: int = Field(50000, ge=0)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    log_every: int = Field(50, ge=1)
    ckpt_every: int = Field(2000, ge=1)
    keep_checkpoints: int = Field(2, ge=1)
    camera: str = Field("observation.images.agentview", description="the demos' image key the policy sees")
    image_size: int = Field(128, ge=16, description="policy images are resized to this (the paper: 128)")
    crop: int = Field(116, ge=8, description="random crop in training, centre crop at inference (the paper: 116)")
    n_obs_steps: int = Field(2, ge=1)
    horizon: int = Field(16, ge=2, description="prediction horizon")
    n_action_steps: int = Field(8, ge=1, description="actions executed per prediction")
    skill_k: int = Field(20, ge=1, description="skill interval in frames, training and inference (the paper: 20)")
    augment: bool = Field(True, description="colour jitter on the ISD's inputs, redrawn every sample")
    jitter: JitterConfig = JitterConfig()
    net: NetConfig = NetConfig()
    pretrained_backbone: str | None = Field(
        None, description="local torchvision resnet18 state_dict (.pth) for the policy's image encoder; null: random init")
    lr: float = Field(1e-4, gt=0)
    weight_decay: float = Field(0.01, ge=0)
    batch_size: int = Field(64, ge=1)
    num_workers: int = Field(2, ge=0)
    grad_clip: float = Field(10.0, ge=0)

    @model_validator(mode="after")
    def _check(self) -> PolicyConfig:
        if self.crop > self.image_size:
            raise ValueError(f"crop ({self.crop}) must not exceed image_size ({self.image_size})")
        if self.n_action_steps > self.horizon - self.n_obs_steps + 1:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) must be <= horizon - n_obs_steps + 1 "
                             f"({self.horizon - self.n_obs_steps + 1})")
        if self.horizon % (2 ** len(self.net.down_dims)) != 0:
            raise ValueError(f"horizon ({self.horizon}) must be a multiple of 2^len(net.down_dims) "
                             f"({2 ** len(self.net.down_dims)})")
        return self


def load_policy_config(data: dict[str, Any], overrides: list[str] = (), *, where: str = "config") -> PolicyConfig:
    """Validate plain data after ``--set`` overrides; a bad key or value names its dotted path."""
    from uniskill_training.config import validate_config

    return validate_config(PolicyConfig, data, overrides, where)
