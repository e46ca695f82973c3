"""Thread limits for build worker processes, in place before numpy or cv2 is imported there.

Every native library sizes its thread pool from the machine's cores when it is first loaded
(OpenMP, MKL, OpenBLAS read their environment variables once, at import), and FFmpeg's decoders
start one thread per core per open stream. N workers on N cores would then run N x N threads.
A spawned worker imports numpy and cv2 while it unpickles its task, before any initializer runs,
so setting the variables from inside the worker is too late: ``spawn_context`` gives the
process pool a spawn context whose processes are *started* with the variables set (they are in
the child's environment from its first instruction), and whose ``run`` then caps the libraries
that are configured by call (cv2, torch). This module imports nothing heavy at its top.
"""

from __future__ import annotations

import os
import sys
import threading
from multiprocessing.context import SpawnContext, SpawnProcess

# Read once at import by the BLAS/OpenMP runtimes numpy, cv2 and torch load.
THREAD_ENV = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS")
WORKER_THREADS = "UNISKILL_WORKER_THREADS"  # threads per worker, read by limit_threads()
DECODE_THREADS = "UNISKILL_DECODE_THREADS"  # FFmpeg decoder threads per stream (uniskill_data.video)

_env_lock = threading.Lock()


def threads_per_worker(workers: int, cores: int | None = None) -> int:
    return max(1, (cores or os.cpu_count() or 1) // max(1, workers))


def worker_env(threads: int) -> dict[str, str]:
    """The environment variables a worker starts with. A value the user set is kept."""
    env = {name: os.environ.get(name, str(threads)) for name in THREAD_ENV}
    env[WORKER_THREADS] = str(threads)
    env[DECODE_THREADS] = os.environ.get(DECODE_THREADS, str(threads))
    return env


def limit_threads() -> None:
    """In a worker: cap the libraries that take their thread count by call."""
    threads = int(os.environ.get(WORKER_THREADS, "1"))
    try:
        import cv2

        cv2.setNumThreads(threads)
    except ImportError:
        pass
    if "torch" in sys.modules:  # never import torch just to configure it
        sys.modules["torch"].set_num_threads(threads)


class LimitedSpawnProcess(SpawnProcess):
    """A spawn process started with ``worker_env`` in its environment; caps cv2/torch first."""

    _start_env: dict[str, str] = {}

    def start(self) -> None:
        # The child inherits os.environ at exec, so set it for the moment of the start only: the
        # parent's own (already loaded) libraries and later subprocesses are unaffected.
        with _env_lock:
            saved = {k: os.environ.get(k) for k in self._start_env}
            os.environ.update(self._start_env)
            try:
                super().start()
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v

    def run(self) -> None:
        limit_threads()
        _exit_with_parent()
        super().run()  # returns once the pool has told this worker to stop: its results are sent
        # Skip the interpreter's teardown (numpy, cv2, FFmpeg's decoders and thread pools): it
        # is most of the 0.4-0.7 s a build waited for its worker to exit (bench/build_throughput.py
        # start-up row). The pool's result queue writes synchronously, so nothing is pending;
        # flush what Python would flush. A run that raised exits the ordinary way.
        if "logging" in sys.modules:
            sys.modules["logging"].shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (AttributeError, OSError, ValueError):
                pass
        os._exit(0)


def _exit_with_parent(poll_s: float = 1.0) -> None:
    """A worker whose build was SIGKILLed is never told to stop: it holds both ends of the pool's
    call queue, so it never reads end-of-file, and would wait forever. Leave when the parent is
    gone (this process is re-parented, and its parent id changes)."""
    parent = os.getppid()

    def watch() -> None:
        while True:
            threading.Event().wait(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="uniskill-parent-watch", daemon=True).start()


def spawn_context(workers: int) -> SpawnContext:
    """A ``spawn`` multiprocessing context for a pool of ``workers`` processes sharing the cores."""
    env = worker_env(threads_per_worker(workers))

    def process(*args, **kwargs) -> LimitedSpawnProcess:
        proc = LimitedSpawnProcess(*args, **kwargs)
        proc._start_env = env
        return proc

    ctx = SpawnContext()
    ctx.Process = process  # what ProcessPoolExecutor instantiates
    return ctx
