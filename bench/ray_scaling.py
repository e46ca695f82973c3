"""The Ray engine against the embedded one, on the same 720p clips in the same process.

Rows: embedded with 2 workers (the baseline), Ray on a local runtime of 1 CPU and of 2 CPUs.
Every build starts its workers cold (the embedded pool is spawned per build; each Ray runtime is
fresh, and its own start-up, printed apart, is not in the build time). Prints seconds per build
(best of ``--repeats``), frames/s, the ratios the issue sets targets for (Ray 2 CPUs >= 1.8x Ray
1 CPU; Ray 2 CPUs >= 0.9x embedded), the peak RSS of the driver and of the largest worker
(sampled every 50 ms), and checks that every row wrote byte-identical shards.

    .venv/bin/python bench/ray_scaling.py [--videos 4] [--frames 90] [--height 720] [--repeats 1]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import psutil  # noqa: E402

from build_throughput import make_videos  # noqa: E402
from workers import shard_digest  # noqa: E402

from uniskill_data.build import run_build  # noqa: E402
from uniskill_data.config import load_pipeline  # noqa: E402


class PeakRss:
    """Peak RSS of this process and of its largest descendant (workers, Ray's processes that run
    tasks) while the block runs."""

    def __init__(self, worker_match=lambda p: True):
        self.match, self.driver, self.worker = worker_match, 0, 0
        self._stop = threading.Event()

    def _sample(self) -> None:
        me = psutil.Process()
        while not self._stop.is_set():
            self.driver = max(self.driver, me.memory_info().rss)
            for p in me.children(recursive=True):
                try:
                    if self.match(p):
                        self.worker = max(self.worker, p.memory_info().rss)
                except psutil.Error:
                    pass
            time.sleep(0.05)

    def __enter__(self):
        self._t = threading.Thread(target=self._sample, daemon=True)
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()


def ray_worker(p: psutil.Process) -> bool:
    return any(part.startswith("ray::") or part.endswith("default_worker.py") for part in p.cmdline())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=int, default=4)
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    import ray

    from uniskill_data.engines.ray import start_local

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        make_videos(root / "videos", args.videos, args.frames, args.height)
        cfg = load_pipeline(data={"sources": [{"kind": "video_folder", "path": str(root / "videos"),
                                                "embodiment": "human"}], "pairs": {"per_episode": 8}})
        rows = {"embedded, 2 workers": ("embedded", 2), "ray, 1 CPU": ("ray", 1), "ray, 2 CPUs": ("ray", 2)}
        best = dict.fromkeys(rows, float("inf"))
        rss = {name: (0, 0) for name in rows}
        digests, startup = {}, {}
        for _ in range(args.repeats):
            for name, (engine, n) in rows.items():
                if engine == "ray":
                    t0 = time.perf_counter()
                    start_local(n)
                    startup[name] = time.perf_counter() - t0
                try:
                    out = root / "out"
                    with PeakRss(ray_worker if engine == "ray" else (lambda p: True)) as peak:
                        t0 = time.perf_counter()
                        run_build(cfg, out, workers=n, engine=engine, overwrite=True, progress=False)
                        sec = time.perf_counter() - t0
                    best[name] = min(best[name], sec)
                    rss[name] = (max(rss[name][0], peak.driver), max(rss[name][1], peak.worker))
                    digests[name] = shard_digest(out)
                finally:
                    if engine == "ray":
                        ray.shutdown()
    assert len(set(digests.values())) == 1, "shards differ between engines"
    frames = args.videos * args.frames
    base = best["embedded, 2 workers"]
    mib = 2**20
    print(f"{args.videos} clips x {args.frames} frames at {args.height}p, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f}; best of {args.repeats}")
    print("| build | seconds | frames/s | speed vs embedded | driver peak RSS | largest worker RSS |")
    print("|---|---|---|---|---|---|")
    for name, sec in best.items():
        print(f"| {name} | {sec:.2f} | {frames / sec:.1f} | {base / sec:.2f}x | {rss[name][0] / mib:.0f} MiB | "
              f"{rss[name][1] / mib:.0f} MiB |")
    r2, r1 = best["ray, 2 CPUs"], best["ray, 1 CPU"]
    print(f"ray 2 CPUs vs ray 1 CPU: {r1 / r2:.2f}x (target >= 1.8x); ray 2 CPUs vs embedded 2 workers: "
          f"{base / r2:.2f}x (target >= 0.9x)")
    print("local Ray runtime start-up (not in the build times): "
          + ", ".join(f"{k}: {v:.1f} s" for k, v in startup.items()))
    print("shards byte-identical across rows: yes")


if __name__ == "__main__":
    main()
