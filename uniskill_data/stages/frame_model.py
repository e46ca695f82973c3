"""One stage for every frozen per-frame model: its output on a stored frame never changes, so it
is computed once per unique frame, cached, and stored beside the frame in the shard.

``FrameModelStage`` holds everything the models share: frames gathered across episodes into
steps of ``batch_size``, one place of inference (the build's main process, fed by the decode
workers), the content-addressed cache (``depth_cache.DepthCache``, keyed on the frame's pixels
and the stage's ``CacheSpace``), outputs spooled to disk until their sample is written, bounded
read-ahead, and the counters ``{frames, computed, cache_hits}`` that the manifest reports under
``report.<name>``. A model is one small subclass (``stages/depth.py``, ``stages/latents.py``):

- ``name`` (report key, counter prefix) and ``suffix`` (the per-frame member: ``{key}.{i:06d}.{suffix}``);
- ``cache_space()``: everything besides the frame that the output depends on;
- ``load_model()``: an object whose ``infer(frames, pool)`` returns one ``CachedOutput`` per frame;
- ``finish(sample, stats)``: the sample's metadata, from the per-frame ``(lo, hi, mean)`` stats.

A provider that runs no model (depth read from the source) is not a subclass: it fills
``per_frame[suffix]`` itself and needs none of this.
"""

from __future__ import annotations

import hashlib
import os
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import islice
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from uniskill_data.depth_cache import CachedDepth as CachedOutput
from uniskill_data.depth_cache import CacheSpace, DepthCache, frame_key
from uniskill_data.errors import UniskillError
from uniskill_data.shards.sample import EpisodeSample
from uniskill_data.shards.spool import SpoolWriter
from uniskill_data.stages.transforms import decode_frame

__all__ = ["CachedOutput", "FrameModelStage", "cpu_threads", "device_class", "file_fingerprint",
           "library_versions", "resolve_device"]


# --- helpers every model uses ------------------------------------------------------------------


def cpu_threads() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def file_fingerprint(files: Iterable[Path]) -> str:
    """sha256 over files (names and bytes, in the order given), 32 hex digits."""
    h = hashlib.sha256()
    for p in files:
        h.update(p.name.encode() + b"\0")
        with p.open("rb") as f:
            while chunk := f.read(1 << 22):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()[:32]


def resolve_device(device: str, precision: str, key: str, error: type[UniskillError]) -> tuple[str, str]:
    """(torch device, precision) for a stage's config: auto -> cuda + fp16 when available, else
    cpu + fp32. ``key`` names the pipeline key in messages (``depth``, ``latents``)."""
    import torch

    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise error(f"{key}.device: {device} asked for, but torch sees no CUDA device; use auto or cpu")
    if device == "mps" and not torch.backends.mps.is_available():
        raise error(f"{key}.device: mps asked for, but it is not available; use auto or cpu")
    if precision == "auto":
        precision = "fp16" if device.startswith("cuda") else "fp32"
    if precision == "fp16" and device == "cpu":
        raise error(f"{key}.precision: fp16 is not supported on cpu; use fp32 or bf16")
    return device, precision


def device_class(device: str) -> str:
    """cpu, mps, or cuda with its compute capability (``cuda-sm90``): kernels, and so the last
    bits of a result, differ between these, not between two GPUs of one architecture."""
    if device.startswith("cuda"):
        import torch

        major, minor = torch.cuda.get_device_capability(torch.device(device))
        return f"cuda-sm{major}{minor}"
    return device


