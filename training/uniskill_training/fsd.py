"""Forward skill dynamics: InstructPix2Pix with z in place of the text embedding.

A diffusers ``UNet2DConditionModel`` sees the noisy target concatenated with the I_t condition
(8 channels in latent space: 4 + 4), and z, projected to the cross-attention width, as a single
``encoder_hidden_states`` token. In ``latent`` space a frozen ``AutoencoderKL`` encodes images
(the paper); in ``pixel`` space the diffusion runs on the [-1, 1] image itself (6 channels), which
is what a small CPU config can afford.
"""

from __future__ import annotations

import torch
from torch import nn

from uniskill_training.config import FSDConfig, TrainConfig
from uniskill_training.errors import TrainError


def noise_schedule(cfg: FSDConfig):
    """The DDPM training schedule (epsilon prediction)."""
    from diffusers import DDPMScheduler

    return DDPMScheduler(num_train_timesteps=cfg.train_timesteps, beta_schedule=cfg.beta_schedule,
                         prediction_type="epsilon", clip_sample=False)


class FSD(nn.Module):
    def __init__(self, cfg: TrainConfig):
        super().__init__()
        from diffusers import AutoencoderKL, UNet2DConditionModel

        f = cfg.fsd
        self.cfg = f
        self.vae = None
        if cfg.init == "pretrained" and f.space == "latent":
            from uniskill_training.weights import load_pretrained_unet_vae

            self.unet, self.vae = load_pretrained_unet_vae(cfg.weights.instruct_pix2pix)
        else:
            channels = 3
            if f.space == "latent":
                v = f.vae
                n = len(v.block_out_channels)
                self.vae = AutoencoderKL(
                    in_channels=3, out_channels=3, latent_channels=v.latent_channels,
                    block_out_channels=v.block_out_channels, layers_per_block=v.layers_per_block,
                    norm_num_groups=v.norm_num_groups, scaling_factor=v.scaling_factor,
                    down_block_types=("DownEncoderBlock2D",) * n, up_block_types=("UpDecoderBlock2D",) * n)
                channels = v.latent_channels
            u = f.unet
            n = len(u.block_out_channels)
            if len(u.cross_attention) != n or not any(u.cross_attention):
                raise TrainError(f"fsd.unet.cross_attention needs one flag per level ({n}) and at least one true, "
                                 f"got {list(u.cross_attention)}")
            # Stable Diffusion's layout is (True, True, True, False): z reaches every level but the lowest.
            down = tuple("CrossAttnDownBlock2D" if a else "DownBlock2D" for a in u.cross_attention)
            up = tuple("CrossAttnUpBlock2D" if a else "UpBlock2D" for a in reversed(u.cross_attention))
            self.unet = UNet2DConditionModel(
                in_channels=2 * channels, out_channels=channels, block_out_channels=u.block_out_channels,
                layers_per_block=u.layers_per_block, cross_attention_dim=u.cross_attention_dim,
                attention_head_dim=u.attention_head_dim, norm_num_groups=u.norm_num_groups,
                down_block_types=down, up_block_types=up)
        if self.vae is not None:
            self.vae.requires_grad_(False)  # frozen, as in InstructPix2Pix
            self.vae.eval()
        latent = self.vae.config.latent_channels if self.vae is not None else 3
        if self.unet.config.in_channels != 2 * latent:
            raise TrainError(f"the UNet takes {self.unet.config.in_channels} input channels; FSD needs {2 * latent} "
                             "(noisy target + I_t condition)")
        width = self.unet.config.cross_attention_dim
        self.skill_proj = nn.Linear(cfg.isd.skill_dim, width)
        # What the UNet sees when z is dropped (CFG): a learned "no skill" token, as the empty
        # prompt's embedding is in InstructPix2Pix.
        self.null_skill = nn.Parameter(torch.zeros(1, 1, width))

    def train(self, mode: bool = True):
        super().train(mode)
        if self.vae is not None:
            self.vae.eval()  # frozen: never in training mode
        return self

    # images are (B, 3, H, W) in [-1, 1]
    @torch.no_grad()
    def encode(self, image: torch.Tensor) -> torch.Tensor:
        if self.vae is None:
            return image
        # the distribution's mode, not a sample: the same latent for the same image, every time
        return self.vae.encode(image).latent_dist.mode() * self.vae.config.scaling_factor

    @torch.no_grad()
    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        if self.vae is None:
            return latent.clamp(-1, 1)
        return self.vae.decode(latent / self.vae.config.scaling_factor).sample.clamp(-1, 1)

    def skill_tokens(self, z: torch.Tensor, drop_skill: torch.Tensor | None = None) -> torch.Tensor:
        tok = self.skill_proj(z).unsqueeze(1)  # (B, 1, width): one encoder_hidden_states token
        if drop_skill is not None:
            tok = torch.where(drop_skill.view(-1, 1, 1), self.null_skill.to(tok.dtype).expand_as(tok), tok)
        return tok

    def eps(self, noisy: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return self.unet(torch.cat([noisy, cond], dim=1), t, encoder_hidden_states=tokens).sample

    @torch.no_grad()
    def sample(self, frame_t: torch.Tensor, z: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """I_t+k predicted from I_t and z: DDIM over ``sample_steps``, with InstructPix2Pix's
        two-scale guidance when a scale is not 1."""
        from diffusers import DDIMScheduler

        sched = DDIMScheduler.from_config(noise_schedule(self.cfg).config)
        sched.set_timesteps(self.cfg.sample_steps)
        cond = self.encode(frame_t)
        tokens = self.skill_tokens(z)
        guided = self.cfg.guidance_image != 1 or self.cfg.guidance_skill != 1
        x = torch.randn(cond.shape, generator=generator, device="cpu").to(cond.device, cond.dtype)
        for t in sched.timesteps:
            tt = t.expand(len(x)).to(x.device)
            e_full = self.eps(x, tt, cond, tokens)
            if guided:
                null = self.null_skill.to(tokens.dtype).expand_as(tokens)
                e_img = self.eps(x, tt, cond, null)
                e_none = self.eps(x, tt, torch.zeros_like(cond), null)
                e_full = (e_none + self.cfg.guidance_image * (e_img - e_none)
                          + self.cfg.guidance_skill * (e_full - e_img))
            x = sched.step(e_full, t, x).prev_sample
        return self.decode(x)
