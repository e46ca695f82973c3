"""``skills eval-fsd``: FSD's predicted I_t+k against the truth on held-out pairs, beside the
copy-I_t baseline (predict that nothing moves). MSE and PSNR on [0, 1] RGB at the run's
image_size; PSNR per pair, then averaged. The pairs are the dataset's built pairs (fixed mode,
build order), so every run is scored on the same ones: build the held-out episodes into their
own dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from uniskill_training import checkpoint
from uniskill_training.config import load_config, read_yaml
from uniskill_training.errors import TrainError


def load_model(run: str | Path, device: str = "cpu"):
    """RUN's latest ISD + FSD. Built from its config with random init and then given the
    checkpoint's weights, so the pretrained files need not be on this machine (the default
    ``fsd.unet`` / ``fsd.vae`` keys are InstructPix2Pix's own architecture)."""
    from uniskill_training.model import SkillModel

    run = Path(run)
    state = checkpoint.load_latest(run, "train skills")
    cfg = load_config(read_yaml(run / "config.yaml"), where=str(run / "config.yaml"))
    model = SkillModel(cfg.model_copy(update={"init": "random"}))
    model.load_state_dict(state["model"])
    return model.to(device).eval(), cfg


def psnr(mse: np.ndarray) -> np.ndarray:
    return 10 * np.log10(1.0 / np.maximum(mse, 1e-12))


@torch.no_grad()
def evaluate_fsd(run: str | Path, manifest: str | Path, *, limit: int = 256, batch_size: int = 16,
                 device: str = "cpu", seed: int = 0) -> dict:
    from uniskill_data import PairDataset
    from uniskill_training.data import check_manifest, to_tensors

    model, cfg = load_model(run, device)
    check_manifest(manifest, cfg)
    ds = PairDataset(manifest, mode="fixed", shuffle=False, with_depth=cfg.isd.depth)
    gen = torch.Generator().manual_seed(seed)
    fsd_mse, copy_mse, items = [], [], []

    def flush():
        b = {k: v.to(device) for k, v in to_tensors(items, cfg.data.image_size, cfg.isd.depth).items()}
        pred = model.predict(b, gen).float()
        fsd_mse.append(((pred - b["frame_tk"]) ** 2).mean(dim=(1, 2, 3)).cpu().numpy())
        copy_mse.append(((b["frame_t"] - b["frame_tk"]) ** 2).mean(dim=(1, 2, 3)).cpu().numpy())
        items.clear()

    for n, item in enumerate(ds):
        if n >= limit:
            break
        items.append(item)
        if len(items) == batch_size:
            flush()
    if items:
        flush()
    if not fsd_mse:
        raise TrainError(f"{manifest}: no pairs to evaluate")
    f, c = np.concatenate(fsd_mse), np.concatenate(copy_mse)
    return {"run": str(run), "manifest": str(manifest), "pairs": int(len(f)),
            "fsd": {"mse": float(f.mean()), "psnr": float(psnr(f).mean())},
            "copy_baseline": {"mse": float(c.mean()), "psnr": float(psnr(c).mean())},
            "fsd_better": bool(f.mean() < c.mean())}
