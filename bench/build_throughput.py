"""Build throughput against its baselines, all measured in this one run on the same videos.

Per set of 720p clips (textured and moving; low-texture: a static scene with one small moving
object, like robot lab footage; the DROID fixture at 1280x720 read through the droid source):

    (a) decode floor    PyAV sequential decode, scaled to 256 RGB by libswscale, one process
    (a'') same, at one-step area + full chroma + accurate rounding (the build's flags before
                        the 4:4:4 two-step, uniskill_data/video.py)
    (a') old floor      PyAV decode to full-size RGB + cv2.resize(INTER_AREA), as the old build did
    (c) our build       `uniskill-data build`, 1 worker: new (decoder-side scaling) and old (cv2
                        resize of full-size RGB), and all cores
    PSNR                of the stored-size frames (before JPEG) of the new and the old resize
                        against a float reference (area average of the decoded planes in float64)

Once, on the textured set:

    (b) paper loader    reopen + seek + decode per pair, as the official UniSkill loader does
    (d) our loader      PairDataset over the built shards, one process, vs a bare 2x JPEG decode,
                        beside LeRobotDataset (torchcodec and pyav) over the same clips converted
                        to LeRobot v3 at the stored size by LeRobotDataset's own writer
    (e) peak memory     of a 1-worker build of N and 4N episodes (must not grow with N)

    start-up            the fixed cost of a 1-worker build (a build of one tiny clip: worker
                        start and imports, pool shutdown, manifest), and the builds' "steady"
                        ratios with it subtracted (a 4 x 150-frame set decodes in 1-3 s, so the
                        start-up otherwise weighs as much as the decoding)

Usage: .venv/bin/python bench/build_throughput.py [--videos 4] [--frames 150] [--height 720]
           [--sets textured lowtex droid] [--repeats 3] [--no-lerobot] [--builds-only]
"""

from __future__ import annotations

import argparse
import contextlib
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
    from uniskill_data.demo import _scene

    w = h * 16 // 9
    root.mkdir(parents=True, exist_ok=True)
    paths = []
    rng = np.random.default_rng(0)
    noise = rng.integers(0, noise_amp + 1, (h, w, 3), dtype=np.uint8)
    for v in range(n):
        frames_of = (
            (_scene(i, frames, h, w, v).astype(np.uint16) + np.roll(noise, i * 3, axis=1)).clip(0, 255).astype(np.uint8)
            for i in range(frames)
        )
        paths.append(_write_h264(root / f"clip{v:03d}.mp4", w, h, frames_of))
    return paths


def _write_h264(path: Path, w: int, h: int, frames) -> Path:
    """RGB frames to a 30 fps H.264 MP4 (x264 'veryfast', crf 23, like web video)."""
    import av

    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=Fraction(30))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"preset": "veryfast", "crf": "23"}
        for img in frames:
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(pkt)
        for pkt in st.encode():
            out.mux(pkt)
    return path


