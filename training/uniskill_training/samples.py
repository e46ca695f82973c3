"""samples/step-N.png: one row per pair, columns I_t | predicted I_t+k | true I_t+k."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch


def write_grid(path: Path, frame_t: torch.Tensor, predicted: torch.Tensor, frame_tk: torch.Tensor) -> Path:
    from PIL import Image

    rows = [torch.cat([a, b, c], dim=2) for a, b, c in zip(frame_t, predicted, frame_tk)]  # (3, H, 3W)
    grid = torch.cat(rows, dim=1).float().clamp(0, 1)  # (3, nH, 3W), values in [0, 1]
    img = (grid.permute(1, 2, 0).cpu().numpy() * 255).round().astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)
    return path
