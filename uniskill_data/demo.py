"""``make demo``: build a small dataset end to end, validate it, write a Rerun recording, load
pairs in PyTorch, and say where everything went.

Uses ``pipelines/demo.yaml``: the real UniSkill prompt videos from ``../shared/data`` when that
folder is there, plus clips generated here on first run (so the demo works on any machine).
"""

from __future__ import annotations

import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
OUT = REPO / "demo_out"


def _scene(i: int, n: int, h: int, w: int, seed: int) -> np.ndarray:
    """A textured table with a 'gripper' disc moving an 'object' square: cheap but not flat."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    base = (96 + 40 * np.sin(xx / 9.0 + seed) * np.cos(yy / 13.0)).astype(np.uint8)
    img = np.stack([base, base // 2 + 60, 200 - base // 2], axis=-1)
    s = i / max(n - 1, 1)
    cx, cy = int(w * (0.15 + 0.7 * s)), int(h * (0.3 + 0.3 * np.sin(np.pi * s)))
    img[(yy - cy) ** 2 + (xx - cx) ** 2 < (h // 10) ** 2] = (230, 80, 40)
    ox = int(w * 0.5) if s < 0.5 else cx
    img[int(h * 0.65) : int(h * 0.65) + h // 8, ox : ox + h // 8] = rng.integers(0, 255, 3)
    return img


def generate_clips(directory: Path) -> list[Path]:
    """Three short H.264 clips: 30000/1001 fps, 12 fps, and variable frame rate."""
    import av

    specs = [
        ("ntsc_29.97fps.mp4", Fraction(30000, 1001), 120, None),
        ("ssv2_like_12fps.mp4", Fraction(12), 48, None),
        ("phone_vfr.mp4", Fraction(30), 90, [sum(1 / 30 * (1.6 if k % 7 == 0 else 1.0) for k in range(i)) for i in range(90)]),
    ]
    paths = []
    for seed, (name, fps, n, times) in enumerate(specs):
        path = directory / name
        paths.append(path)
        if path.exists():
            continue
        directory.mkdir(parents=True, exist_ok=True)
        tb = Fraction(1, 90000)
        tmp = path.with_suffix(".tmp.mp4")
        with av.open(str(tmp), "w") as out:
            st = out.add_stream("libx264", rate=fps)
            st.width, st.height, st.pix_fmt, st.time_base = 320, 240, "yuv420p", tb
            st.codec_context.time_base = tb
            st.options = {"preset": "veryfast", "crf": "20"}
            for i in range(n):
                fr = av.VideoFrame.from_ndarray(_scene(i, n, 240, 320, seed), format="rgb24")
                fr.pts = int(round((times[i] if times else i / fps) / tb))
                fr.time_base = tb
                for pkt in st.encode(fr):
                    out.mux(pkt)
            for pkt in st.encode():
                out.mux(pkt)
        tmp.rename(path)
    return paths


def main() -> int:
    from torch.utils.data import DataLoader

    from uniskill_data import PairDataset
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.stats import plot_stats
    from uniskill_data.summary import summarize
    from uniskill_data.validate import validate_dataset
    from uniskill_data.viz.rerun_export import export

    t0 = time.perf_counter()
    pipeline = REPO / "pipelines" / "demo.yaml"
    generate_clips(OUT / "generated")
    import yaml

    data = yaml.safe_load(pipeline.read_text())
    kept = []
    for src in data["sources"]:
        path = (pipeline.parent / src["path"]).resolve()
        if path.exists():
            kept.append(src)
        else:
            print(f"note: {path} is not here; building without source {src['name']!r}")
    data["sources"] = kept
    for src in data["sources"]:
        src["path"] = str((pipeline.parent / src["path"]).resolve())
    cfg = load_pipeline(data=data)

    dataset = OUT / "dataset"
    print(f"[1/5] build   {pipeline.relative_to(REPO)} -> {dataset}")
    run_build(cfg, dataset, overwrite=True, progress=True)
    manifest, _ = load_manifest(dataset)
    print(summarize(manifest, dataset))

    print("[2/5] validate")
    res = validate_dataset(dataset)
    if not res.ok:
        print("\n".join(res.problems), file=sys.stderr)
        return 1
    print(f"      ok: {res.shards} shards, {res.episodes} episodes, {res.frames} frames decode, checksums match")

    rrd = OUT / "demo.rrd"
    print(f"[3/5] inspect -> {rrd}")
    counts = export(dataset, rrd)
    print(f"      logged {counts['episodes']} episodes, {counts['pairs']} pairs (open with: .venv/bin/rerun {rrd})")

    plot = plot_stats(manifest.sources, OUT / "stats.png")
    print(f"[4/5] stats   -> {plot}")

    print("[5/5] load    PairDataset(mode='random') through a DataLoader")
    loader = DataLoader(PairDataset(dataset, mode="random", seed=0), batch_size=8, num_workers=2)
    batch = next(iter(loader))
    print(
        f"      batch: frame_t {tuple(batch['frame_t'].shape)} {batch['frame_t'].dtype}, "
        f"k_seconds {[round(float(k), 2) for k in batch['k_seconds']]}"
    )
    print(f"      sources in batch: {sorted(set(batch['source']))}")
    print(f"\ndone in {time.perf_counter() - t0:.1f} s. Everything is under {OUT}:")
    print(f"  dataset    {dataset}  (manifest.json + shards/)")
    print(f"  recording  {rrd}")
    print(f"  plot       {plot}")
    print(f"  clips      {OUT / 'generated'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