def make_lowtex_videos(root: Path, n: int, frames: int, h: int) -> list[Path]:
    """Mostly static 16:9 H.264 clips at 30 fps: a smooth, still scene (table, wall, a few fixed
    objects, faint sensor noise) and one small object moving across it, as in robot lab footage.
    They decode 3-4x faster than the textured ones, so a slow resize shows."""
    w = h * 16 // 9
    root.mkdir(parents=True, exist_ok=True)
    yy, xx = np.mgrid[0:h, 0:w]
    paths = []
    for v in range(n):
        rng = np.random.default_rng(100 + v)
        scene = np.stack([90 + 60 * yy // h, 80 + 50 * xx // w, 70 + 40 * (xx + yy) // (w + h)], -1).astype(np.uint8)
        scene[int(h * 0.6) :] = (185, 170, 150)  # the table
        for _ in range(4):  # still objects on it
            y, x = int(rng.integers(int(h * 0.62), h - 80)), int(rng.integers(0, w - 120))
            scene[y : y + 60, x : x + 100] = rng.integers(30, 230, 3)

        def frames_of(scene=scene, rng=rng):
            for i in range(frames):
                img = scene + rng.integers(0, 3, scene.shape, dtype=np.uint8)  # faint noise
                s = i / max(frames - 1, 1)
                x, y = int(w * (0.1 + 0.7 * s)), int(h * (0.4 + 0.1 * np.sin(6 * s)))
                img[y : y + h // 12, x : x + h // 12] = (220, 40, 40)
                yield img

        paths.append(_write_h264(root / f"lowtex{v:03d}.mp4", w, h, frames_of()))
    return paths


def decode_floor(paths: list[Path], size: int, old: bool = False, flags: int | str = "AREA") -> tuple[int, float, float]:
    """Sequential decode to size x size RGB: libswscale scaling on the way out of the decoder
    (the least work that gives stored-size frames; ``flags`` are the SWS flags, default plain
    area as in the issue's floor), or, ``old``, full-size RGB then cv2.
    Returns (frames, wall seconds, CPU seconds of this process, all threads)."""
    import av
    import cv2

    n, t0, c0 = 0, time.perf_counter(), time.process_time()
    for p in paths:
        with av.open(str(p)) as c:
            s = c.streams.video[0]
            s.thread_type = "AUTO"
            for f in c.decode(s):
                if old:
                    cv2.resize(f.to_ndarray(format="rgb24"), (size, size), interpolation=cv2.INTER_AREA)
                else:
                    f.reformat(size, size, "rgb24", interpolation=flags).to_ndarray()
                n += 1
    return n, time.perf_counter() - t0, time.process_time() - c0


def float_reference(frame, size: int) -> np.ndarray:
    """The ideal size x size RGB of a decoded yuv420p frame: each plane area-averaged in float
    (PIL's BOX filter on 32-bit float images), then BT.601 limited range -> RGB in float."""
    from PIL import Image

    def box(plane):
        return np.asarray(Image.fromarray(plane.astype(np.float32), mode="F").resize((size, size), Image.BOX), np.float64)

    y, u, v = (np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : p.width] for p in frame.planes[:3])
    y, u, v = (box(y) - 16) * 255 / 219, (box(u) - 128) * 255 / 224, (box(v) - 128) * 255 / 224
    return np.stack([y + 1.402 * v, y - 0.344136 * u - 0.714136 * v, y + 1.772 * u], -1).clip(0, 255)


def resize_psnr(paths: list[Path], size: int, every: int = 15) -> tuple[float, float]:
    """Mean PSNR (dB) against ``float_reference`` of the new resize (our decoder-side scaling;
    DROID's stereo file: of the whole side-by-side frame, not the left view)
    and the old one (cv2 INTER_AREA on full-size RGB), over every ``every``-th frame."""
    import av
    import cv2

    from uniskill_data.stages.transforms import FrameTransform
    from uniskill_data.video import RGBFrames

    def psnr(a, ref):
        return 10 * np.log10(255**2 / np.mean((a.astype(np.float64) - ref) ** 2))

    new, old = [], []
    for p in paths:
        to_rgb = RGBFrames(FrameTransform(size).scaled_shape)
        with av.open(str(p)) as c:
            for i, f in enumerate(c.decode(c.streams.video[0])):
                if i % every or f.format.name != "yuv420p":
                    continue
                ref = float_reference(f, size)
                new.append(psnr(to_rgb(f), ref))
                old.append(psnr(cv2.resize(f.to_ndarray(format="rgb24"), (size, size), interpolation=cv2.INTER_AREA), ref))
    return float(np.mean(new)), float(np.mean(old))


OLD_RESIZE = "UNISKILL_BENCH_OLD_RESIZE"  # read when a build worker imports this file as __mp_main__


def _patch_old_resize():
    from uniskill_data.episode import Episode

    original = Episode.iter_frames
    Episode.iter_frames = lambda self, resize_to=None: original(self)
    return original


@contextlib.contextmanager
def old_resize():
    """The build as it was: decoders yield full-size RGB and FrameTransform resizes it with cv2.
    Build workers are spawned processes that import this file as their ``__main__`` (spawn
    does), so the patch is applied there through the environment they inherit, and here."""
    from uniskill_data.episode import Episode

    os.environ[OLD_RESIZE] = "1"
    original = _patch_old_resize()
    try:
        yield
    finally:
        Episode.iter_frames = original
        del os.environ[OLD_RESIZE]


if os.environ.get(OLD_RESIZE) == "1" and __name__ != "__main__":
    _patch_old_resize()  # in a build worker started while old_resize() was on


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


def our_build(source: Path | dict, out: Path, workers: int, pairs: dict, size: int):
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    if isinstance(source, Path):
        source = {"kind": "video_folder", "path": str(source), "embodiment": "human"}
    cfg = load_pipeline(data={"sources": [source], "pairs": pairs, "frames": {"size": size}})
    t0, c0, k0 = time.perf_counter(), time.process_time(), _children_cpu()
    m = run_build(cfg, out, workers=workers, overwrite=True, progress=False)
    # This process and its worker processes (all joined when run_build returns), all threads.
    our_build.cpu_s = time.process_time() - c0 + _children_cpu() - k0
    return m, time.perf_counter() - t0


def _children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def startup_seconds(root: Path, repeats: int) -> tuple[float, float]:
    """The fixed cost of a 1-worker build: wall and CPU seconds of a build of one 8-frame 64x36
    clip (the worker's start, its imports, the pool's shutdown, the manifest), best of N."""
    clip = root / "tiny"
    clip.mkdir(parents=True, exist_ok=True)
    _write_h264(clip / "tiny.mp4", 64, 36, (np.full((36, 64, 3), 30 * i, np.uint8) for i in range(8)))
    best = (float("inf"), float("inf"))
    for _ in range(repeats):
        _, dt = our_build(clip, root / "tiny-out", 1, {"per_episode": 1, "k_frames": 2}, 32)
        best = min(best, (dt, our_build.cpu_s))
    return best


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
import sys
sys.path.insert(0, {repo!r})
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
cfg = load_pipeline(data={{"sources": [{{"kind": "video_folder", "path": {root!r}, "embodiment": "h"}}], "pairs": {{"per_episode": 4}}}})
run_build(cfg, {out!r}, workers=1, overwrite=True, progress=False)
# VmHWM, not ru_maxrss: Linux keeps ru_maxrss across execve, so it would report this bench's
# own peak (torch, lerobot) at the moment it started the child.
print(next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")))
"""


def peak_rss_mb(video_root: Path, out: Path) -> float:
    repo = str(Path(__file__).resolve().parent.parent)
    res = subprocess.run(
        [sys.executable, "-c", MEM_SCRIPT.format(repo=repo, root=str(video_root), out=str(out))],
        capture_output=True, text=True, check=True,
    )
    return int(res.stdout.strip().splitlines()[-1]) / 1024


LEROBOT_KEY = "observation.images.cam"


def to_lerobot(paths: list[Path], root: Path, size: int, fps: int = 30) -> None:
    """The clips as a LeRobot v3 dataset written by LeRobotDataset's own writer, at the stored
    size (what a user would train from), one episode per clip."""
    from uniskill_data.robosuite.record import import_lerobot_dataset
    from uniskill_data.stages.transforms import FrameTransform
    from uniskill_data.video import decode_frames

    LeRobotDataset = import_lerobot_dataset()
    feats = {LEROBOT_KEY: {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channel"]}}
    ds = LeRobotDataset.create(repo_id="bench/clips", fps=fps, features=feats, root=root, use_videos=True)
    for p in paths:
        for frame in decode_frames(p, resize_to=FrameTransform(size).scaled_shape):
            ds.add_frame({LEROBOT_KEY: frame, "task": "clip"})
        ds.save_episode()
    ds.finalize()


def lerobot_loader(root: Path, backend: str, pairs: int, k_s: float = 1.5) -> tuple[int, float]:
    """Random pairs (t, t + k) through LeRobotDataset.__getitem__ with delta_timestamps: its
    way of returning two frames k apart (one fixed k: it cannot redraw k per item)."""
    from uniskill_data.robosuite.record import import_lerobot_dataset

    ds = import_lerobot_dataset()("bench/clips", root=root, delta_timestamps={LEROBOT_KEY: [0.0, k_s]},
                                  video_backend=backend)
    idx = np.random.default_rng(0).integers(0, len(ds), pairs + 1)
    assert tuple(ds[int(idx[0])][LEROBOT_KEY].shape[:1]) == (2,)  # warm-up, and two frames per item
    t0 = time.perf_counter()
    for i in idx[1:]:
        ds[int(i)]
    return pairs, time.perf_counter() - t0


def droid_set(root: Path, frames: int) -> tuple[dict, list[Path]]:
    """The DROID fixture at its released 1280x720, and the MP4s its source reads."""
    from tests.fixtures.formats import droid
    from uniskill_data.sources import Skipped, source_class

    entry = droid.write_fixture(root, frames=frames, real_size=True)["options"]
    cls = source_class("droid")
    src = cls(cls.Options.model_validate(entry))
    paths = [Path(src.open_episode(r).path) for r in src.list_episodes() if not isinstance(r, Skipped)]
    return entry, paths


def run_set(name: str, source: Path | dict, paths: list[Path], out: Path, args, startup: tuple[float, float]) -> list[tuple]:
    """Floors and 1-worker builds (new and old resize), interleaved, best of ``--repeats``, by
    wall clock and by CPU time (this process and the build's worker process, all threads). On a
    shared, loaded machine the CPU-time ratio is the steadier one: other jobs stretch wall time
    only. Steady state: the build's time less the per-build ``startup`` (wall, CPU) seconds."""
    from uniskill_data.video import SHRINK_FLAGS

    pairs = {"per_episode": args.per_episode}
    wall: dict[str, float] = {}
    cpu: dict[str, float] = {}
    steady: dict[str, float] = {}
    steady_cpu: dict[str, float] = {}

    def keep(key, n, dt, dc, fixed=(0.0, 0.0)):
        wall[key] = max(wall.get(key, 0.0), n / dt)
        cpu[key] = max(cpu.get(key, 0.0), n / dc)
        steady[key] = max(steady.get(key, 0.0), n / max(dt - fixed[0], 1e-9))
        steady_cpu[key] = max(steady_cpu.get(key, 0.0), n / max(dc - fixed[1], 1e-9))

    decode_floor(paths[:1], args.size)  # warm the page cache and the codec
    for _ in range(args.repeats):
        keep("floor", *decode_floor(paths, args.size))
        keep("old floor", *decode_floor(paths, args.size, old=True))
        keep("our floor", *decode_floor(paths, args.size, flags=SHRINK_FLAGS))
        m, dt = our_build(source, out / "new", 1, pairs, args.size)
        keep("build", m.totals.frames, dt, our_build.cpu_s, startup)
        with old_resize():
            m_old, dt = our_build(source, out / "old", 1, pairs, args.size)
        keep("old build", m_old.totals.frames, dt, our_build.cpu_s, startup)
    new_db, old_db = resize_psnr(paths, args.size)
    names = {
        "floor": "(a) decode floor: PyAV + libswscale AREA to 256",
        "our floor": "(a'') floor at one-step area+full_chroma+accurate_rnd",
        "old floor": "(a') old floor: PyAV + full-size RGB + cv2 INTER_AREA",
        "old build": "(c) build, 1 worker, old resize (cv2 on full-size RGB)",
        "build": "(c) build, 1 worker, decoder-side scaling",
    }
    dbs = {"floor": None, "our floor": None, "old floor": old_db, "old build": old_db, "build": new_db}
    f = "floor"
    return [(name, names[k], wall[k], wall[k] / wall[f], cpu[k] / cpu[f], steady[k] / wall[f],
             steady_cpu[k] / cpu[f], dbs[k]) for k in names]


def print_rows(rows: list[tuple]) -> None:
    print(f"{'set':<9} {'':<56} {'frames/s':>9} {'x (a)':>7} {'x (a) CPU':>10} "
          f"{'steady x (a)':>13} {'steady CPU':>11} {'PSNR dB':>8}")
    for name, what, fr, ratio, cpu_ratio, st, st_cpu, db in rows:
        print(f"{name:<9} {what:<56} {fr:9.1f} {ratio:6.2f}x {cpu_ratio:9.2f}x {st:12.2f}x {st_cpu:10.2f}x "
              f"{'' if db is None else f'{db:8.2f}'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--videos", type=int, default=4)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--per-episode", type=int, default=16)
    ap.add_argument("--noise", type=int, default=12, help="texture noise amplitude (JPEG size)")
    ap.add_argument("--paper-pairs", type=int, default=30)
    ap.add_argument("--lerobot-pairs", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3, help="best of N for the floors, the start-up and 1-worker builds")
    ap.add_argument("--sets", nargs="*", default=["textured", "lowtex", "droid"])
    ap.add_argument("--no-lerobot", action="store_true", help="skip the LeRobotDataset rows")
    ap.add_argument("--builds-only", action="store_true", help="stop after the per-set build table")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # LeRobotDataset reads the local copy only

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"generating {args.videos} x {args.frames} frames of {args.height}p H.264 per set ...", flush=True)
        paths = make_videos(tmp / "videos", args.videos, args.frames, args.height, args.noise)
        sets = {"textured": (tmp / "videos", paths)}
        if "lowtex" in args.sets:
            sets["lowtex"] = (tmp / "lowtex", make_lowtex_videos(tmp / "lowtex", args.videos, args.frames, args.height))
        if "droid" in args.sets:
            sets["droid"] = droid_set(tmp / "droid", args.frames)
        startup = startup_seconds(tmp / "startup", args.repeats)
        rows = []
        for name in args.sets:
            rows += run_set(name, *sets[name], tmp / f"build-{name}", args, startup)
        print(f"\n1-worker builds against their decode floor, {args.size}px JPEG q90, {cores} cores, "
              f"{args.videos} x {args.frames} frames per set; PSNR of the stored-size RGB against a float reference")
        print(f"per-build start-up (a 1-worker build of one 8-frame 64x36 clip): {startup[0]:.2f} s wall, "
              f"{startup[1]:.2f} s CPU; 'steady' ratios are with it subtracted; load average now "
              f"{os.getloadavg()[0]:.1f} on {cores} cores")
        print_rows(rows)
        if args.builds_only:
            return

        if "textured" in args.sets:
            fa = next(r[2] for r in rows if r[0] == "textured" and r[1].startswith("(a)"))
        else:
            n_a, t_a, _ = decode_floor(paths, args.size)
            fa = n_a / t_a
        n_b, t_b = paper_loader(paths, args.paper_pairs, args.size)
        pb = n_b / t_b
        more = [("(b) paper loader: reopen + seek per pair", pb * 2, pb, (pb * 2) / fa, 1.0)]
        results = {}
        for w in sorted({1, cores}):
            m, dt = our_build(tmp / "videos", tmp / f"ds{w}", w, {"per_episode": args.per_episode}, args.size)
            results[w] = (m, dt)
            fr, pr = m.totals.frames / dt, m.totals.pairs / dt
            more.append((f"(c) build, {args.per_episode} pairs/episode, {w} worker{'s' if w > 1 else ''}", fr, pr, fr / fa, pr / pb))
        # Dense pairs: every frame an anchor (stride 1). Frames are stored once either way, so
        # this is the same work as above with a longer pair index.
        m, dt = our_build(tmp / "videos", tmp / "dense", cores, {"stride": 1}, args.size)
        fr, pr = m.totals.frames / dt, m.totals.pairs / dt
        more.append((f"(c) build, dense (stride 1), {cores} workers", fr, pr, fr / fa, pr / pb))

        jpeg_kb = results[1][0].totals.bytes / results[1][0].totals.frames / 1024
        print(f"\ntextured set: {args.videos} videos, {results[1][0].totals.frames} frames of {args.height}p -> "
              f"{args.size}px JPEG (~{jpeg_kb:.0f} KB), {args.per_episode} pairs/episode, {cores} cores")
        print(f"{'':<46} {'frames/s':>9} {'pairs/s':>9} {'frames x (a)':>13} {'pairs x (b)':>12}")
        for name, fr, pr, rf, rp in more:
            prs = f"{pr:9.1f}" if pr is not None else f"{'':>9}"
            rps = f"{rp:11.1f}x" if rp is not None else f"{'':>12}"
            print(f"{name:<46} {fr:9.1f} {prs} {rf:12.2f}x {rps}")
        one = results[1]
        for w, (m, _) in results.items():
            assert m.model_dump() == one[0].model_dump(), "worker count changed the output"
        print("output identical across worker counts: yes")

        n_l, t_l, bare = our_loader(tmp / "ds1", epochs=20)
        ours = n_l / t_l
        print(f"\n(d) PairDataset random mode, 1 process: {ours:,.0f} pairs/s = {ours / pb:,.0f}x (b) "
              f"({bare:,.0f} pairs/s for a bare 2x JPEG decode of the same shards: {ours / bare:.2f}x)")
        if not args.no_lerobot:
            to_lerobot(paths, tmp / "lerobot", args.size)
            for backend in ("torchcodec", "pyav"):
                try:
                    n, dt = lerobot_loader(tmp / "lerobot", backend, args.lerobot_pairs)
                except Exception as exc:  # a backend missing here is reported, not fatal
                    print(f"(d) LeRobotDataset ({backend}): not measured: {type(exc).__name__}: {exc}")
                    continue
                print(f"(d) LeRobotDataset v3 ({backend}, delta_timestamps [0, 1.5 s]), same clips at {args.size}px, "
                      f"1 process: {n / dt:,.0f} pairs/s; PairDataset is {ours / (n / dt):.1f}x that")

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
