"""The policy: lerobot's ``DiffusionPolicy`` with its conditioning made here.

How z reaches the policy: as ``observation.environment_state`` with identity normalisation.
DiffusionPolicy concatenates that feature, per observation step, to the global condition of its
1-D UNet (beside the image features and the state), which is exactly "z concatenated to the
global condition", without subclassing lerobot's internals: the policy stays a plain lerobot
policy that lerobot's own code can save, load and step. For GCBC (``conditioning: goal``) the goal
image is a second camera, ``observation.images.goal``, with its own ResNet encoder.

Normalisation is done here, not by lerobot's processor pipeline: state and action min-max to
[-1, 1] from the demos' statistics (kept as buffers, so a checkpoint carries them), images scaled
by ImageNet's mean and std, z as it is.
"""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F
from torch import nn

from uniskill_training.errors import TrainError
from uniskill_training.policy.config import PolicyConfig

log = logging.getLogger(__name__)

IMAGE = "observation.image"
GOAL = "observation.images.goal"
STATE = "observation.state"
SKILL = "observation.environment_state"
ACTION = "action"
_MEAN = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
_STD = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)


def diffusion_config(cfg: PolicyConfig, state_dim: int, action_dim: int, skill_dim: int | None):
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    image = PolicyFeature(type=FeatureType.VISUAL, shape=(3, cfg.image_size, cfg.image_size))
    inputs = {IMAGE: image, STATE: PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))}
    if cfg.conditioning == "goal":
        inputs[GOAL] = image
    else:
        inputs[SKILL] = PolicyFeature(type=FeatureType.ENV, shape=(skill_dim,))
    n = cfg.net
    return DiffusionConfig(
        input_features=inputs,
        output_features={ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        normalization_mapping={"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
                               "ENV": NormalizationMode.IDENTITY, "ACTION": NormalizationMode.IDENTITY},
        n_obs_steps=cfg.n_obs_steps, horizon=cfg.horizon, n_action_steps=cfg.n_action_steps,
        drop_n_last_frames=cfg.horizon - cfg.n_action_steps - cfg.n_obs_steps + 1,
        crop_shape=(cfg.crop, cfg.crop), crop_is_random=True,
        pretrained_backbone_weights=None,  # torchvision would download them; local weights load below
        use_group_norm=n.use_group_norm and cfg.pretrained_backbone is None,
        spatial_softmax_num_keypoints=n.spatial_softmax_num_keypoints,
        down_dims=tuple(n.down_dims), kernel_size=n.kernel_size, n_groups=n.n_groups,
        diffusion_step_embed_dim=n.diffusion_step_embed_dim,
        noise_scheduler_type="DDIM", num_train_timesteps=n.train_timesteps, num_inference_steps=n.inference_steps,
        device="cpu",
    )


class ConditionedPolicy(nn.Module):
    """DiffusionPolicy + normalisation + (for skills) the frozen ISD that turns frame pairs into z."""

    def __init__(self, cfg: PolicyConfig, stats: dict[str, dict[str, list[float]]], isd: nn.Module | None,
                 isd_size: int | None, isd_depth: bool = False):
        super().__init__()
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

        self.cfg = cfg
        skill_dim = None
        if cfg.conditioning == "skill":
            if isd is None:
                raise TrainError("conditioning=skill needs a skill run (--skills RUN)")
            if isd_depth:
                raise TrainError("the skill run's ISD uses depth (isd.depth=true), and the policy computes z from the "
                                 "demos' RGB frames: train the skills with --set isd.depth=false")
            skill_dim = isd.head.out_features
            self.isd = isd.eval().requires_grad_(False)
            self.isd_size = isd_size
        else:
            self.isd, self.isd_size = None, None
        for key, name in ((STATE, "state"), (ACTION, "action")):
            lo = torch.tensor(stats[key]["min"], dtype=torch.float32)
            hi = torch.tensor(stats[key]["max"], dtype=torch.float32)
            self.register_buffer(f"{name}_min", lo)
            self.register_buffer(f"{name}_span", (hi - lo).clamp_min(1e-6))
        dc = diffusion_config(cfg, len(stats[STATE]["min"]), len(stats[ACTION]["min"]), skill_dim)
        self.policy = DiffusionPolicy(dc)
        if cfg.pretrained_backbone:
            load_backbone(self.policy, cfg.pretrained_backbone)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.isd is not None:
            self.isd.eval()  # frozen: no dropout, whatever the policy's mode
        return self

    # -- normalisation ---------------------------------------------------------------------------
    def norm_state(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.state_min) / self.state_span * 2 - 1

    def norm_action(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.action_min) / self.action_span * 2 - 1

    def unnorm_action(self, x: torch.Tensor) -> torch.Tensor:
        return (x.clamp(-1, 1) + 1) / 2 * self.action_span + self.action_min

    def norm_image(self, x: torch.Tensor) -> torch.Tensor:
        """float [0, 1] (..., 3, H, W) at any size -> image_size, ImageNet-normalised."""
        shape = x.shape
        flat = x.reshape(-1, *shape[-3:])
        if flat.shape[-1] != self.cfg.image_size or flat.shape[-2] != self.cfg.image_size:
            flat = F.interpolate(flat, size=(self.cfg.image_size,) * 2, mode="bilinear", antialias=True, align_corners=False)
        flat = (flat - _MEAN.to(flat)) / _STD.to(flat)
        return flat.reshape(*shape[:-2], self.cfg.image_size, self.cfg.image_size)

    # -- conditioning ----------------------------------------------------------------------------
    @torch.no_grad()
    def skills(self, frame_t: torch.Tensor, frame_tk: torch.Tensor, jitter: nn.Module | None = None) -> torch.Tensor:
        """z for (B, 3, H, W) float [0, 1] pairs. With ``jitter``, one colour-jitter draw per pair,
        applied to both of its frames."""
        if jitter is not None:
            both = torch.stack([frame_t, frame_tk], dim=1)  # (B, 2, 3, H, W): one draw per pair
            both = torch.stack([jitter(p) for p in both])
            frame_t, frame_tk = both[:, 0], both[:, 1]
        size = (self.isd_size,) * 2
        a = F.interpolate(frame_t, size=size, mode="bilinear", antialias=True, align_corners=False).clamp(0, 1)
        b = F.interpolate(frame_tk, size=size, mode="bilinear", antialias=True, align_corners=False).clamp(0, 1)
        return self.isd(a, b).float()

    def policy_batch(self, batch: dict, jitter: nn.Module | None = None) -> dict:
        """Our batch (float [0, 1] images, raw state/action) -> DiffusionPolicy's training batch.
        ``batch["partner"]`` holds the frame k steps after each observation step: it makes z (skill)
        or is the goal image (GCBC)."""
        image, partner = batch["image"], batch["partner"]  # (B, S, 3, H, W) each
        out = {IMAGE: self.norm_image(image), STATE: self.norm_state(batch["state"]),
               ACTION: self.norm_action(batch["action"]), "action_is_pad": batch["action_is_pad"]}
        if self.cfg.conditioning == "goal":
            out[GOAL] = self.norm_image(partner)
        elif "skill" in batch:  # precomputed by skills extract (the fast path): un-augmented
            out[SKILL] = batch["skill"]
        else:
            b, s = image.shape[:2]
            z = self.skills(image.flatten(0, 1), partner.flatten(0, 1), jitter)
            out[SKILL] = z.reshape(b, s, -1)
        return out

    def forward(self, batch: dict, jitter: nn.Module | None = None) -> torch.Tensor:
        loss, _ = self.policy.forward(self.policy_batch(batch, jitter))
        return loss

    @torch.no_grad()
    def predict_chunk(self, policy_batch: dict, noise: torch.Tensor | None = None) -> torch.Tensor:
        """The normalised action chunk for a ``policy_batch`` (offline, no queues)."""
        b = dict(policy_batch)
        b["observation.images"] = torch.stack([b[k] for k in self.policy.config.image_features], dim=-4)
        return self.policy.diffusion.generate_actions(b, noise=noise)

    # -- acting ----------------------------------------------------------------------------------
    def reset(self) -> None:
        self.policy.reset()

    @torch.no_grad()
    def act(self, image: torch.Tensor, state: torch.Tensor, condition: torch.Tensor) -> torch.Tensor:
        """One control step: (B, 3, H, W) float image, (B, D) raw state, and z (B, Z) or the goal
        image (B, 3, H, W) -> (B, A) raw action."""
        obs = {IMAGE: self.norm_image(image), STATE: self.norm_state(state)}
        obs[GOAL if self.cfg.conditioning == "goal" else SKILL] = (
            self.norm_image(condition) if self.cfg.conditioning == "goal" else condition)
        return self.unnorm_action(self.policy.select_action(obs))


def load_backbone(policy, path: str) -> None:
    """A torchvision resnet18 state_dict (local file) into every image encoder's trunk, which
    lerobot builds as ``nn.Sequential(conv1, bn1, relu, maxpool, layer1..layer4)``."""
    from pathlib import Path

    try:
        state = torch.load(Path(path).expanduser(), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001
        raise TrainError(f"pretrained_backbone: {path}: not a torch state_dict ({exc}); fetch it on a machine with "
                         "internet: python -c \"import torch, torchvision; torch.save(torchvision.models.resnet18("
                         "weights='IMAGENET1K_V1').state_dict(), 'resnet18.pth')\"") from None
    index = {"conv1": 0, "bn1": 1, "layer1": 4, "layer2": 5, "layer3": 6, "layer4": 7}
    mapped = {}
    for k, v in state.items():
        head, _, rest = k.partition(".")
        if head in index:
            mapped[f"{index[head]}.{rest}"] = v
    encoders = policy.diffusion.rgb_encoder
    for enc in encoders if isinstance(encoders, nn.ModuleList) else [encoders]:
        missing, _ = enc.backbone.load_state_dict(mapped, strict=False)
        if missing:
            raise TrainError(f"pretrained_backbone: {path}: not a resnet18 state_dict (missing {missing[:3]}...)")
