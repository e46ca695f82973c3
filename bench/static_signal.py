"""The static filter's signal, measured: mean absolute difference (MAD) of 16x16 grey thumbnails
against Farneback optical-flow magnitude on the 32x32 grey thumbnails, on the same pairs.

Moving pairs: every pair 1-2 s apart (up to --pairs per clip, evenly spread) of the real clips
in ../shared/data and of the curation fixture's panning clip. Static pairs: the fixture's still
clip (one frame plus sensor noise), and each real clip's frames against themselves with sensor
noise (sigma 2 grey levels) and a JPEG re-encode at quality 75: a still camera on an idle scene.
Frames go through the build's path first (resized to 256x256, JPEG, the filters' 1/8-scale
decode). Prints per signal: the separation (AUC, the 1st percentile of moving over the 99th of
static), and the cost per pair against MAD's, measured in this process on the same pairs.

    .venv/bin/python bench/static_signal.py [--pairs 400]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from uniskill_data.stages.filters import signals  # noqa: E402
from uniskill_data.stages.filters.static import pair_motion  # noqa: E402
from uniskill_data.stages.transforms import FrameTransform, encode_frame  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
CLIPS = ["video/uniskill_prompt_human_pull_tissue.mp4", "video/uniskill_prompt_robot_pull_tissue.mp4",
         "ssv2/ssv2_121896_with_sam_masks_vp8.webm",
         "lerobot/lerobot_v21_unitree_g1_ep29/videos/chunk-000/observation.images.cam_high/episode_000029.mp4"]
SIZE = 256


def decode(path: Path) -> tuple[list[np.ndarray], np.ndarray]:
    import av

    frames, ts = [], []
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        for f in c.decode(s):
            frames.append(f.to_ndarray(format="rgb24"))
            ts.append(float(f.pts * s.time_base))
    return frames, np.asarray(ts) - ts[0]


def stored(frames: list[np.ndarray]) -> list[bytes]:
    tr = FrameTransform(SIZE, "squash")
    return [encode_frame(tr(f), "jpg", 95) for f in frames]


def grey_thumbs(blobs: list[bytes]) -> np.ndarray:
    return signals.grey(signals.thumbnails(blobs, SIZE))


def pairs_1_2s(ts: np.ndarray, limit: int) -> np.ndarray:
    t, j = np.meshgrid(np.arange(len(ts)), np.arange(len(ts)), indexing="ij")
    ok = (ts[j] - ts[t] >= 1 - 1e-6) & (ts[j] - ts[t] <= 2 + 1e-6)
    p = np.stack([t[ok], j[ok]], 1)
    return p[np.linspace(0, len(p) - 1, min(limit, len(p))).round().astype(int)] if len(p) else p


def still_copy(blob: bytes, rng) -> bytes:
    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
    noisy = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    return cv2.imencode(".jpg", noisy, [cv2.IMWRITE_JPEG_QUALITY, 75])[1].tobytes()


def mad(grey_a: np.ndarray, grey_b: np.ndarray) -> np.ndarray:
    a, b = signals.motion_thumbs(grey_a), signals.motion_thumbs(grey_b)
    both = np.concatenate([a, b])
    return pair_motion(both, np.arange(len(a)), np.arange(len(a)) + len(a))


def flow(grey_a: np.ndarray, grey_b: np.ndarray) -> np.ndarray:
    out = np.empty(len(grey_a))
    for i, (a, b) in enumerate(zip(grey_a, grey_b)):
        f = cv2.calcOpticalFlowFarneback(np.rint(a).astype(np.uint8), np.rint(b).astype(np.uint8), None,
                                         0.5, 2, 9, 3, 5, 1.1, 0)
        out[i] = float(np.hypot(f[..., 0], f[..., 1]).mean())
    return out


def auc(static: np.ndarray, moving: np.ndarray) -> float:
    """P(moving score > static score), ties half: 1.0 is a perfect split."""
    s = np.sort(static)
    below = np.searchsorted(s, moving, side="left")
    ties = np.searchsorted(s, moving, side="right") - below
    return float((below + 0.5 * ties).sum() / (len(s) * len(moving)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=400, help="moving pairs per clip (evenly spread)")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    moving_a, moving_b, static_a, static_b, rows = [], [], [], [], []
    for rel in CLIPS:
        path = SHARED / rel
        if not path.exists():
            print(f"missing {path}: skipped")
            continue
        frames, ts = decode(path)
        blobs = stored(frames)
        g = grey_thumbs(blobs)
        p = pairs_1_2s(ts, args.pairs)
        moving_a.append(g[p[:, 0]]), moving_b.append(g[p[:, 1]])
        idx = np.linspace(0, len(blobs) - 1, min(100, len(blobs))).round().astype(int)
        static_a.append(g[idx]), static_b.append(grey_thumbs([still_copy(blobs[i], rng) for i in idx]))
        rows.append((Path(rel).name, len(p), len(idx)))
    sys.path.insert(0, str(ROOT))
    from tests.fixtures.curation import write_clips

    with tempfile.TemporaryDirectory() as tmp:
        paths = write_clips(Path(tmp))
        for name, into_a, into_b in (("moving", moving_a, moving_b), ("static", static_a, static_b)):
            frames, ts = decode(paths[name])
            g = grey_thumbs(stored(frames))
            p = pairs_1_2s(ts, args.pairs)
            into_a.append(g[p[:, 0]]), into_b.append(g[p[:, 1]])
            rows.append((f"fixture {name}", len(p) if name == "moving" else 0, len(p) if name == "static" else 0))
    ma, mb, sa, sb = (np.concatenate(x) for x in (moving_a, moving_b, static_a, static_b))
    for name, n_moving, n_static in rows:
        print(f"  {name}: {n_moving} moving, {n_static} static pairs")
    results = {}
    for label, fn in (("MAD 16x16", mad), ("Farneback 32x32", flow)):
        fn(ma[:8], mb[:8])  # warm-up
        t0 = time.perf_counter()
        m = fn(ma, mb)
        dt = (time.perf_counter() - t0) / len(ma)
        s = fn(sa, sb)
        results[label] = (m, s, dt)
    base = results["MAD 16x16"][2]
    print(f"\n{len(ma)} moving and {len(sa)} static pairs")
    print("| signal | static p99 | moving p1 | moving p1 / static p99 | AUC | cost per pair | vs MAD |")
    print("|---|---|---|---|---|---|---|")
    for label, (m, s, dt) in results.items():
        p99, p1 = np.percentile(s, 99), np.percentile(m, 1)
        print(f"| {label} | {p99:.3f} | {p1:.3f} | {p1 / p99:.1f}x | {auc(s, m):.4f} | {dt * 1e6:.1f} us | {dt / base:.0f}x |")


if __name__ == "__main__":
    main()
