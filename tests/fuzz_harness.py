"""A parse in a child process, so that a segfault, an abort or a hang in a decoder fails one
fuzz example instead of killing or hanging pytest.

``Child`` keeps one warm interpreter (imports paid once) and sends it one JSON request per line;
the child answers one JSON line: ``{"outcome": "ok" | "skipped" | "error", ...}``. ``skipped``
means the reader refused the input with a ``SourceError`` (or listed it as ``Skipped``) and
carries the reason and the path it named; ``error`` is any other exception, with its traceback:
for a fuzz test both ``error`` and a dead or silent child are bugs.
"""

from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class ChildDied(AssertionError):
    pass


class ChildHung(AssertionError):
    pass


class Child:
    def __init__(self, timeout_s: float = 30.0):
        self.timeout_s = timeout_s
        self.proc: subprocess.Popen | None = None

    def _start(self) -> None:
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen([sys.executable, "-m", "tests.fuzz_harness"], cwd=ROOT, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def call(self, fn: str, *args) -> dict:
        """Run ``fn(*args)`` (a function of this module) in the child; raise ChildDied/ChildHung."""
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        self.proc.stdin.write(json.dumps({"fn": fn, "args": args}) + "\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], self.timeout_s)
        if not ready:
            self.close()
            raise ChildHung(f"{fn}{args}: no answer within {self.timeout_s} s (hang)")
        line = self.proc.stdout.readline()
        if not line:
            rc = self.proc.wait()
            self.proc = None
            raise ChildDied(f"{fn}{args}: the child process died (exit status {rc})")
        return json.loads(line)

    def close(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


# ---- what the child runs -------------------------------------------------------------------

def _outcome(run) -> dict:
    from uniskill_data.errors import SourceError

    try:
        return {"outcome": "ok", **(run() or {})}
    except SourceError as exc:
        return {"outcome": "skipped", "reason": exc.reason, "path": exc.path, "episode": exc.episode}
    except Exception as exc:  # noqa: BLE001 - reported to the test, which fails on it
        return {"outcome": "error", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}


def consume_pickle(path: str) -> dict:
    """Load with the safe unpickler, then do what the Bridge source does with arrays: cast."""
    import numpy as np

    from uniskill_data.safe_pickle import load_data_pickle

    def run():
        value = load_data_pickle(path, episode="fuzz")
        stack, n = [value], 0
        while stack and n < 10_000:
            x = stack.pop()
            n += 1
            if isinstance(x, dict):
                stack.extend(x.values())
            elif isinstance(x, list | tuple):
                stack.extend(x)
            elif isinstance(x, np.ndarray | np.generic):
                try:
                    np.asarray(x, dtype=np.float64)
                except (TypeError, ValueError):
                    pass
        return {}

    return _outcome(run)


def parse_source(options: dict, max_frames: int = 10_000) -> dict:
    """List, open and decode every episode of a source; per episode, the outcome."""
    from uniskill_data.errors import SourceError
    from uniskill_data.sources import Skipped, source_class

    def run():
        cls = source_class(options["kind"])
        source = cls(cls.Options.model_validate(options))
        episodes = []
        for ref in source.list_episodes():
            if isinstance(ref, Skipped):
                episodes.append({"outcome": "skipped", "reason": ref.reason, "path": ref.path, "episode": ref.episode})
                continue
            try:
                ep = source.open_episode(ref)
                n = 0
                for frame in ep.iter_frames():
                    assert frame.dtype.name == "uint8" and frame.ndim in (2, 3), (frame.dtype, frame.shape)
                    n += 1
                    if n > max_frames:
                        break
                episodes.append({"outcome": "ok", "frames": n})
            except SourceError as exc:
                episodes.append({"outcome": "skipped", "reason": exc.reason, "path": exc.path, "episode": exc.episode})
        return {"episodes": episodes}

    return _outcome(run)


def encode_source(pipeline: dict) -> dict:
    """What a build does with each episode of a one-source pipeline: list, open, check limits,
    draw pairs, decode, resize and encode (EncodeEpisode). Per episode: ok (with its frame count
    and size) or skipped (with the reason); the sample's metadata must be strict JSON (the
    manifest refuses NaN and inf)."""
    import json as _json

    from uniskill_data.build_task import episode_key
    from uniskill_data.config import PipelineConfig
    from uniskill_data.errors import SourceError
    from uniskill_data.sources import Skipped, source_class
    from uniskill_data.stages.encode import EncodeEpisode

    def run():
        cfg = PipelineConfig.model_validate(pipeline)
        opts = cfg.sources[0]
        source = source_class(opts.kind)(opts)
        encode = EncodeEpisode(cfg.frames, cfg.pairs_for(opts), kind=opts.kind)
        episodes = []
        for unit, ref in enumerate(source.list_episodes()):
            if isinstance(ref, Skipped):
                episodes.append({"outcome": "skipped", "reason": ref.reason, "path": ref.path, "episode": ref.episode})
                continue
            try:
                ep = source.open_episode(ref)
                width, height = ep.extra.get("width"), ep.extra.get("height")
                sample = encode(ep, episode_key(unit))
                _json.dumps(sample.meta, allow_nan=False)
                episodes.append({"outcome": "ok", "episode": ep.id, "frames": len(sample.frames),
                                 "timestamp_source": ep.extra.get("timestamp_source"), "size": [width, height]})
            except SourceError as exc:
                episodes.append({"outcome": "skipped", "reason": exc.reason, "path": exc.path, "episode": exc.episode})
        return {"episodes": episodes}

    return _outcome(run)


def write_bytes(path: str, hex_data: str) -> dict:
    Path(path).write_bytes(bytes.fromhex(hex_data))
    return {"outcome": "ok"}


def _serve() -> None:
    for line in sys.stdin:
        req = json.loads(line)
        result = globals()[req["fn"]](*req["args"])
        sys.stdout.write(json.dumps(result) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    _serve()
