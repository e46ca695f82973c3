"""The ``latents`` stage: the FSD's frozen VAE encoder on every stored frame, computed once, cached.

InstructPix2Pix (UniSkill's FSD) encodes I_t and I_t+k with a frozen ``AutoencoderKL`` at every
step of every epoch; the encoder's output on a stored frame never changes, so it is computed
here once and stored beside the frame as ``{key}.{i:06d}.latent.npy``: a ``.npy`` array of
``latents.dtype`` (fp16 by default), shape ``(C, h, w)`` = the distribution's mean times the
scale (what ``FSD.encode`` computes), or ``(2, C, h, w)`` = [scaled mean, log-variance] with
``logvar: true`` (a sample is ``mean + scale * exp(logvar / 2) * eps``). The frame is first
resized to ``resolution`` exactly as the trainer's collate resizes it (bilinear, antialiased), so
a stored latent equals the trainer's on-the-fly encode at ``data.image_size == resolution``.

The VAE's fingerprint is a hash of its config and its weights *as loaded* (not of the files), so
the trainer can check an in-memory VAE against a manifest (``vae_fingerprint``), and a
checkpoint re-saved in another file format keeps its cache entries. The VAE is therefore loaded
(on the CPU) when the stage starts, even for a warm rebuild; it runs only on cache misses. Like
depth, each frame is encoded in its own forward pass, so its bytes never depend on its batch.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uniskill_data.config import VAE_HF_REPO, LatentsConfig
from uniskill_data.depth_cache import CacheSpace
from uniskill_data.errors import MissingDependencyError, UniskillError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.stages.frame_model import (
    CachedOutput,
    FrameModelStage,
    cpu_threads,
    device_class,
    library_versions,
    resolve_device,
)

LATENT_SUFFIX = "latent.npy"  # per-frame member suffix: {key}.{i:06d}.latent.npy
# Bump when the preprocessing or what is stored changes: it is part of every cache key.
PREPROCESSING = "bilinear-aa-mean-v1"
_WEIGHTS = ("diffusion_pytorch_model.safetensors", "diffusion_pytorch_model.bin")
_NP_DTYPES = {"fp16": np.float16, "fp32": np.float32}
_TORCH_DTYPES = {"fp32": "float32", "fp16": "float16", "bf16": "bfloat16"}
FETCH_VAE = f"hf download {VAE_HF_REPO} --include 'vae/*' --local-dir instruct-pix2pix"


class VAEModelError(UniskillError):
    """The VAE checkpoint is missing, incomplete or not loadable; the message says how to get it."""


class LatentsError(UniskillError):
    """The latents stage cannot process a sample; the message names the sample and frame."""


# --- storage -----------------------------------------------------------------------------------


def encode_latent(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def decode_latent(blob: bytes) -> np.ndarray:
    """A stored ``.latent.npy`` -> its array (C, h, w), or (2, C, h, w) with the log-variance."""
    try:
        return np.load(io.BytesIO(blob), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise LatentsError(f"not a .npy latent ({exc})") from None


# --- the checkpoint ----------------------------------------------------------------------------


def vae_dir(path: Path) -> Path:
    """The AutoencoderKL folder: ``path`` itself, or its ``vae/`` (an FSD / InstructPix2Pix
    checkpoint). Fails early, saying how to get the weights; nothing is ever downloaded."""
    how = (f"get it on a machine with internet with `{FETCH_VAE}` (pip install huggingface_hub), copy the "
           "folder here and set latents.model to it (the folder, or its vae/)")
    path = Path(path)
    if not path.is_dir():
        raise VAEModelError(f"latents.model: no VAE directory at {path}; {how}")
    for d in (path / "vae", path):
        if (d / "config.json").is_file():
            if not any((d / w).is_file() for w in _WEIGHTS):
                raise VAEModelError(f"latents.model: {d} has a config.json but no weights ({' or '.join(_WEIGHTS)}); {how}")
            return d
    raise VAEModelError(f"latents.model: {path} is not an AutoencoderKL folder (no config.json there or in vae/); {how}")


def load_vae(path: Path):
    """The AutoencoderKL in ``path`` (or ``path/vae``), on the CPU in fp32, offline, in eval mode."""
    d = vae_dir(path)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    try:
        from diffusers import AutoencoderKL
    except ImportError as exc:
        raise MissingDependencyError(f"the latents stage needs torch and diffusers ({exc}); pip install uniskill-data") from None
    try:
        vae = AutoencoderKL.from_pretrained(str(d), local_files_only=True, low_cpu_mem_usage=False)
    except (OSError, ValueError, KeyError, RuntimeError, TypeError) as exc:
        raise VAEModelError(f"latents.model: cannot load the AutoencoderKL in {d}: {exc}") from None
    return vae.float().eval()


def vae_fingerprint(vae) -> str:
    """sha256 over the VAE's config (public keys) and every weight as float32 (names, shapes,
    bytes): the same for the same weights, whether loaded from disk or built in memory."""
    h = hashlib.sha256()
    config = {k: v for k, v in dict(vae.config).items() if not k.startswith("_")}
    h.update(json.dumps(config, sort_keys=True, default=list).encode())
    for name, t in sorted(vae.state_dict().items()):
        arr = t.detach().float().cpu().contiguous().numpy()
        h.update(f"\0{name}\0{arr.shape}\0".encode())
        h.update(arr.tobytes())
    return h.hexdigest()[:32]


def latent_shape(vae, resolution: int, logvar: bool) -> list[int]:
    f = 2 ** (len(vae.config.block_out_channels) - 1)
    c, s = int(vae.config.latent_channels), resolution // f
    return [2, c, s, s] if logvar else [c, s, s]


@dataclass
class LatentModel:
    """The VAE encoder on the stage's device, and what it stores per frame."""

    vae: Any
    device: str
    precision: str
    resolution: int
    scale: float
    dtype: str
    logvar: bool
    forward_passes: int = 0
    batches: int = 0

    def infer(self, frames: list[np.ndarray], pool: ThreadPoolExecutor | None = None) -> list[CachedOutput]:
        # One forward pass per frame, as depth does: a batched pass gives a frame other last bits.
        self.batches += 1
        out = []
        for frame in frames:
            arr = self.encode(frame)
            mean = arr[0] if self.logvar else arr
            out.append(CachedOutput(encode_latent(arr), float(mean.min()), float(mean.max()), float(mean.astype(np.float64).mean())))
        return out

    def encode(self, frame: np.ndarray) -> np.ndarray:
        """RGB uint8 HxWx3 -> the stored array, in the stored dtype."""
        import torch
        import torch.nn.functional as F

        with torch.inference_mode():
            x = torch.from_numpy(frame).permute(2, 0, 1)[None].float().div_(255)
            if x.shape[-2:] != (self.resolution, self.resolution):  # as the trainer's collate resizes
                x = F.interpolate(x, size=(self.resolution, self.resolution), mode="bilinear", antialias=True,
                                  align_corners=False).clamp_(0, 1)
            x = (x * 2 - 1).to(self.device, getattr(torch, _TORCH_DTYPES[self.precision]))
            dist = self.vae.encode(x).latent_dist
            self.forward_passes += 1
            mean = dist.mean.float()[0] * self.scale
            arr = torch.stack([mean, dist.logvar.float()[0]]) if self.logvar else mean
            arr = arr.cpu().numpy()
        if not np.isfinite(arr).all():
            raise LatentsError(f"the VAE gave a non-finite latent in {self.precision}; use latents.precision: fp32")
        return arr.astype(_NP_DTYPES[self.dtype])


