"""Build throughput against its baselines, all measured in this one run on the same videos.

    (a) decode floor    PyAV sequential decode + RGB conversion + resize to 256, one process
    (b) paper loader    reopen + seek + decode per pair, as the official UniSkill loader does
    (c) our build       `uniskill-data build` with 1 worker and with all cores
    (d) our loader      PairDataset over the built shards, one process, vs a bare 2x JPEG decode
    (e) peak memory     of a 1-worker build of N and 4N episodes (must not grow with N)

Usage: .venv/bin/python bench/build_throughput.py [--videos 6] [--frames 150] [--height 720]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def make_videos(root: Path, n: int, frames: int, h: int, noise_amp: int = 12) -> list[Path]:
    """Textured, moving 16:9 H.264 clips at 30 fps (x264 'veryfast', crf 23, like web video)."""
    import av

    from uniskill_data.demo import _scene

    w = h * 16 // 9
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    rng = np.random.default_rng(0)
    noise = rng.integers(0, noise_amp + 1, (h, w, 3), dtype=np.uint8)
    for v in range(n):
        path = root / f"clip{v:03d}.mp4"
        paths.append(path)
        with av.open(str(path), "w") as out:
            st = out.add_stream("libx264", rate=Fraction(30))
            st.width, st.height, st.pix_fmt = w, h, "yuv420p"
            st.options = {"preset": "veryfast", "crf": "23"}
            for i in range(frames):
                img = _scene(i, frames, h, w, v)
                img = (img.astype(np.uint16) + np.roll(noise, i * 3, axis=1)).clip(0, 255).astype(np.uint8)
                for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                    out.mux(pkt)
            for pkt in st.encode():
                out.mux(pkt)
    return paths


def decode_floor(paths: list[Path], size: int) -> tuple[int, float]:
    import av
    import cv2

    n, t0 = 0, time.perf_counter()
    for p in paths:
        with av.open(str(p)) as c:
            s = c.streams.video[0]
            s.thread_type = "AUTO"
            for f in c.decode(s):
                cv2.resize(f.to_ndarray(format="rgb24"), (size, size), interpolation=cv2.INTER_AREA)
                n += 1
    return n, time.perf_counter() - t0


def paper_loader(paths: list[Path], pairs: int, size: int, fps: float = 30.0) -> tuple[int, float]:
    """Per pair: open the video, seek to t, decode to t; seek to t+k, decode to t+k; resize both."""
    import av
    import cv2

    rng = np.random.default_rng(0)

    def frame_at(path: Path, index: int):
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            target = int(index / fps / s.time_base)
            c.seek(target, stream=s, backward=True, any_frame=False)
            for f in c.decode(s):
                if f.pts >= target:
                    return cv2.resize(f.to_ndarray(format="rgb24"), (size, size), interpolation=cv2.INTER_AREA)

    t0 = time.perf_counter()
    for _ in range(pairs):
        p = paths[int(rng.integers(len(paths)))]
        t = int(rng.integers(0, 60))
        k = int(rng.uniform(1.0, 2.0) * fps)
        frame_at(p, t)
        frame_at(p, t + k)
    return pairs, time.perf_counter() - t0


def our_build(video_root: Path, out: Path, workers: int, pairs: dict, size: int):
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    cfg = load_pipeline(
        data={
            "sources": [{"kind": "video_folder", "path": str(video_root), "embodiment": "human"}],
            "pairs": pairs,
            "frames": {"size": size},
        }
    )
    t0 = time.perf_counter()
    m = run_build(cfg, out, workers=workers, overwrite=True, progress=False)
    return m, time.perf_counter() - t0


def our_loader(out: Path, epochs: int) -> tuple[int, float, float]:
    import cv2

    from uniskill_data import PairDataset
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    ds = PairDataset(out, mode="random")
    n, t0 = 0, time.perf_counter()
    for e in range(epochs):
        ds.set_epoch(e)
        for _ in ds:
            n += 1
    dt = time.perf_counter() - t0
    # Baseline: the bare decode of two stored JPEGs per pair, nothing else.
    m, root = load_manifest(out)
    blobs = [b for s in m.shards for ep in iter_shard(root / s.path) for b in ep.frames][:400]
    t1 = time.perf_counter()
    for i in range(len(blobs)):
        cv2.imdecode(np.frombuffer(blobs[i], np.uint8), cv2.IMREAD_COLOR_RGB)
    bare_pairs_s = (len(blobs) / 2) / (time.perf_counter() - t1)
    return n, dt, bare_pairs_s


MEM_SCRIPT = """
import resource, sys
sys.path.insert(0, {repo!r})
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
cfg = load_pipeline(data={{"sources": [{{"kind": "video_folder", "path": {root!r}, "embodiment": "h"}}], "pairs": {{"per_episode": 4}}}})
run_build(cfg, {out!r}, workers=1, overwrite=True, progress=False)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def peak_rss_mb(video_root: Path, out: Path) -> float:
    repo = str(Path(__file__).resolve().parent.parent)
    res = subprocess.run(
        [sys.executable, "-c", MEM_SCRIPT.format(repo=repo, root=str(video_root), out=str(out))],
        capture_output=True, text=True, check=True,
    )
    return int(res.stdout.strip().splitlines()[-1]) / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=int, default=6)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--per-episode", type=int, default=16)
    ap.add_argument("--noise", type=int, default=12, help="texture noise amplitude (JPEG size)")
    ap.add_argument("--paper-pairs", type=int, default=30)
    args = ap.parse_args()
    cores = os.cpu_count() or 1

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"generating {args.videos} x {args.frames} frames of {args.height}p H.264 ...", flush=True)
        paths = make_videos(tmp / "videos", args.videos, args.frames, args.height, args.noise)
        decode_floor(paths[:1], args.size)  # warm the page cache and the codec

        n_a, t_a = decode_floor(paths, args.size)
        fa = n_a / t_a
        n_b, t_b = paper_loader(paths, args.paper_pairs, args.size)
        pb = n_b / t_b
        rows = [("(a) decode floor: PyAV + resize, 1 process", fa, None, 1.0, None)]
        rows.append(("(b) paper loader: reopen + seek per pair", pb * 2, pb, (pb * 2) / fa, 1.0))
        results = {}
        for w in sorted({1, cores}):
            m, dt = our_build(tmp / "videos", tmp / f"ds{w}", w, {"per_episode": args.per_episode}, args.size)
            results[w] = (m, dt)
            fr, pr = m.totals.frames / dt, m.totals.pairs / dt
            rows.append((f"(c) build, {args.per_episode} pairs/episode, {w} worker{'s' if w > 1 else ''}", fr, pr, fr / fa, pr / pb))
        # Dense pairs: every frame an anchor (stride 1). Frames are stored once either way, so
        # this is the same work as above with a longer pair index.
        m, dt = our_build(tmp / "videos", tmp / "dense", cores, {"stride": 1}, args.size)
        fr, pr = m.totals.frames / dt, m.totals.pairs / dt
        rows.append((f"(c) build, dense (stride 1), {cores} workers", fr, pr, fr / fa, pr / pb))

        jpeg_kb = results[1][0].totals.bytes / results[1][0].totals.frames / 1024
        print(f"\nbuild throughput: {args.videos} videos, {n_a} frames of {args.height}p -> {args.size}px JPEG (~{jpeg_kb:.0f} KB), "
              f"{args.per_episode} pairs/episode, {cores} cores")
        print(f"{'':<46} {'frames/s':>9} {'pairs/s':>9} {'frames x (a)':>13} {'pairs x (b)':>12}")
        for name, fr, pr, rf, rp in rows:
            prs = f"{pr:9.1f}" if pr is not None else f"{'':>9}"
            rps = f"{rp:11.1f}x" if rp is not None else f"{'':>12}"
            print(f"{name:<46} {fr:9.1f} {prs} {rf:12.2f}x {rps}")
        one = results[1]
        for w, (m, _) in results.items():
            assert m.model_dump() == one[0].model_dump(), "worker count changed the output"
        print("output identical across worker counts: yes")

        n_l, t_l, bare = our_loader(tmp / "ds1", epochs=20)
        print(f"\n(d) PairDataset random mode, 1 process: {n_l / t_l:,.0f} pairs/s = {n_l / t_l / pb:,.0f}x (b) "
              f"({bare:,.0f} pairs/s for a bare 2x JPEG decode of the same shards: {n_l / t_l / bare:.2f}x)")

        big = tmp / "videos4x"
        big.mkdir()
        for rep in range(4):
            for p in paths:
                (big / f"{rep}_{p.name}").symlink_to(p)
        r1 = peak_rss_mb(tmp / "videos", tmp / "mem1")
        r4 = peak_rss_mb(big, tmp / "mem4")
        print(f"(e) peak RSS of a 1-worker build: {len(paths)} episodes {r1:.0f} MB, "
              f"{4 * len(paths)} episodes {r4:.0f} MB (ratio {r4 / r1:.2f})")


if __name__ == "__main__":
    main()
