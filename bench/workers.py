"""Build time with 1 worker against 2 workers, on the same clips in the same run.

With thread limits (engines/worker_init.py) each of N workers gets cores/N threads for BLAS,
OpenMP, cv2 and FFmpeg's decoders; without them (the third row, as before the limits) every
worker runs one thread per core in each library. Prints seconds per build (best of
``--repeats``, interleaved), the ratio to the 1-worker build (below 1.00 = faster), and checks
that the shards are byte-identical across the rows.

    .venv/bin/python bench/workers.py [--videos 4] [--frames 120] [--height 480] [--repeats 2]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from build_throughput import make_videos  # noqa: E402

from uniskill_data.build import run_build  # noqa: E402
from uniskill_data.config import load_pipeline  # noqa: E402
from uniskill_data.engines import worker_init  # noqa: E402


def shard_digest(out: Path) -> str:
    h = hashlib.sha256()
    for p in sorted((out / "shards").glob("*.tar")):
        h.update(p.read_bytes())
    return h.hexdigest()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=int, default=4)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--height", type=int, default=360)  # 480p at 16:9 is 853 px wide: odd, which libx264 refuses
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    limited_env = worker_init.worker_env
    rows = {"1 worker": (1, limited_env), "2 workers, thread limits": (2, limited_env),
            "2 workers, no limits (before)": (2, lambda threads: {})}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        make_videos(root / "videos", args.videos, args.frames, args.height)
        cfg = load_pipeline(data={"sources": [{"kind": "video_folder", "path": str(root / "videos"),
                                                "embodiment": "human"}], "pairs": {"per_episode": 8}})
        best = dict.fromkeys(rows, float("inf"))
        digests = {}
        for _ in range(args.repeats):
            for name, (workers, env) in rows.items():
                worker_init.worker_env = env  # the parent builds the spawn context: patch it here
                try:
                    out = root / "out"
                    t0 = time.perf_counter()
                    run_build(cfg, out, workers=workers, overwrite=True, progress=False)
                    best[name] = min(best[name], time.perf_counter() - t0)
                    digests[name] = shard_digest(out)
                finally:
                    worker_init.worker_env = limited_env
    assert len(set(digests.values())) == 1, "shards differ between worker counts"
    base = best["1 worker"]
    frames = args.videos * args.frames
    print(f"{args.videos} clips x {args.frames} frames at {args.height}p, {os.cpu_count()} cores; best of {args.repeats}")
    print("| build | seconds | frames/s | time vs 1 worker |")
    print("|---|---|---|---|")
    for name, sec in best.items():
        print(f"| {name} | {sec:.2f} | {frames / sec:.0f} | {sec / base:.2f}x |")
    print("shards byte-identical across rows: yes")


if __name__ == "__main__":
    main()
