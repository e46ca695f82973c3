"""Frames per second of every source against a bare read of the same files, in the same run.

For each fixture writer in tests/fixtures/formats/ (one per source kind), writes a dataset at the
released resolution big enough to time, then times (best of ``--repeats``, interleaved):

  bare  the writer's ``bare_read(root)``: the plain library (PyAV, cv2, h5py) decoding the same
        files, with no listing, metadata, checks or orientation fixes;
  ours  ``list_episodes -> open_episode -> iter_frames`` over every episode of our source.

and prints frames/s of both and ours / bare (target >= 0.8).

    .venv/bin/python bench/source_throughput.py [--frames 100] [--kinds ssv2 libero] [--small]
"""

from __future__ import annotations

import argparse
import os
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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=100, help="frames per episode written by each fixture")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--kinds", nargs="*", default=None, help="subset of source kinds (default: all)")
    parser.add_argument("--small", action="store_true", help="small frames instead of the released resolution")
    args = parser.parse_args()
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
