"""The ``depth`` stage: Depth-Anything-V2 depth for every stored frame, computed once, cached.

Each stored frame gets a depth map of the same size, stored beside it in the shard as
``{key}.{i:06d}.depth.png``: relative inverse depth (larger = nearer), min-max normalised per
frame to [0, 1] as the official UniSkill code does, quantised to a 16-bit grey PNG
(``round(d * 65535)``, so at most 1/131070 absolute error).

The stage runs in one place, the build's main process, and feeds the shard writers: a model per
worker process would multiply its memory (weights plus activations) and make the workers fight
over the same cores or GPU. Frames are gathered across episodes into steps of ``batch_size``, but
the model sees one frame per forward pass, so a frame's stored depth never depends on its batch
(see ``DepthModel.infer``). Only cache misses reach the model, and each unique frame is inferred
once per build however many episodes or pairs use it. Maps wait for their sample in a spool file
(shards/spool.py), so a long episode is never held in memory.
The model is loaded on the first miss, so a fully warm rebuild never loads it.
"""

from __future__ import annotations

import json
import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from uniskill_data.config import DEPTH_HF_REPO, DepthConfig  # the schema owns the options; re-exported here
from uniskill_data.depth_cache import CachedDepth, CacheSpace
from uniskill_data.errors import MissingDependencyError, UniskillError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.stages.frame_model import (
    FrameModelStage,
    cpu_threads,
    device_class,  # noqa: F401 - re-exported
    file_fingerprint,
    library_versions,
)
from uniskill_data.stages.frame_model import resolve_device as _resolve_device

if TYPE_CHECKING:
    import torch


DEPTH_SUFFIX = "depth.png"  # per-frame member suffix in the shard: {key}.{i:06d}.depth.png
PNG16_MAX = 65535
PNG16_MAX_ERROR = 0.5 / PNG16_MAX  # = 1/131070, the worst rounding error of the stored value
# Bump when the post-processing below changes: it is part of every cache key.
NORMALISATION = "bilinear-minmax-v2"  # v2: one forward pass per frame
HF_REPO = DEPTH_HF_REPO
FLAT_RELATIVE_SPAN = 1e-5  # a frame whose prediction varies less than this (relative) is flat
WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin")
_FINGERPRINTED = re.compile(r"(config\.json|preprocessor_config\.json|.*\.safetensors|.*\.safetensors\.index\.json|.*\.bin)")


class DepthModelError(UniskillError):
    """The depth checkpoint is missing, incomplete or not loadable; the message says how to get it."""


class DepthError(UniskillError):
    """The depth stage cannot process a sample; the message names the sample and frame."""


# --- storage -----------------------------------------------------------------------------------