def library_versions(*names: str) -> str:
    """``torch-2.11.0/transformers-4.57.0``: part of a cache variant, so two versions' outputs never mix."""
    from importlib.metadata import PackageNotFoundError, version

    def v(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "none"

    return "/".join(f"{n}-{v(n)}" for n in names)


class _Undecodable(Exception):
    def __init__(self, index: int, why: UniskillError):
        super().__init__(f"frame {index}: {why}")


def _decode_and_key(item: tuple[int, bytes]) -> tuple[np.ndarray, bytes]:
    i, data = item
    try:
        rgb = decode_frame(data)
    except UniskillError as exc:
        raise _Undecodable(i, exc) from None
    return rgb, frame_key(rgb)


# --- the stage ---------------------------------------------------------------------------------


@dataclass
class _Pending:
    """A sample waiting for some of its frames' outputs. They go to ``sink`` (a spool file, or a
    list) as soon as they are known; only their (lo, hi, mean) stats stay in memory."""

    sample: EpisodeSample
    sink: SpoolWriter | list
    stats: list[tuple[float, float, float] | None]
    missing: int = 0

    def fill(self, i: int, d: CachedOutput) -> None:
        if isinstance(self.sink, list):
            self.sink[i] = d.blob
        else:
            self.sink.put(i, d.blob)
        self.stats[i] = (d.raw_min, d.raw_max, d.mean)


@dataclass
class FrameModelStage:
    """Adds ``per_frame[suffix]`` (and the subclass's metadata) to every sample, in order.

    ``process`` is a generator: it holds back a few samples while their frames wait for a batch
    to fill (at most ``max_pending`` samples and ``batch_size`` decoded frames), so memory stays
    bounded however long the build. ``stats`` counts ``frames`` (seen), ``computed`` (frames run
    through the model) and ``cache_hits`` (served without it, from the cache or from an equal
    frame earlier in this build): ``frames == computed + cache_hits``. The model is loaded on
    the first miss, so a fully warm rebuild never runs it.
    """

    name: ClassVar[str]
    suffix: ClassVar[str]
    error: ClassVar[type[UniskillError]] = UniskillError  # raised for a frame that does not decode

    config: Any
    cache_dir: str | Path | None = None
    max_pending: int = 64
    # Where outputs wait for their sample to be written (None: in memory, for small uses).
    spool_dir: str | Path | None = None
    model: Any = None
    stats: dict[str, int] = field(default_factory=lambda: {"frames": 0, "computed": 0, "cache_hits": 0})

    def __post_init__(self) -> None:
        self.space: CacheSpace = self.cache_space()
        self.cache = DepthCache(self.cache_dir)
        self._pool: ThreadPoolExecutor | None = None

    # --- what a model supplies ------------------------------------------------------------------

    def cache_space(self) -> CacheSpace:
        raise NotImplementedError

    def load_model(self) -> Any:
        raise NotImplementedError

    def finish(self, sample: EpisodeSample, stats: list[tuple[float, float, float]]) -> None:
        """Set the sample's metadata once every frame's output is known (stats in frame order)."""

    def report(self) -> dict[str, Any]:
        return dict(self.stats)

    # --- the shared machinery -------------------------------------------------------------------

    def load(self) -> Any:
        """Load the model now (it is otherwise loaded on the first cache miss)."""
        if self.model is None:
            self.model = self.load_model()
        return self.model

    def process(self, samples: Iterable[EpisodeSample]) -> Iterator[EpisodeSample]:
        pending: deque[_Pending] = deque()
        queue: list[tuple[bytes, np.ndarray]] = []  # unique missing frames waiting for the model
        waiting: dict[bytes, list[tuple[_Pending, int]]] = {}  # frame key -> slots it fills
        names = tuple(f"{self.name}_{k}" for k in ("frames", "computed", "cache_hits"))
        for sample in samples:
            n = sample.num_frames
            sink = SpoolWriter(Path(self.spool_dir) / f"{sample.key}.{self.name}", n) if self.spool_dir else [None] * n
            slot = _Pending(sample, sink, [None] * n)
            pending.append(slot)
            counts = sample.counters
            for k in names:
                counts.setdefault(k, 0)
            c_frames, c_computed, c_hits = names
            for i, (rgb, key) in enumerate(self._decoded(sample)):
                self.stats["frames"] += 1
                counts[c_frames] += 1
                if key in waiting:  # an equal frame is already queued: infer it once
                    waiting[key].append((slot, i))
                    slot.missing += 1
                    self.stats["cache_hits"] += 1
                    counts[c_hits] += 1
                    continue
                hit = self.cache.get(self.space, key)
                if hit is not None:
                    slot.fill(i, hit)
                    self.stats["cache_hits"] += 1
                    counts[c_hits] += 1
                    continue
                counts[c_computed] += 1  # this episode's frame goes through the model
                if queue and queue[0][1].shape != rgb.shape:  # a batch needs one input shape
                    self._run(queue, waiting)
                waiting[key] = [(slot, i)]
                slot.missing += 1
                queue.append((key, rgb))
                if len(queue) >= self.config.batch_size:
                    self._run(queue, waiting)
            if len(pending) > self.max_pending:
                self._run(queue, waiting)
            yield from self._ready(pending)
        self._run(queue, waiting)
        yield from self._ready(pending)
        self.cache.flush()

    def close(self) -> None:
        self.cache.close()
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def _decoded(self, sample: EpisodeSample) -> Iterator[tuple[np.ndarray, bytes]]:
        """(RGB, content key) per stored frame, decoded and hashed on the thread pool a chunk
        at a time, so a long episode is never held decoded in full."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=cpu_threads(), thread_name_prefix=f"{self.name}-io")
        frames = iter(enumerate(sample.frames))
        while chunk := list(islice(frames, 64)):
            try:
                yield from self._pool.map(_decode_and_key, chunk)
            except _Undecodable as exc:
                raise self.error(f"sample {sample.key}: {exc}") from None

    def _run(self, queue: list[tuple[bytes, np.ndarray]], waiting: dict[bytes, list[tuple[_Pending, int]]]) -> None:
        if not queue:
            return
        results = self.load().infer([rgb for _, rgb in queue], self._pool)
        self.cache.put_many(self.space, [(key, d) for (key, _), d in zip(queue, results)])
        self.stats["computed"] += len(queue)
        for (key, _), d in zip(queue, results):
            for slot, i in waiting.pop(key):
                slot.fill(i, d)
                slot.missing -= 1
        queue.clear()

    def _ready(self, pending: deque[_Pending]) -> Iterator[EpisodeSample]:
        while pending and pending[0].missing == 0:
            slot = pending.popleft()
            sample = slot.sample
            sample.per_frame[self.suffix] = slot.sink if isinstance(slot.sink, list) else slot.sink.finish()
            self.finish(sample, slot.stats)
            yield sample
