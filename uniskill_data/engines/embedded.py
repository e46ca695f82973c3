"""The embedded engine: a bounded, ordered process pool on one machine.

Every episode runs in a child process, whatever the worker count, so a crash in a decoder is a
skipped input. At most ``2 x workers`` episodes are in flight; each comes back as metadata plus a
spool file of its encoded frames (shards/spool.py), so the main process holds no episode's
frames in memory. Results come back in input order, which is what makes the
output byte-identical for any ``--workers``.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from uniskill_data.build_task import EpisodeTask, UnitResult
from uniskill_data.engines.worker_init import spawn_context
from uniskill_data.sources.base import EpisodeRef

_TASK: EpisodeTask | None = None


def _init_worker(pipeline: dict, spool_dir: str | None = None) -> None:
    global _TASK
    _TASK = EpisodeTask.from_pipeline(pipeline, spool_dir)


def _run(item: tuple[int, EpisodeRef]) -> UnitResult:
    return _TASK(*item)


class EmbeddedEngine:
    def __init__(self, workers: int | None = None, spool_dir: str | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.spool_dir = spool_dir  # None: samples come back with their frames in memory

    def map(self, pipeline: dict, units: Iterable[tuple[int, EpisodeRef]]) -> Iterator[UnitResult]:
        # Episodes always run in child processes, even with one worker: a decoder that
        # segfaults (or the OOM killer) must cost that input only, never the build.
        it = iter(units)
        while True:
            try:
                yield from self._pool_map(pipeline, it)
                return
            except _PoolBroke as broke:
                # A worker died (a decoder segfault, the OOM killer) on one of these units. Run
                # each alone in a fresh one-worker pool: the culprit becomes a skip, not a crash.
                for item in broke.in_flight:
                    yield self._isolated(pipeline, item)

    def _pool_map(self, pipeline: dict, it) -> Iterator[UnitResult]:
        ctx = spawn_context(self.workers)  # no fork (PyAV/torch threads); thread limits before imports
        with ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker, initargs=(pipeline, self.spool_dir)) as pool:
            window: deque = deque()
            for item in it:
                window.append((item, pool.submit(_run, item)))
                if len(window) >= 2 * self.workers:
                    break
            while window:
                item, fut = window[0]
                try:
                    result = fut.result()
                except BrokenProcessPool:
                    raise _PoolBroke([i for i, _ in window]) from None
                window.popleft()
                nxt = next(it, None)
                if nxt is not None:
                    window.append((nxt, pool.submit(_run, nxt)))
                yield result

    def _isolated(self, pipeline: dict, item: tuple[int, EpisodeRef]) -> UnitResult:
        unit, ref = item
        ctx = spawn_context(1)
        with ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker, initargs=(pipeline, self.spool_dir)) as pool:
            try:
                return pool.submit(_run, item).result()
            except BrokenProcessPool:
                label = pipeline["sources"][ref.source_index].get("name") or pipeline["sources"][ref.source_index]["kind"]
                return UnitResult(unit, ref.source_index, skip={
                    "source": label, "path": ref.path, "episode": ref.key,
                    "reason": "the worker process died while reading this input (a decoder crash, or out of memory)",
                })


class _PoolBroke(Exception):
    def __init__(self, in_flight: list):
        self.in_flight = in_flight
