"""Build frames/s with every curation filter on against every filter off, on the same 720p
H.264 clips (bench/build_throughput.py's textured, moving set), interleaved in one process,
best of N rounds. Target: the filters cost <= 15% (ratio >= 0.85).

    .venv/bin/python bench/curation_throughput.py [--clips 4] [--frames 150] [--rounds 3] [--workers 1]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from build_throughput import make_videos  # noqa: E402

from uniskill_data.build import run_build  # noqa: E402
from uniskill_data.config import load_pipeline  # noqa: E402

ALL = {"exposure": {}, "frozen": {}, "static": {}, "scene_cut": {}, "duplicates": {}, "min_duration": {}}


def build_once(root: Path, out: Path, filters: dict | None, workers: int) -> tuple[int, float]:
    shutil.rmtree(out, ignore_errors=True)
    data = {"sources": [{"kind": "video_folder", "path": str(root), "embodiment": "human"}],
            "pairs": {"per_episode": 16}}
    if filters is not None:
        data["filters"] = filters
    cfg = load_pipeline(data=data)
    t0 = time.perf_counter()
    m = run_build(cfg, out, workers=workers, progress=False)
    return m.totals.frames, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=4)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "videos"
        make_videos(root, args.clips, args.frames, 720)
        best = {"off": float("inf"), "on": float("inf")}
        frames = {}
        for _ in range(args.rounds):  # interleaved, so load changes hit both alike
            for name, filters in (("off", None), ("on", ALL)):
                n, dt = build_once(root, Path(tmp) / name, filters, args.workers)
                frames[name] = n
                best[name] = min(best[name], dt)
        # Input frames for both: an episode the filters skip was decoded and filtered all the same.
        off, on = frames["off"] / best["off"], frames["off"] / best["on"]
        print(f"{args.clips} clips x {args.frames} frames 720p, {args.workers} worker(s), best of {args.rounds}")
        print("| filters | input frames | frames kept | frames/s (input) | ratio |\n|---|---|---|---|---|")
        print(f"| off | {frames['off']} | {frames['off']} | {off:.1f} | 1.00 |")
        print(f"| all on | {frames['off']} | {frames['on']} | {on:.1f} | {on / off:.2f} |")


if __name__ == "__main__":
    main()