# --- the stage ---------------------------------------------------------------------------------


@dataclass
class LatentsStage(FrameModelStage):
    """Adds ``per_frame["latent.npy"]`` and ``meta["latents"]`` (``info()``) to every sample: the
    ``latents`` configuration of the per-frame model stage (``stages/frame_model.py``)."""

    name = "latents"
    suffix = LATENT_SUFFIX
    error = LatentsError

    def __post_init__(self) -> None:
        cfg: LatentsConfig = self.config
        self.vae = load_vae(cfg.model)
        self.fingerprint = vae_fingerprint(self.vae)
        self.scale = float(cfg.scale if cfg.scale is not None else getattr(self.vae.config, "scaling_factor", 1.0))
        self.device, self.precision = resolve_device(cfg.device, cfg.precision, "latents", VAEModelError)
        self.shape = latent_shape(self.vae, cfg.resolution, cfg.logvar)
        super().__post_init__()

    def cache_space(self) -> CacheSpace:
        c = self.config
        what = PREPROCESSING + ("+logvar" if c.logvar else "")
        return CacheSpace(
            model=self.fingerprint,
            resolution=c.resolution,
            variant=(f"{what}/npy-{c.dtype}/scale-{self.scale!r}/{device_class(self.device)}/{self.precision}"
                     f"/{library_versions('torch', 'diffusers')}"),
        )

    def load_model(self) -> LatentModel:
        import torch

        if self.device == "cpu":
            torch.set_num_threads(self.config.threads or cpu_threads())
        vae = self.vae.to(self.device)
        if self.precision != "fp32":
            vae = vae.to(dtype=getattr(torch, _TORCH_DTYPES[self.precision]))
        c = self.config
        return LatentModel(vae, self.device, self.precision, c.resolution, self.scale, c.dtype, c.logvar)

    def info(self) -> dict[str, Any]:
        """What a reader needs to use the stored latents: the VAE, the input size, the layout."""
        c = self.config
        return {"model": self.fingerprint, "resolution": c.resolution, "dtype": c.dtype, "shape": self.shape,
                "scale": self.scale, "logvar": c.logvar, "member": LATENT_SUFFIX}

    def finish(self, sample: EpisodeSample, stats: list[tuple[float, float, float]]) -> None:
        sample.meta["latents"] = self.info()


def latent_previewer(manifest, model: str | Path | None = None):
    """A function stored ``.latent.npy`` blob -> uint8 HxWx3: the VAE decoder's image of the
    stored latent (``inspect --latents-preview``), with the VAE the latents were made with
    (``model``, else the manifest's ``latents.model`` path), checked by fingerprint."""
    import torch

    info = manifest.latents
    if info is None:
        raise LatentsError("--latents-preview: the dataset has no stored latents (build it with latents:)")
    path = Path(model or (manifest.pipeline.get("latents") or {}).get("model", ""))
    vae = load_vae(path)
    if vae_fingerprint(vae) != info.model:
        raise LatentsError(f"--latents-preview: the VAE at {path} is not the one the latents were made with "
                           f"(fingerprint {vae_fingerprint(vae)}, the manifest's {info.model})")

    def preview(blob: bytes) -> np.ndarray:
        arr = decode_latent(blob)
        mean = arr[0] if arr.ndim == 4 else arr
        with torch.inference_mode():
            img = vae.decode(torch.from_numpy(mean.astype(np.float32))[None] / info.scale).sample[0]
        return ((img.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8).permute(1, 2, 0).numpy()

    return preview
