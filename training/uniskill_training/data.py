"""Pairs from a manifest into batches for the model, and the loader position a resume needs.

The dataset policy in one place (diffusion_policy's split): which manifest keys the model needs
(``check_manifest``), how an item becomes tensors (``Collate``), and an endless stream of
batches over epochs whose position is a small dict (``PairStream.state_dict``).
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from uniskill_training.config import TrainConfig
from uniskill_training.errors import TrainError


def has_depth(manifest) -> bool:
    return bool(manifest.pipeline.get("depth")) or manifest.report.depth is not None


def check_manifest(path: str | Path, cfg: TrainConfig):
    """The manifest, if this config can train on it."""
    from uniskill_data.shards.manifest import load_manifest

    manifest, _ = load_manifest(path)
    if cfg.isd.depth and not has_depth(manifest):
        raise TrainError(f"{path}: the dataset has no depth maps and isd.depth is true: "
                         "build with depth: or set isd.depth=false")
    if manifest.totals.pairs == 0:
        raise TrainError(f"{path}: the dataset has no pairs to train on")
    return manifest


def latents_plan(manifest, fsd, cfg: TrainConfig) -> tuple[bool, str | None]:
    """Whether the latents stored in the dataset can replace FSD's on-the-fly VAE encode, and
    why (None: pixel space, nothing to say). Only for the same VAE (its weights' fingerprint),
    input size and scale: anything else would train on another model's latents."""
    if fsd.vae is None:
        return False, None
    info = manifest.latents
    if info is None:
        return False, "encoding latents on the fly: the dataset has no stored latents (build it with latents:)"
    from uniskill_data.stages.latents import vae_fingerprint

    mine = vae_fingerprint(fsd.vae)
    scale = float(fsd.vae.config.scaling_factor)
    if info.model != mine:
        why = f"its latents were made by another VAE (fingerprint {info.model}, this model's VAE is {mine})"
    elif info.resolution != cfg.data.image_size:
        why = f"its latents were made at {info.resolution} px and data.image_size is {cfg.data.image_size}"
    elif abs(info.scale - scale) > 1e-12 * scale:
        why = f"its latents are scaled by {info.scale}, this VAE's scaling_factor is {scale}"
    else:
        return True, f"using the dataset's stored latents (VAE {mine}, {info.resolution} px, {info.dtype}): no VAE encode"
    return False, f"encoding latents on the fly: {why}"


def to_tensors(items: list[dict], size: int, depth: bool, latents: bool = False) -> dict:
    """uint8 (H, W, 3) frames -> float (B, 3, size, size) in [0, 1]; depth -> (B, size, size);
    stored latents -> float (B, C, h, w)."""
    out = {}
    if latents:
        for key in ("latent_t", "latent_tk"):
            out[key] = torch.stack([it[key] for it in items]).float()
    for key in ("frame_t", "frame_tk"):
        x = torch.stack([it[key] for it in items]).permute(0, 3, 1, 2).float().div_(255)
        out[key] = _resize(x, size)
    if depth:
        for key in ("depth_t", "depth_tk"):
            d = torch.stack([it[key] for it in items]).unsqueeze(1).float()
            out[key] = _resize(d, size).squeeze(1)
    return out


def _resize(x: torch.Tensor, size: int) -> torch.Tensor:
    if x.shape[-1] == size and x.shape[-2] == size:
        return x
    return F.interpolate(x, size=(size, size), mode="bilinear", antialias=True, align_corners=False).clamp_(0, 1)


class Collate:
    """A DataLoader collate_fn (picklable, so that it runs in the workers)."""

    def __init__(self, size: int, depth: bool, latents: bool = False):
        self.size, self.depth, self.latents = size, depth, latents

    def __call__(self, items: list[dict]) -> dict:
        return to_tensors(items, self.size, self.depth, self.latents)


def _one_thread(_worker_id: int) -> None:
    """A loader worker decodes with one thread: the trainer's own threads already use the cores,
    and oversubscribed OpenMP threads spin instead of working."""
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


class PairStream:
    """Endless batches of ``PairDataset(mode="random")`` over epochs, k redrawn for every pair.

    The position is ``{"epoch", "batches", "loader"}``; "loader" is torchdata's
    ``StatefulDataLoader.state_dict()`` (each worker's place in its epoch, from
    ``PairDataset.state_dict()``), so a resumed stream yields exactly the batch that would have
    come next, at any number of workers, without decoding the batches before it.
    """

    def __init__(self, manifest_path: str | Path, cfg: TrainConfig, latents: bool = False):
        from uniskill_data import PairDataset

        d = cfg.data
        self.cfg = cfg
        # balance="drop": every rank gets the same number of pairs, so DDP ranks stay in step
        self.dataset = PairDataset(manifest_path, mode="random", seed=cfg.seed, k_seconds=d.k_seconds,
                                   shuffle_buffer=d.shuffle_buffer, with_depth=cfg.isd.depth, with_latents=latents, balance="drop")
        self.collate = Collate(d.image_size, cfg.isd.depth, latents)
        self.epoch = 0
        self.batches = 0
        self._live = None
        self._resume: dict | None = None

    def state_dict(self) -> dict:
        loader = self._live.state_dict() if self._live is not None else None
        return {"epoch": self.epoch, "batches": self.batches, "loader": loader}

    def load_state_dict(self, state: dict) -> None:
        self.epoch, self.batches, self._resume = int(state["epoch"]), int(state["batches"]), state.get("loader")

    def _loader(self):
        from torchdata.stateful_dataloader import StatefulDataLoader

        d = self.cfg.data
        self.dataset.set_epoch(self.epoch)
        return StatefulDataLoader(
            self.dataset, batch_size=d.batch_size, num_workers=d.num_workers, collate_fn=self.collate,
            drop_last=True, persistent_workers=False, worker_init_fn=_one_thread, pin_memory=torch.cuda.is_available(),
            # Never fork: a process that already runs other threads (a viewer's, a library's) can
            # fork a worker holding one of their locks, and that worker waits forever.
            multiprocessing_context="forkserver" if d.num_workers > 0 else None,
            # its own generator: the global torch RNG is never drawn from, so it resumes exactly
            generator=torch.Generator().manual_seed(self.cfg.seed * 100003 + self.epoch))

    def __iter__(self):
        while True:
            loader = self._loader()
            if self._resume is not None:
                loader.load_state_dict(self._resume)
                self._resume = None
            self._live = loader
            for batch in loader:
                self.batches += 1
                yield batch
            if self.batches == 0:
                raise TrainError(f"an epoch gave no batch of {self.cfg.data.batch_size} pairs on this rank: "
                                 "lower data.batch_size or build more pairs")
            self.epoch, self.batches, self._live = self.epoch + 1, 0, None
