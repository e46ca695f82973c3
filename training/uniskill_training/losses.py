"""The training objective: InstructPix2Pix's latent diffusion loss with z as the condition."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from uniskill_training.config import FSDConfig


def cfg_masks(n: int, cfg: FSDConfig, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Classifier-free guidance dropout, one draw per pair: ``drop_image`` of the pairs lose the
    I_t condition only, ``drop_skill`` lose z only, ``drop_both`` lose both (disjoint shares, as
    in InstructPix2Pix's 5 / 5 / 5 %). Returns (image dropped, z dropped) boolean masks."""
    u = torch.rand(n, generator=generator)
    a, b, c = cfg.drop_image, cfg.drop_image + cfg.drop_skill, cfg.drop_image + cfg.drop_skill + cfg.drop_both
    image_only = u < a
    skill_only = (u >= a) & (u < b)
    both = (u >= b) & (u < c)
    return image_only | both, skill_only | both


def diffusion_loss(fsd, target: torch.Tensor, frame_t: torch.Tensor, z: torch.Tensor, schedule,
                   generator: torch.Generator, x0: torch.Tensor | None = None,
                   cond: torch.Tensor | None = None) -> torch.Tensor:
    """Epsilon-prediction MSE. ``target`` and ``frame_t`` are images in [-1, 1]; every random
    draw (timestep, noise, dropout) comes from ``generator`` so that a resumed run repeats it.
    ``x0`` / ``cond``: their latents stored in the dataset (stages/latents.py), when given."""
    x0 = fsd.encode(target) if x0 is None else x0
    cond = fsd.encode(frame_t) if cond is None else cond
    n = len(x0)
    drop_image, drop_skill = cfg_masks(n, fsd.cfg, generator)
    t = torch.randint(0, schedule.config.num_train_timesteps, (n,), generator=generator)
    noise = torch.randn(x0.shape, generator=generator)
    dev = x0.device
    drop_image, drop_skill, t, noise = drop_image.to(dev), drop_skill.to(dev), t.to(dev), noise.to(dev, x0.dtype)
    noisy = schedule.add_noise(x0, noise, t)
    cond = torch.where(drop_image.view(-1, 1, 1, 1), torch.zeros_like(cond), cond)
    pred = fsd.eps(noisy, t, cond, fsd.skill_tokens(z, drop_skill))
    return F.mse_loss(pred.float(), noise.float())
