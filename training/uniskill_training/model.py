"""ISD and FSD as one module, trained jointly: the diffusion loss of FSD flows back into ISD
through z (appendix C: "the ISD receives gradient updates from FSD during training")."""

from __future__ import annotations

import torch
from torch import nn

from uniskill_training.config import TrainConfig
from uniskill_training.fsd import FSD, noise_schedule
from uniskill_training.isd import ISD
from uniskill_training.losses import diffusion_loss


class SkillModel(nn.Module):
    def __init__(self, cfg: TrainConfig):
        super().__init__()
        self.cfg = cfg
        self.isd = ISD(cfg.isd, cfg.data.image_size)
        if cfg.init == "pretrained":
            from uniskill_training.weights import load_resnet

            load_resnet(self.isd.backbone, cfg.weights.resnet18)
        self.fsd = FSD(cfg)
        self.schedule = noise_schedule(cfg.fsd)

    def skills(self, batch: dict) -> torch.Tensor:
        """z for a batch of pairs (images (B, 3, H, W) in [0, 1], depth (B, H, W) in [0, 1])."""
        return self.isd(batch["frame_t"], batch["frame_tk"], batch.get("depth_t"), batch.get("depth_tk"))

    def forward(self, batch: dict, generator: torch.Generator) -> torch.Tensor:
        """The training loss (forward, so that DDP sees it)."""
        z = self.skills(batch)
        return diffusion_loss(self.fsd, batch["frame_tk"] * 2 - 1, batch["frame_t"] * 2 - 1, z, self.schedule, generator,
                              x0=batch.get("latent_tk"), cond=batch.get("latent_t"))  # stored latents, if used

    @torch.no_grad()
    def predict(self, batch: dict, generator: torch.Generator) -> torch.Tensor:
        """FSD's I_t+k for the batch's pairs, in [0, 1]."""
        z = self.skills(batch)
        return (self.fsd.sample(batch["frame_t"] * 2 - 1, z, generator) + 1) / 2
