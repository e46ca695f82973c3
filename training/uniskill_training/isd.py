"""Inverse skill dynamics: z = ISD(I_t, I_t+k, D_t, D_t+k) (the paper's section 3, appendix C).

ResNet-18 features of each frame (512 x 7 x 7 at 224 px with all four stages) are resized to a
``tokens x tokens`` grid (14 x 14 in the paper); depth is cut into patches of the same grid
(patch 16 at 224 px) and embedded; the two are concatenated per token and projected to d.
Spatial and temporal position embeddings are added, then ST-Transformer blocks attend over
space within a frame and causally over time per token (I_t+k sees I_t, never the reverse).
The last frame's tokens are mean-pooled and mapped to z.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import nn

from uniskill_training.config import ISDConfig
from uniskill_training.errors import TrainError

# torchvision's ImageNet statistics: the ResNet expects inputs normalised with them.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
RESNET_CHANNELS = {1: 64, 2: 128, 3: 256, 4: 512}


def resnet18_trunk(layers: int) -> nn.Sequential:
    """torchvision's ResNet-18 (random init) up to stage ``layers``, without pool and fc; its
    parameter names stay those of torchvision so that its state_dict loads into it."""
    from torchvision.models import resnet18

    net = resnet18(weights=None)
    parts = [("conv1", net.conv1), ("bn1", net.bn1), ("relu", net.relu), ("maxpool", net.maxpool)]
    parts += [(f"layer{i}", getattr(net, f"layer{i}")) for i in range(1, layers + 1)]
    return nn.Sequential(OrderedDict(parts))


class STBlock(nn.Module):
    """Spatial attention, causal temporal attention, MLP; pre-norm residuals."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm_s, self.norm_t, self.norm_m = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.spatial = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.temporal = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, n, d = x.shape
        s = self.norm_s(x).reshape(b * t, n, d)  # attend over the tokens of one frame
        x = x + self.spatial(s, s, s, need_weights=False)[0].reshape(b, t, n, d)
        # attend over the frames of one token position, each frame only to itself and earlier ones
        q = self.norm_t(x).permute(0, 2, 1, 3).reshape(b * n, t, d)
        causal = torch.triu(torch.ones(t, t, dtype=torch.bool, device=x.device), diagonal=1)
        y = self.temporal(q, q, q, attn_mask=causal, need_weights=False)[0]
        x = x + y.reshape(b, n, t, d).permute(0, 2, 1, 3)
        return x + self.mlp(self.norm_m(x))


class ISD(nn.Module):
    def __init__(self, cfg: ISDConfig, image_size: int):
        super().__init__()
        self.cfg = cfg
        self.image_size = image_size
        self.backbone = resnet18_trunk(cfg.resnet_layers)
        feat = RESNET_CHANNELS[cfg.resnet_layers]
        in_dim = feat
        if cfg.depth:
            if image_size % cfg.tokens:
                raise TrainError(f"isd.tokens={cfg.tokens} must divide data.image_size={image_size} (depth patches)")
            patch = image_size // cfg.tokens
            self.depth_embed = nn.Conv2d(1, cfg.depth_dim, kernel_size=patch, stride=patch)
            in_dim += cfg.depth_dim
        self.proj = nn.Linear(in_dim, cfg.dim)
        n = cfg.tokens * cfg.tokens
        self.pos_space = nn.Parameter(torch.randn(1, 1, n, cfg.dim) * 0.02)
        self.pos_time = nn.Parameter(torch.randn(1, 2, 1, cfg.dim) * 0.02)
        self.blocks = nn.ModuleList(STBlock(cfg.dim, cfg.heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.blocks))
        self.norm = nn.LayerNorm(cfg.dim)
        self.head = nn.Linear(cfg.dim, cfg.skill_dim)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def tokens(self, image: torch.Tensor, depth: torch.Tensor | None) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] and (B, H, W) depth in [0, 1] -> (B, tokens^2, d)."""
        g = self.cfg.tokens
        f = self.backbone((image - self.mean) / self.std)
        if f.shape[-1] != g or f.shape[-2] != g:  # 7 x 7 at 224 px -> 14 x 14, as in the paper
            f = F.interpolate(f, size=(g, g), mode="bilinear", align_corners=False)
        parts = [f]
        if self.cfg.depth:
            if depth is None:
                raise TrainError("isd.depth=true but the batch has no depth maps: build with depth: or set isd.depth=false")
            parts.append(self.depth_embed(depth.unsqueeze(1)))
        x = torch.cat(parts, dim=1).flatten(2).transpose(1, 2)  # (B, g*g, C)
        return self.proj(x)

    def forward(self, frame_t, frame_tk, depth_t=None, depth_tk=None) -> torch.Tensor:
        x = torch.stack([self.tokens(frame_t, depth_t), self.tokens(frame_tk, depth_tk)], dim=1)  # (B, 2, N, d)
        x = x + self.pos_space + self.pos_time
        for block in self.blocks:
            x = block(x)
        return self.head(self.norm(x[:, -1]).mean(dim=1))  # pooled over the last frame's tokens
