"""Checkpoints in RUN/checkpoints/step-NNNNNNN.pt: written to a temporary name and renamed (a
killed save never looks complete), the last ``keep`` kept."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from uniskill_training.errors import TrainError


def ckpt_dir(run: Path) -> Path:
    return Path(run) / "checkpoints"


def latest(run: Path) -> Path | None:
    found = sorted(ckpt_dir(run).glob("step-*.pt"))
    return found[-1] if found else None


def load_latest(run: Path, train_command: str) -> dict:
    """The latest checkpoint of a finished or running training, or a clear error saying how to make one."""
    run = Path(run)
    last = latest(run)
    if last is None:
        raise TrainError(f"{run}: no checkpoint in {run / 'checkpoints'}; train first (uniskill-data {train_command})")
    return load(last)


def save(run: Path, step: int, state: dict, keep: int) -> Path:
    d = ckpt_dir(run)
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"step-{step:07d}.pt"
    tmp = path.with_suffix(".pt.tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)
    for old in sorted(d.glob("step-*.pt"))[:-keep]:
        old.unlink()
    return path


def load(path: Path) -> dict:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a truncated or foreign file: one line naming it
        raise TrainError(f"checkpoint {path} cannot be read ({exc}); delete it to resume from the one before") from None
