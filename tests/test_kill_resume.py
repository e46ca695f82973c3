"""kill -9 at 10 random moments of a 2-worker build with depth, resuming each time: the final
shards are byte-identical to an uninterrupted build's, and no episode is lost or duplicated.

Each run is a real ``run_build`` in its own process, killed with SIGKILL (and its workers after
it, as a container kill would). The depth cache is shared by the killed runs, so resumed runs mix
cache hits with fresh passes, and kills land in the middle of depth inference as often as not.
"""

from __future__ import annotations

import multiprocessing as mp
import json
import os
import random
import signal
import time
from pathlib import Path

import pytest

from tests.conftest import pipeline_dict
from tests.fixtures.videos import write_video
from tests.test_depth_stage import save_tiny_checkpoint
from uniskill_data.shards.manifest import load_manifest
from uniskill_data.shards.reader import iter_shard

KILLS = 10
SEED = 20251221

# Every run is a fresh process forked from a server that has already imported torch and
# transformers (multiprocessing's forkserver, which never runs a model itself), so the eleven
# runs do not each pay a cold import; the build then starts its own spawned workers as always.
PRELOAD = ["torch", "torchvision.transforms.v2", "transformers",
           "transformers.models.depth_anything.modeling_depth_anything",
           "transformers.models.dpt.image_processing_dpt", "uniskill_data.build", "uniskill_data.stages.depth"]


def _run(data: dict, out: str, cache: str) -> None:
    os.setsid()  # its own process group, so the kill can take the workers with it
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    run_build(load_pipeline(data=data), out, workers=2, progress=False, depth_cache=cache)


@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mpatch:
        # The runs' spawned workers start fresh interpreters: where the installed environment has
        # no compiled bytecode, let them share it in a private cache (never the environment).
        mpatch.setenv("PYTHONPYCACHEPREFIX", str(tmp_path_factory.mktemp("pycache")))
        mpatch.delenv("PYTHONDONTWRITEBYTECODE", raising=False)
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        warm = ctx.Process(target=os.getpid)  # start the server (and its imports) before any timing
        warm.start()
        warm.join()
        yield ctx


def start(ctx, data: dict, out: Path, cache: Path):
    proc = ctx.Process(target=_run, args=(data, str(out), str(cache)))
    proc.start()
    return proc


def progress(out: Path) -> int:
    j = out / ".build" / "journal.jsonl"
    return len(j.read_text().splitlines()) if j.exists() else 0


def run_to_end(ctx, data, out, cache) -> tuple[float, float]:
    """An uninterrupted build; returns its duration and how long it spent writing shards (from
    its first journal line to its last)."""
    t0 = time.monotonic()
    proc = start(ctx, data, out, cache)
    first = last = None
    lines = 0
    while proc.exitcode is None:
        if progress(out) > lines:
            lines = progress(out)
            last = time.monotonic()
            first = first or last
        proc.join(0.01)
    assert proc.exitcode == 0
    return time.monotonic() - t0, (last - first) if first else 0.0


def kill_at(ctx, data, out, cache, delay: float, after_progress: bool) -> bool:
    """Start a (resuming) build and kill -9 it ``delay`` s after its start, or (``after_progress``)
    ``delay`` s after it journals its first new shard; True if it was still running."""
    before = progress(out)
    proc = start(ctx, data, out, cache)
    if after_progress:
        while proc.exitcode is None and progress(out) == before:
            proc.join(0.01)
    proc.join(delay)
    killed = proc.exitcode is None
    if killed:
        os.kill(proc.pid, signal.SIGKILL)  # the build itself first, then its workers
    proc.join()
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    return killed


def shard_bytes(out: Path) -> dict[str, bytes]:
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted((out / "shards").glob("*"))}


@pytest.mark.timeout(480)
def test_ten_kills_then_resume_give_the_uninterrupted_bytes(tmp_path, ctx):
    n = 12
    for i in range(n):
        write_video(tmp_path / "in" / f"clip{i:02d}.mp4", 36 + 2 * i, fps=20, size=(32, 48))
    (tmp_path / "in" / "bad.mp4").write_bytes(b"not a video")  # a skip must survive resumes too
    model = save_tiny_checkpoint(tmp_path / "model")
    data = pipeline_dict(
        tmp_path / "in", frames={"size": 32}, pairs={"per_episode": 2}, shards={"max_bytes": 1024},
        depth={"model": str(model), "resolution": 28, "batch_size": 4, "device": "cpu", "threads": 1},
    )
    ref, out = tmp_path / "ref", tmp_path / "killed"
    duration, writing = run_to_end(ctx, data, ref, tmp_path / "cache-ref")

    # Half the moments anywhere in a run (start-up, listing, model load included), half while it
    # writes shards and runs depth: the part a kill most often breaks.
    rng = random.Random(SEED)
    runs = []
    for i in range(KILLS):
        after = i % 2 == 0
        # After progress: a slice of the writing phase, so the kills spread over the whole build.
        delay = rng.uniform(0, 2 * writing / KILLS) if after else rng.uniform(0, duration)
        runs.append((round(delay, 2), after, kill_at(ctx, data, out, tmp_path / "cache", delay, after), progress(out)))
    run_to_end(ctx, data, out, tmp_path / "cache")
    print(f"kill runs (delay s, after progress, killed, journal lines after): {runs}; "
          f"uninterrupted build {duration:.1f} s, {writing:.1f} s of it writing")
    mid = [r for r in runs if r[2] and 0 < r[3] < n]
    assert len(mid) >= 3, f"too few kills landed mid-build: {runs}"

    assert shard_bytes(out) == shard_bytes(ref)
    m, _ = load_manifest(out)
    r, _ = load_manifest(ref)
    ids = [ep.meta["episode_id"] for s in m.shards for ep in iter_shard(out / s.path)]
    assert sorted(ids) == sorted(f"clip{i:02d}.mp4" for i in range(n)) and len(set(ids)) == len(ids)
    assert [s.episode for s in m.report.skipped] == ["bad.mp4"] and m.sources[0].skipped == 1
    # Everything but the run's own depth counters (cold vs partly warm) is identical.
    a, b = m.model_dump(), r.model_dump()
    assert a["report"].pop("depth")["frames"] == b["report"].pop("depth")["frames"] == r.totals.frames
    assert a == b
    # ... and in the same order, byte for byte as written (the journal's round trip sorts keys)
    text = {d: json.loads((d / "manifest.json").read_text()) for d in (out, ref)}
    for d in text.values():
        d["report"].pop("depth")
    assert json.dumps(text[out]) == json.dumps(text[ref])
    assert not any((out / ".build" / "spool").glob("*/*"))  # no spool file left behind
