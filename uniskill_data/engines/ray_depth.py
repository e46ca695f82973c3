"""The depth stage with its forward passes on a pool of Ray actors (``--engine ray``).

Everything but the model call is ``stages/depth.py``'s ``DepthStage``, run in the driver: the
gathering of frames across episodes into batches, the cache, the spooling of maps, the order in
which samples leave. Only ``_run`` differs: a full batch goes to an actor and the stage moves on,
with at most one batch per actor in flight (backpressure: a new batch waits for a free actor).
Because the model sees one frame per forward pass (``DepthModel.infer``), a map never depends on
its batch or actor, so the shards are the embedded engine's. The counters are too: a frame whose
equal is still in flight is answered after that batch lands, from the cache, as the embedded
stage (whose batches finish at once) would answer it.

Pool size: one actor per ``gpus_per_actor`` GPUs of the cluster, each with ``num_gpus`` (fp16
where ``depth.precision`` is auto); without GPUs, one CPU actor beside the episode tasks (the
embedded engine likewise runs its one model beside its workers). An actor that dies is restarted
by Ray and its batch retried.
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

from uniskill_data.depth_cache import CacheSpace, DepthCache
from uniskill_data.engines.ray import import_ray
from uniskill_data.stages.depth import DepthStage, model_fingerprint


class _DepthActor:
    """One model per actor, loaded on its first batch (a warm rebuild never loads it)."""

    def __init__(self, config_json: dict, device: str | None):
        from uniskill_data.config import DepthConfig

        self.config = DepthConfig.model_validate(config_json)
        if device is not None:
            self.config = self.config.model_copy(update={"device": device})
        self.model = None
        self.pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="depth-png")

    def variant(self) -> tuple[str, str, str]:
        """(device, precision, cache variant) as this actor resolves them: the cache must be
        keyed by where the maps are computed, not by the driver's hardware."""
        from uniskill_data.stages.depth import cache_variant, resolve_device

        device, precision = resolve_device(self.config.device, self.config.precision)
        return device, precision, cache_variant(self.config.store, device, precision)

    def infer(self, frames: list) -> list:
        if self.model is None:
            from uniskill_data.stages.depth import load_depth_model

            self.model = load_depth_model(self.config)
        return self.model.infer(frames, self.pool)


class _FlightAwareCache:
    """The stage's cache, asked first whether a frame is in a batch still in flight: then that
    batch is landed (stored in the cache) before the lookup, so the answer is the embedded one."""

    def __init__(self, cache: DepthCache, stage: RayDepthStage):
        self._cache, self._stage = cache, stage

    def get(self, space, key):
        if key in self._stage._flying:
            self._stage._land_until(key)
        return self._cache.get(space, key)

    def __getattr__(self, name):
        return getattr(self._cache, name)


@dataclass
class RayDepthStage(DepthStage):
    gpus_per_actor: float | None = None

    def __post_init__(self) -> None:
        ray = import_ray()
        self.fingerprint = model_fingerprint(self.config.model)
        from uniskill_data.errors import BuildError

        gpus = float(ray.cluster_resources().get("GPU", 0))
        on_cpu = self.config.device in ("cpu", "mps")  # asked for explicitly in the pipeline
        per = self.gpus_per_actor if self.gpus_per_actor is not None else (1.0 if gpus and not on_cpu else 0.0)
        if per > 0 and on_cpu:
            raise BuildError(f"--ray-gpus-per-depth-actor {per:g} asks for GPUs, but depth.device is "
                             f"{self.config.device}; set depth.device to auto or cuda, or drop the flag")
        if per > 0:
            n = int(gpus // per)
            if n == 0:
                raise BuildError(f"--ray-gpus-per-depth-actor {per:g}: the Ray cluster has {gpus:g} GPUs")
            opts = {"num_gpus": per, "num_cpus": 1}
            # Ray shows an actor only its own GPUs (CUDA_VISIBLE_DEVICES): "cuda" is that one,
            # whatever index the pipeline named.
            device = "cuda"
        else:
            n, opts, device = 1, {"num_cpus": 0}, None
        actor = ray.remote(_DepthActor).options(max_restarts=3, max_task_retries=3, **opts)
        self._actors = [actor.remote(self.config.model_dump(mode="json"), device) for _ in range(n)]
        self.device, self.precision, variant = ray.get(self._actors[0].variant.remote())
        self.space = CacheSpace(model=self.fingerprint, resolution=self.config.resolution, variant=variant)
        self.cache = _FlightAwareCache(DepthCache(self.cache_dir), self)
        self._pool = None
        self._flight: deque = deque()  # (ref, keys, slots per key), oldest first
        self._flying: dict[bytes, int] = {}  # frame key -> batches in flight holding it
        self._draining = False

    def process(self, samples):
        def marked():
            yield from samples
            self._draining = True  # every batch is submitted after this: the rest must land

        self._draining = False
        yield from super().process(marked())

    def _run(self, queue, waiting) -> None:
        if not queue:
            return
        while len(self._flight) >= len(self._actors):
            self._land_oldest()
        keys = [key for key, _ in queue]
        slots = [waiting.pop(key) for key in keys]
        actor = self._actors[self.model_batches % len(self._actors)]
        self.model_batches += 1
        self._flight.append((actor.infer.remote([rgb for _, rgb in queue]), keys, slots))
        for key in keys:
            self._flying[key] = self._flying.get(key, 0) + 1
        queue.clear()

    model_batches: int = 0

    def _land_oldest(self) -> None:
        ref, keys, slots = self._flight.popleft()
        results = import_ray().get(ref)
        self.cache.put_many(self.space, list(zip(keys, results)))
        self.stats["computed"] += len(keys)
        for key, d, targets in zip(keys, results, slots):
            self._flying[key] -= 1
            if not self._flying[key]:
                del self._flying[key]
            for slot, i in targets:
                slot.fill(i, d)
                slot.missing -= 1

    def _land_until(self, key: bytes) -> None:
        while key in self._flying:
            self._land_oldest()

    def _ready(self, pending):
        while True:
            yield from super()._ready(pending)
            # Land a batch when the head waits on one and either nothing more will come, or
            # the look-ahead is full (the embedded stage's bound on samples held back).
            if pending and self._flight and (self._draining or len(pending) > self.max_pending):
                self._land_oldest()
                continue
            return

    def close(self) -> None:
        super().close()
        ray = import_ray()
        for actor in self._actors:
            ray.kill(actor)
        self._actors = []
