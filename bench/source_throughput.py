"""Frames per second of every source against a bare read of the same files, in the same run.

For each fixture writer in tests/fixtures/formats/ (one per source kind), writes a dataset at the
released resolution big enough to time, then times (best of ``--repeats``, interleaved):

  bare  the writer's ``bare_read(root)``: the plain library (PyAV, cv2, h5py) decoding the same
        files, with no listing, metadata, checks or orientation fixes;
  ours  ``list_episodes -> open_episode -> iter_frames`` over every episode of our source.

and prints frames/s of both and ours / bare (target >= 0.8).

``--lerobot-metadata`` instead times what a LeRobot v3.0 source costs before any frame is read, on
a 2-episode dataset (57 + 58 = 115 frames), each in a fresh process as a user runs it:

  listing          list_episodes with the default direct read (info.json + episodes parquet),
                   against the same listing through lerobot's LeRobotDatasetMetadata (baseline);
  no-op rebuild    ``uniskill-data build`` again into the finished output directory, against the
                   first (real) build of the same pipeline; and whether lerobot was imported.

Targets: listing <= 2 s, no-op rebuild <= 2 s, lerobot never imported by either.

    .venv/bin/python bench/source_throughput.py [--frames 100] [--kinds ssv2 libero] [--small]
    .venv/bin/python bench/source_throughput.py --lerobot-metadata
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the fixture writers live in tests/

from tests.fixtures.formats import fixture_kinds, fixture_module  # noqa: E402
from uniskill_data.sources import Skipped, source_class  # noqa: E402


def read_ours(options: dict) -> int:
    cls = source_class(options["kind"])
    source = cls(cls.Options.model_validate(options))
    n = 0
    for ref in source.list_episodes():
        if isinstance(ref, Skipped):
            raise SystemExit(f"{options['kind']}: fixture input skipped: {ref}")
        for _ in source.open_episode(ref).iter_frames():
            n += 1
    return n


def best_of(fn, repeats: int) -> tuple[int, float]:
    best, frames = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        frames = fn()
        best = min(best, time.perf_counter() - t0)
    return frames, best


ROOT = Path(__file__).resolve().parent.parent

_LIST = """
import sys, time
t0 = time.perf_counter()
from uniskill_data.sources.lerobot import LeRobotSource, LeRobotOptions
src = LeRobotSource(LeRobotOptions(path=sys.argv[1], embodiment="so100", metadata=sys.argv[2]))
n = sum(1 for _ in src.list_episodes())
print(n, time.perf_counter() - t0, "lerobot" in sys.modules)
"""

_BUILD = """
import sys, time
t0 = time.perf_counter()
from uniskill_data.cli import main
rc = main(["build", sys.argv[1], "--out", sys.argv[2], "--workers", "1", "--no-progress"])
print(rc, time.perf_counter() - t0, "lerobot" in sys.modules)
"""


def _timed(code: str, *args: str) -> tuple[str, float, float, bool]:
    """Run ``code`` in a fresh interpreter: (its first output field, seconds it measured after
    interpreter start, wall seconds of the whole process, whether lerobot got imported)."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    first, inside, imported = out.stdout.split()[-3:]
    return first, float(inside), wall, imported == "True"


def lerobot_metadata(small: bool) -> int:
    from tests.fixtures.formats import lerobot as fx

    print(f"lerobot v3.0 metadata: {os.cpu_count()} CPU(s), 2 episodes, 115 frames, each step in a fresh process")
    with tempfile.TemporaryDirectory(prefix="bench_lerobot_meta_") as tmp:
        info = fx.write_fixture(Path(tmp) / "ds", frames=57, episodes=2, real_size=not small)
        root = info["options"]["path"]
        print(f"{'step':<34}{'process s':>11}{'vs baseline':>13}  lerobot imported")
        n_api, _, api_wall, api_imp = _timed(_LIST, root, "lerobot")
        n_direct, _, direct_wall, direct_imp = _timed(_LIST, root, "parquet")
        assert n_api == n_direct, (n_api, n_direct)
        print(f"{'listing via LeRobotDatasetMetadata':<34}{api_wall:>11.2f}{1.0:>12.2f}x  {api_imp}")
        print(f"{'listing, direct (default)':<34}{direct_wall:>11.2f}{direct_wall / api_wall:>12.2f}x  "
              f"{direct_imp}")
        pipeline = Path(tmp) / "pipeline.yaml"
        pipeline.write_text(json.dumps({
            "sources": [{"kind": "lerobot", "path": root, "embodiment": "so100"}],
            "pairs": {"k_seconds": [1.0, 2.0], "per_episode": 8}, "frames": {"size": 128},
        }))
        out = str(Path(tmp) / "out")
        rc, _, build_wall, _ = _timed(_BUILD, str(pipeline), out)
        assert rc == "0", rc
        rc, _, noop_wall, noop_imp = _timed(_BUILD, str(pipeline), out)
        assert rc == "0", rc
        print(f"{'first build':<34}{build_wall:>11.2f}{1.0:>12.2f}x")
        print(f"{'no-op rebuild':<34}{noop_wall:>11.2f}{noop_wall / build_wall:>12.2f}x  {noop_imp}")
    ok = direct_wall <= 2.0 and noop_wall <= 2.0 and not direct_imp and not noop_imp
    print(f"targets (listing <= 2 s, no-op rebuild <= 2 s, no lerobot import): {'met' if ok else 'NOT met'}")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100, help="frames per episode written by each fixture")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--kinds", nargs="*", default=None, help="subset of source kinds (default: all)")
    parser.add_argument("--small", action="store_true", help="small frames instead of the released resolution")
    parser.add_argument("--lerobot-metadata", action="store_true",
                        help="time LeRobot v3.0 listing and a no-op rebuild instead of frame throughput")
    args = parser.parse_args()
    if args.lerobot_metadata:
        return lerobot_metadata(args.small)
    kinds = args.kinds or fixture_kinds()
    print(f"source throughput: {os.cpu_count()} CPU(s), {args.frames} frames/episode, "
          f"{'small' if args.small else 'released'} resolution, best of {args.repeats}")
    print(f"{'format':<13}{'frames':>8}{'bare f/s':>11}{'ours f/s':>11}{'ratio':>8}")
    worst = float("inf")
    for kind in kinds:
        module = fixture_module(kind)
        with tempfile.TemporaryDirectory(prefix=f"bench_{kind}_") as tmp:
            info = module.write_fixture(Path(tmp), frames=args.frames, real_size=not args.small)
            bare_n = ours_n = 0
            bare_t = ours_t = float("inf")
            for _ in range(args.repeats):  # interleaved, so both see the same cache and load
                bare_n, t = best_of(lambda: module.bare_read(Path(tmp)), 1)
                bare_t = min(bare_t, t)
                ours_n, t = best_of(lambda: read_ours(info["options"]), 1)
                ours_t = min(ours_t, t)
        if bare_n != ours_n:
            print(f"{kind:<13} frame counts differ: bare {bare_n}, ours {ours_n}")
            continue
        ratio = (ours_n / ours_t) / (bare_n / bare_t)
        worst = min(worst, ratio)
        print(f"{kind:<13}{ours_n:>8}{bare_n / bare_t:>11.0f}{ours_n / ours_t:>11.0f}{ratio:>7.2f}x")
    print(f"worst ratio {worst:.2f}x (target >= 0.8x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
