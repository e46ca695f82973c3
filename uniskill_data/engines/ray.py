"""The Ray engine: the embedded engine's contract (units in, ``UnitResult``s out, in unit order,
at most a bounded number in flight) on a Ray runtime, local or a cluster.

It only executes. Planning (the unit list, shard boundaries) and committing (the journal, stats,
the manifest) stay in ``build.py``, shared with the embedded engine, so a Ray build writes the
same bytes as an embedded one: see "Engines" in the README for the determinism rule.

- Every unit is one Ray task (``_run_unit``) started with the worker thread limits in its
  environment (``worker_init.worker_env``), so N tasks on N cores never run N x N threads.
- Work is *pulled*: at most ``2 x CPUs`` tasks exist at any time, a new one is submitted only
  when the oldest result has been taken (no generator is handed to Ray, which would let it
  run ahead without bound: Ray Data issue #40287).
- A task whose worker process dies (a decoder segfault, the OOM killer, a ``kill -9``) is
  retried once by Ray (``max_retries=1``); if the retry dies too the unit is skipped with the
  embedded engine's reason, so a bad input reads the same on either engine.
- The frames come back as spool files (shards/spool.py) in the build's ``.build/spool``, which
  must therefore be on a file system every node sees (the output directory on a cluster).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections import deque
from collections.abc import Iterable, Iterator

from uniskill_data.build_task import EpisodeTask, UnitResult
from uniskill_data.engines.worker_init import limit_threads, threads_per_worker, worker_env
from uniskill_data.errors import BuildError, MissingDependencyError
from uniskill_data.sources.base import EpisodeRef

log = logging.getLogger(__name__)

# The embedded engine's words for the same event (engines/embedded.py), so skips match.
DIED = "the worker process died while reading this input (a decoder crash, or out of memory)"
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20  # a local runtime's object store: results are metadata, frames are spooled
# A local runtime never reports usage, and gives a worker process 10 minutes (not 60 s) to
# register: on a shared machine (load 50 on 2 cores was seen) a cold Python start takes longer,
# and Ray then fails the task as if the environment were broken. A value the user set is kept.
LOCAL_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_worker_register_timeout_seconds": "600"}

# One EpisodeTask per Ray worker process and pipeline (opening sources, building encoders), kept
# across the tasks that process runs.
_TASKS: dict[str, EpisodeTask] = {}


def _task_for(pipeline: dict, spool_dir: str | None) -> EpisodeTask:
    key = hashlib.sha256(json.dumps([pipeline, spool_dir], sort_keys=True, default=str).encode()).hexdigest()
    task = _TASKS.get(key)
    if task is None:
        limit_threads()  # cv2/torch take their thread count by call; the env vars did the rest
        _TASKS.clear()
        task = _TASKS[key] = EpisodeTask.from_pipeline(pipeline, spool_dir)
    return task


def _run_unit(pipeline: dict, spool_dir: str | None, unit: int, ref: EpisodeRef) -> UnitResult:
    return _task_for(pipeline, spool_dir)(unit, ref)


def import_ray():
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - ray is in the lock
        raise MissingDependencyError(f"--engine ray needs the ray package ({exc}); run `make setup`") from None
    return ray


def start_local(cpus: int, object_store_bytes: int = LOCAL_OBJECT_STORE_BYTES, attempts: int = 5):
    """``ray.init`` of a local runtime, no dashboard. Its raylet gives the metrics agent a fixed
    15 s to start (not configurable in Ray 2.60) and dies if it is late, which happens on a
    loaded machine: such a start is cleaned up and tried again."""
    ray = import_ray()
    for k, v in LOCAL_ENV.items():
        os.environ.setdefault(k, v)
    import psutil  # in the lock (via rerun-sdk and ray)

    me = psutil.Process()
    for attempt in range(attempts):
        before = {p.pid for p in me.children(recursive=True)}
        try:
            return ray.init(num_cpus=cpus, object_store_memory=object_store_bytes, include_dashboard=False,
                            log_to_driver=False)
        except Exception as exc:  # Ray raises a bare Exception for a node that timed out starting
            ray.shutdown()  # does not stop the processes of a start that failed: that is done here
            for p in me.children(recursive=True):
                if p.pid not in before:
                    try:
                        p.kill()
                    except psutil.NoSuchProcess:
                        pass
            if attempt == attempts - 1 or "timed out during startup" not in str(exc):
                raise RuntimeError(str(exc)) from None
            log.warning("the local Ray runtime did not start in time (a loaded machine?); trying again")


class RayRuntime:
    """Connect to Ray for one build: join ``address`` (``auto`` or ``HOST:PORT``), reuse a runtime
    this process already started, or start a local one that stops with the build."""

    def __init__(self, address: str | None = None, cpus: int | None = None):
        self.address, self.cpus = address, cpus
        self._owned = False

    def __enter__(self):
        ray = import_ray()
        if ray.is_initialized():
            return self
        try:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                start_local(self.cpus or os.cpu_count() or 1)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at --ray-address {self.address}" if self.address else "a local Ray runtime"
            raise BuildError(f"cannot start or join {where}: {exc}") from None
        self._owned = True
        return self

    def __exit__(self, *exc) -> None:
        if self._owned:
            import_ray().shutdown()  # a local runtime stops; a joined cluster is only left
            self._owned = False


class RayEngine:
    """``map`` has the embedded engine's signature; ``workers`` caps the tasks in flight (default:
    the cluster's CPUs), each task gets ``cores / workers`` threads of its node."""

    def __init__(self, workers: int | None = None, spool_dir: str | None = None):
        self.workers = workers
        self.spool_dir = spool_dir

    def map(self, pipeline: dict, units: Iterable[tuple[int, EpisodeRef]]) -> Iterator[UnitResult]:
        ray = import_ray()
        from ray.exceptions import OutOfMemoryError, WorkerCrashedError

        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        workers = self.workers or cpus
        # Threads per task: the node's cores shared by the tasks that run on it at once.
        env = worker_env(threads_per_worker(min(workers, cpus), cpus))
        remote = ray.remote(_run_unit).options(num_cpus=1, max_retries=1, retry_exceptions=False,
                                               runtime_env={"env_vars": env})
        pipe_ref = ray.put(pipeline)  # once, not once per task
        window: deque = deque()
        it = iter(units)

        def submit() -> bool:
            item = next(it, None)
            if item is None:
                return False
            window.append((item, remote.remote(pipe_ref, self.spool_dir, *item)))
            return True

        try:
            while len(window) < 2 * workers and submit():
                pass
            while window:
                (unit, ref), fut = window[0]
                try:
                    result = ray.get(fut)
                except (WorkerCrashedError, OutOfMemoryError):
                    log.debug("unit %d: worker died twice", unit, exc_info=True)
                    result = _died(pipeline, unit, ref)
                window.popleft()
                submit()
                yield result
        finally:
            # A failed or abandoned build leaves nothing running: cancel what is in flight and
            # wait for it to end, so no task writes a spool file after the build cleans up.
            futs = [fut for _, fut in window]
            for fut in futs:
                ray.cancel(fut, force=True)
            if futs:
                ray.wait(futs, num_returns=len(futs), timeout=60)


def _died(pipeline: dict, unit: int, ref: EpisodeRef) -> UnitResult:
    src = pipeline["sources"][ref.source_index]
    return UnitResult(unit, ref.source_index, skip={
        "source": src.get("name") or src["kind"], "path": ref.path, "episode": ref.key, "reason": DIED})
