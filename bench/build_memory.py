"""Peak memory of a 1-worker build against episode length, all measured in this one run.

Builds one short clip (default 1 minute) and one long clip (default 20 minutes), 256p H.264 at
30 fps, each in a fresh process, and reports the peak RSS of the build's main process and of its
worker process (ru_maxrss). The ratio long/short must be <= 1.3: memory must not grow with the
length of an episode. The same builds with frames held in memory instead of spooled (how an
episode was handled before) are the baseline rows (`--no-baseline` skips them).

Usage: .venv/bin/python bench/build_memory.py [--minutes 1 20] [--fps 30] [--height 256] [--no-baseline]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

# Run in a fresh interpreter per build, so one build's peak never hides in another's.
CHILD = r"""
import json, resource, sys
sys.path.insert(0, sys.argv[1])
from uniskill_data.config import load_pipeline
import uniskill_data.build as b
if sys.argv[4] == "memory":  # the baseline: samples come back with every frame in memory
    from uniskill_data.engines.embedded import EmbeddedEngine
    b._engine = lambda name, workers, spool: EmbeddedEngine(workers, spool_dir=None)
cfg = load_pipeline(data={"sources": [{"kind": "video_folder", "path": sys.argv[2], "embodiment": "human"}],
                          "pairs": {"per_episode": 16}, "frames": {"size": 256}})
m = b.run_build(cfg, sys.argv[3], workers=1, progress=False)
print(json.dumps({"frames": m.totals.frames, "bytes": m.totals.bytes,
                  "main_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "worker_kb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss}))
"""


def make_clip(path: Path, seconds: float, fps: int, h: int) -> Path:
    """A 16:9 clip, panning, with a moving object (x264 veryfast, crf 23)."""
    import av

    w = h * 16 // 9 // 2 * 2
    path.parent.mkdir(parents=True, exist_ok=True)
    y, x = np.mgrid[0:h, 0:w]
    rng = np.random.default_rng(0)
    # A smooth scene with mild grain (web-video-like JPEG sizes, ~10-20 KB a frame at 256 px).
    base = np.stack([x * 255 // w, y * 255 // h, (x + y) * 127 // (w + h)], axis=-1).astype(np.int16)
    base = (base + rng.integers(0, 12, (h, w, 3))).clip(0, 255).astype(np.uint8)
    n = int(seconds * fps)
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=Fraction(fps))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"preset": "veryfast", "crf": "23"}
        for i in range(n):
            img = np.roll(base, i % w, axis=1)
            x = (i * 3) % (w - 40)
            img[h // 3: h // 3 + 40, x: x + 40] = (255, 64, 0)
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    return path


def run(clip_dir: Path, out: Path, mode: str) -> dict:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", CHILD, str(REPO), str(clip_dir), str(out), mode],
                         capture_output=True, text=True, check=True)
    row = json.loads(res.stdout.strip().splitlines()[-1])
    row["seconds"] = time.perf_counter() - t0
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, nargs=2, default=[1.0, 20.0], metavar=("SHORT", "LONG"))
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--no-baseline", action="store_true", help="skip the held-in-memory rows")
    args = ap.parse_args()
    modes = ["spool"] + ([] if args.no_baseline else ["memory"])
    with tempfile.TemporaryDirectory(prefix="uniskill-mem-") as tmp:
        tmp = Path(tmp)
        rows = {}
        for minutes in args.minutes:
            clip_dir = tmp / f"in-{minutes:g}"
            make_clip(clip_dir / "clip.mp4", minutes * 60, args.fps, args.height)
            for mode in modes:
                rows[mode, minutes] = r = run(clip_dir, tmp / f"out-{mode}-{minutes:g}", mode)
                print(f"# {mode:6s} {minutes:5g} min: {r['frames']} frames, {r['bytes'] / 1e6:.0f} MB of shards, "
                      f"{r['seconds']:.0f} s", file=sys.stderr)
    short, long_ = args.minutes
    print(f"\n1-worker build of one {args.height}p clip at {args.fps} fps; peak RSS (ru_maxrss) of the main "
          "process and of the worker process\n")
    print(f"| episodes held | clip | frames | main MB | worker MB | main + worker MB | vs {short:g} min |")
    print("|---|---|---|---|---|---|---|")
    for mode in modes:
        base = (rows[mode, short]["main_kb"] + rows[mode, short]["worker_kb"])
        for minutes in args.minutes:
            r = rows[mode, minutes]
            total = r["main_kb"] + r["worker_kb"]
            label = "spooled to disk (now)" if mode == "spool" else "in memory (before)"
            print(f"| {label} | {minutes:g} min | {r['frames']} | {r['main_kb'] / 1024:.0f} | {r['worker_kb'] / 1024:.0f} "
                  f"| {total / 1024:.0f} | {total / base:.2f}x |")
    s = rows["spool", short]
    lg = rows["spool", long_]
    ratio = (lg["main_kb"] + lg["worker_kb"]) / (s["main_kb"] + s["worker_kb"])
    print(f"\nratio {long_:g} min / {short:g} min (spooled): {ratio:.2f} (target <= 1.3): {'ok' if ratio <= 1.3 else 'FAIL'}")


if __name__ == "__main__":
    main()
