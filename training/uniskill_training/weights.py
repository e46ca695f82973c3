"""Pretrained weights from local paths only. A missing file fails before anything is built,
with the command that fetches it on a machine with internet (nothing is ever downloaded here)."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from uniskill_training.config import TrainConfig
from uniskill_training.errors import TrainError

FETCH_RESNET = (
    "python -c \"import torch, torchvision; torch.save(torchvision.models.resnet18(weights='IMAGENET1K_V1')"
    ".state_dict(), 'resnet18.pth')\""
)
FETCH_IP2P = "huggingface-cli download timbrooks/instruct-pix2pix --include 'unet/*' 'vae/*' --local-dir instruct-pix2pix"


def check_weights(cfg: TrainConfig) -> None:
    """Every local weight file the config needs is there (``init: random`` needs none)."""
    if cfg.init == "random":
        return
    problems = []
    p = cfg.weights.resnet18
    if not p or not Path(p).expanduser().is_file():
        problems.append(
            f"weights.resnet18: ResNet-18 ImageNet weights not found at {p!r}; fetch them on a machine with internet with "
            f"`{FETCH_RESNET}` and --set weights.resnet18=PATH")
    if cfg.fsd.space == "latent":
        q = cfg.weights.instruct_pix2pix
        root = Path(q).expanduser() if q else None
        if root is None or not all((root / sub / "config.json").is_file() for sub in ("unet", "vae")):
            problems.append(
                f"weights.instruct_pix2pix: no InstructPix2Pix checkpoint (unet/ and vae/) at {q!r}; fetch it with "
                f"`{FETCH_IP2P}` and --set weights.instruct_pix2pix=DIR")
    if problems:
        raise TrainError("; ".join(problems) + " (or --set init=random for an untrained model)")


def load_resnet(trunk: nn.Module, path: str) -> None:
    """torchvision's resnet18 state_dict into the trunk (pool and fc, which it lacks, are dropped)."""
    try:
        state = torch.load(Path(path).expanduser(), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unreadable file gets the same one-line answer
        raise TrainError(f"weights.resnet18: {path}: not a torch state_dict: {exc}") from None
    own = trunk.state_dict()
    wanted = {k: v for k, v in state.items() if k in own}
    missing = sorted(set(own) - set(wanted))
    if missing:
        raise TrainError(f"weights.resnet18: {path} lacks {len(missing)} ResNet-18 tensors (first: {missing[0]}); is it resnet18?")
    trunk.load_state_dict(wanted)


def load_pretrained_unet_vae(path: str):
    from diffusers import AutoencoderKL, UNet2DConditionModel

    root = Path(path).expanduser()
    return (UNet2DConditionModel.from_pretrained(root, subfolder="unet"),
            AutoencoderKL.from_pretrained(root, subfolder="vae"))