def encode_depth(depth01: np.ndarray) -> bytes:
    """float [0, 1] HxW -> 16-bit grey PNG (``round(d * 65535)``)."""
    q = np.clip(np.rint(np.asarray(depth01, dtype=np.float64) * PNG16_MAX), 0, PNG16_MAX).astype(np.uint16)
    ok, buf = cv2.imencode(".png", q, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise DepthError(f"cv2 failed to encode a {q.shape} depth map as PNG")
    return buf.tobytes()


def decode_depth(blob: bytes) -> np.ndarray:
    """A stored ``.depth.png`` -> float32 HxW in [0, 1] (relative inverse depth, larger = nearer)."""
    arr = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None or arr.dtype != np.uint16 or arr.ndim != 2:
        got = "undecodable bytes" if arr is None else f"{arr.dtype} array of shape {arr.shape}"
        raise DepthError(f"not a 16-bit grey depth PNG ({got})")
    return arr.astype(np.float32) / np.float32(PNG16_MAX)


# --- the checkpoint ----------------------------------------------------------------------------


def check_model_dir(path: Path) -> Path:
    """Fail early, and say how to get the weights, if ``path`` is not a complete checkpoint."""
    how = (
        f"get it on a machine with internet with `hf download {HF_REPO} --local-dir {path}` "
        "(pip install huggingface_hub), copy the folder here and set depth.model to it"
    )
    if not path.is_dir():
        raise DepthModelError(f"depth.model: no model directory at {path}; {how}")
    missing = [n for n in ("config.json", "preprocessor_config.json") if not (path / n).is_file()]
    if not any((path / n).is_file() for n in WEIGHT_FILES):
        missing.append(" or ".join(WEIGHT_FILES[:1] + WEIGHT_FILES[2:]))
    if missing:
        raise DepthModelError(f"depth.model: {path} is not a complete checkpoint (missing {', '.join(missing)}); {how}")
    return path


def model_fingerprint(path: Path) -> str:
    """sha256 over the checkpoint's config, processor config and weight files (names and bytes).
    About 0.3 s for the 99 MB Small checkpoint, once per build."""
    files = sorted(p for p in check_model_dir(path).iterdir() if p.is_file() and _FINGERPRINTED.fullmatch(p.name))
    return file_fingerprint(files)


def resolve_device(device: str, precision: str) -> tuple[str, str]:
    """(torch device, precision) for the config: auto -> cuda + fp16 when available, else cpu + fp32."""
    return _resolve_device(device, precision, "depth", DepthModelError)


def cache_variant(store: str, device: str, precision: str) -> str:
    """Everything besides model, resolution and frame that a cached map depends on: the
    post-processing, the storage, where and in what dtype it ran, and the library versions.
    Unchanged since the depth stage became a FrameModelStage, so existing caches stay warm."""
    return f"{NORMALISATION}/{store}/{device_class(device)}/{precision}/{library_versions('torch', 'transformers')}"


# PIL resample codes (what preprocessor_config.json holds) -> torchvision interpolation names.
_INTERPOLATION = {0: "NEAREST", 2: "BILINEAR", 3: "BICUBIC"}
_DTYPES = {"fp32": "float32", "fp16": "float16", "bf16": "bfloat16"}


def _constrain_to_multiple(value: float, multiple: int) -> int:
    return max(multiple, round(value / multiple) * multiple)


@dataclass
class DepthModel:
    """A loaded checkpoint and its preprocessing, read from the checkpoint's image processor.

    Preprocessing is done here in torch on the model's device (one batched resize and normalise)
    and matches ``processor(images, size=resolution)`` exactly: the same torchvision resize
    (interpolation and antialias as the processor sets them), the same fused rescale+normalise.
    """

    module: Any
    device: str
    precision: str
    resolution: int
    mean: list[float]  # per channel, in 0..255 units (rescale fused in, as the processor does)
    std: list[float]
    interpolation: Any
    keep_aspect_ratio: bool
    multiple: int
    forward_passes: int = 0  # model calls: one per frame (see infer)
    frames_inferred: int = 0
    batches: int = 0  # infer() calls: groups of frames gathered for one cache write

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """The processor's output size for a frame: ``resolution`` square, or (keep_aspect_ratio)
        the side scaled least, both snapped to the nearest multiple of ``multiple``."""
        sh, sw = self.resolution / height, self.resolution / width
        if self.keep_aspect_ratio:
            if abs(1 - sw) < abs(1 - sh):
                sh = sw
            else:
                sw = sh
        return _constrain_to_multiple(sh * height, self.multiple), _constrain_to_multiple(sw * width, self.multiple)

    def preprocess(self, frames: list[np.ndarray]) -> torch.Tensor:
        """Same-shape RGB uint8 frames -> pixel_values (N, 3, H, W) on the device, model dtype."""
        import torch
        from torchvision.transforms.v2 import functional as tvF

        batch = torch.from_numpy(np.stack(frames)).to(self.device).permute(0, 3, 1, 2)
        size = list(self.input_size(*batch.shape[-2:]))
        resized = tvF.resize(batch, size, interpolation=self.interpolation, antialias=True)
        pixels = tvF.normalize(resized.to(torch.float32), self.mean, self.std, inplace=True)
        return pixels.to(self._dtype())

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        """The bare model: pixel_values -> predicted relative inverse depth (N, h, w), float32."""
        import torch

        with torch.inference_mode():
            out = self.module(pixel_values=pixel_values).predicted_depth
        self.forward_passes += 1
        self.frames_inferred += int(pixel_values.shape[0])
        return out.float()

    def infer(self, frames: list[np.ndarray], pool: ThreadPoolExecutor | None = None) -> list[CachedDepth]:
        """RGB frames -> stored depth (resized to the frame size, min-max to [0, 1]), each frame
        computed on its own, so its result never depends on which frames share its batch.
        PNG encoding runs on ``pool`` if given (cv2 releases the GIL)."""
        # One forward pass per frame: BLAS/cuDNN pick kernels and reduction orders by the batch
        # shape, so a batched pass gives a frame slightly different floats (measured: every
        # frame differed, by up to one PNG16 step, between batches of 1 and 8 on CPU). Which
        # frames share a batch depends on the cache and on where a resume starts, so batching
        # would make shards depend on the run. Per-frame passes cost little on CPU (the model is
        # compute bound); see the README's depth section for the GPU cost.
        self.batches += 1
        results = [self._infer_one(f) for f in frames]
        blobs = list(pool.map(encode_depth, [d for d, _, _ in results])) if pool is not None else [
            encode_depth(d) for d, _, _ in results]
        return [CachedDepth(blob, a, b, float(d.mean())) for blob, (d, a, b) in zip(blobs, results)]

    def _infer_one(self, frame: np.ndarray) -> tuple[np.ndarray, float, float]:
        import torch
        import torch.nn.functional as F

        h, w = frame.shape[:2]
        raw = self.forward(self.preprocess([frame]))
        with torch.inference_mode():
            shrinking = raw.shape[-2] * raw.shape[-1] > h * w
            depth = F.interpolate(raw[:, None], size=(h, w), mode="bilinear", align_corners=False,
                                  antialias=shrinking)[:, 0]
            lo = depth.amin(dim=(1, 2), keepdim=True)
            hi = depth.amax(dim=(1, 2), keepdim=True)
            span = hi - lo
            # A flat prediction has no relative depth: store zeros rather than divide by zero or
            # stretch float rounding (a few ulps from the resize) to the full [0, 1].
            varied = span > FLAT_RELATIVE_SPAN * torch.maximum(hi.abs(), lo.abs())
            depth01 = torch.where(varied, (depth - lo) / torch.where(varied, span, 1.0), 0.0)
            lo, hi = float(lo.flatten()[0]), float(torch.where(varied, hi, lo).flatten()[0])
            depth01 = depth01[0].cpu().numpy()
        return depth01, lo, hi

    def _dtype(self):
        import torch

        return getattr(torch, _DTYPES[self.precision])


def load_depth_model(config: DepthConfig) -> DepthModel:
    """Load the checkpoint in ``config.model`` through transformers, offline."""
    path = check_model_dir(config.model)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # never reach for the hub, whatever the path says
    try:
        import torch
        from torchvision.transforms.v2 import InterpolationMode
        from transformers import AutoImageProcessor, AutoModelForDepthEstimation
    except ImportError as exc:
        raise MissingDependencyError(
            f"the depth stage needs torch, torchvision and transformers ({exc}); pip install uniskill-data"
        ) from None
    device, precision = resolve_device(config.device, config.precision)
    if device == "cpu":
        torch.set_num_threads(config.threads or cpu_threads())
    try:
        processor = AutoImageProcessor.from_pretrained(str(path), local_files_only=True)
        module = AutoModelForDepthEstimation.from_pretrained(str(path), local_files_only=True)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise DepthModelError(f"depth.model: cannot load the checkpoint in {path}: {exc}") from None
    settings = {k: getattr(processor, k, None) for k in ("do_resize", "do_rescale", "do_normalize", "do_pad",
                                                         "do_center_crop", "rescale_factor", "image_mean",
                                                         "image_std", "resample", "keep_aspect_ratio",
                                                         "ensure_multiple_of")}
    unsupported = [k for k in ("do_resize", "do_rescale", "do_normalize") if not settings[k]]
    unsupported += [k for k in ("do_pad", "do_center_crop") if settings[k]]
    resample = int(settings["resample"]) if settings["resample"] is not None else 2
    if unsupported or resample not in _INTERPOLATION:
        raise DepthModelError(
            f"{path / 'preprocessor_config.json'}: unsupported image processor settings "
            f"{json.dumps({k: settings[k] for k in unsupported} | {'resample': resample})}; "
            f"the depth stage expects {HF_REPO}'s (resize, rescale, normalise, no pad or crop)"
        )
    scale = 1.0 / float(settings["rescale_factor"])
    module = module.to(device=device, dtype=getattr(torch, _DTYPES[precision])).eval()
    return DepthModel(
        module=module,
        device=device,
        precision=precision,
        resolution=config.resolution,
        mean=(torch.tensor(settings["image_mean"], device=device) * scale).tolist(),
        std=(torch.tensor(settings["image_std"], device=device) * scale).tolist(),
        interpolation=getattr(InterpolationMode, _INTERPOLATION[resample]),
        keep_aspect_ratio=bool(settings["keep_aspect_ratio"]),
        multiple=int(settings["ensure_multiple_of"] or 1),
    )


# --- the stage ---------------------------------------------------------------------------------


@dataclass
class DepthRange:
    """Pre-normalisation value range of the model's output over a set of frames."""

    frames: int = 0
    flat_frames: int = 0
    raw_min: float = float("inf")
    raw_max: float = float("-inf")
    mean_sum: float = 0.0

    def add(self, raw_min: float, raw_max: float, mean: float) -> None:
        self.frames += 1
        self.flat_frames += raw_max <= raw_min
        self.raw_min = min(self.raw_min, raw_min)
        self.raw_max = max(self.raw_max, raw_max)
        self.mean_sum += mean

    def to_dict(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "flat_frames": self.flat_frames,
            "raw_min": self.raw_min if self.frames else None,
            "raw_max": self.raw_max if self.frames else None,
            "mean": self.mean_sum / self.frames if self.frames else None,
        }


@dataclass
class DepthStage(FrameModelStage):
    """Adds ``per_frame["depth.png"]`` and ``meta["depth"]`` to every sample, in order: the
    ``depth`` configuration of the per-frame model stage (``stages/frame_model.py``: batching,
    cache, read-ahead and the ``stats`` counters live there). ``ranges`` holds the raw value
    range per ``meta["source"]``. The model is loaded on the first miss, so a fully warm rebuild
    never loads it.
    """

    name = "depth"
    suffix = DEPTH_SUFFIX
    error = DepthError

    ranges: dict[str, DepthRange] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.fingerprint = model_fingerprint(self.config.model)
        self.device, self.precision = resolve_device(self.config.device, self.config.precision)
        super().__post_init__()

    def cache_space(self) -> CacheSpace:
        return CacheSpace(
            model=self.fingerprint,
            resolution=self.config.resolution,
            variant=cache_variant(self.config.store, self.device, self.precision),
        )

    def load_model(self) -> DepthModel:
        return load_depth_model(self.config)

    def report(self) -> dict[str, Any]:
        """For the manifest: the counters, the cache key parts and the value range per source."""
        return {
            **self.stats,
            "model": self.fingerprint,
            "resolution": self.config.resolution,
            "variant": self.space.variant,
            "ranges": {source: r.to_dict() for source, r in sorted(self.ranges.items())},
        }

    def finish(self, sample: EpisodeSample, stats: list[tuple[float, float, float]]) -> None:
        episode = DepthRange()
        source = self.ranges.setdefault(str(sample.meta.get("source", "")), DepthRange())
        for r in stats:  # in frame order, so the sums (and the metadata) never depend on batching
            episode.add(*r)
            source.add(*r)
        sample.meta["depth"] = {
            "store": self.config.store,
            "resolution": self.config.resolution,
            "model": self.fingerprint,
            **episode.to_dict(),
        }
