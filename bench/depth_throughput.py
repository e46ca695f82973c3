"""Depth stage throughput against its baselines, all measured in this one run on the same frames.

    (a) bare forward   `model(pixel_values)` on pre-made inputs, same batch and resolution
    (b) stage, cold    DepthStage.process over episodes of JPEG frames: decode, hash, cache
                       lookup, preprocess, forward, resize, normalise, PNG, cache write
    (c) stage, warm    the same samples again with the same cache dir (no forward pass)
    (d) memory         resident memory one loaded model adds to a process, and the peak in (b)

The checkpoint is a random-init model with the real Depth-Anything-V2-Small architecture
(DINOv2 ViT-S/14: hidden 384, 12 layers, 6 heads, out_indices 3/6/9/12; DPT neck 48/96/192/384,
fusion 64, head 32): 24.8M parameters, the same compute as the released weights, which this
machine cannot download. It is saved and loaded through the same code path as real weights.

Usage: .venv/bin/python bench/depth_throughput.py [--resolutions 252 518] [--batch 4] [--batches 2] [--rounds 3]
       (GPU row: --resolutions 518 --batch 32 --batches 10 --device cuda --precision fp16)
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

# depth-anything/Depth-Anything-V2-Small-hf preprocessor_config.json
REAL_PROCESSOR = {
    "do_normalize": True, "do_pad": False, "do_rescale": True, "do_resize": True, "ensure_multiple_of": 14,
    "image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225], "keep_aspect_ratio": True,
    "resample": 3, "rescale_factor": 0.00392156862745098, "size": {"height": 518, "width": 518},
}


def save_real_architecture(directory: Path) -> Path:
    import torch
    from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, DPTImageProcessor

    backbone = Dinov2Config(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536,
                            image_size=518, patch_size=14, out_indices=[3, 6, 9, 12], reshape_hidden_states=False)
    config = DepthAnythingConfig(backbone_config=backbone, reassemble_hidden_size=384,
                                 neck_hidden_sizes=[48, 96, 192, 384], reassemble_factors=[4, 2, 1, 0.5],
                                 fusion_hidden_size=64, head_hidden_size=32)
    torch.manual_seed(0)
    model = DepthAnythingForDepthEstimation(config)
    model.save_pretrained(directory)
    DPTImageProcessor(**REAL_PROCESSOR).save_pretrained(directory)
    return directory


MEMORY_CHILD = """
import json, resource, sys
import numpy as np
sys.path.insert(0, sys.argv[1])

def rss_mib():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) / 1024 for line in f if line.startswith("VmRSS:"))

import torch, transformers, torchvision  # noqa: F401  (imports are not the model's memory)
from uniskill_data.stages.depth import DepthConfig, load_depth_model
before = rss_mib()
model = load_depth_model(DepthConfig(model=sys.argv[2], resolution=int(sys.argv[3]), device=sys.argv[5],
                                     precision=sys.argv[6]))
loaded = rss_mib()
frames = [np.zeros((256, 256, 3), np.uint8)] * int(sys.argv[4])
model.forward(model.preprocess(frames))
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({"model_mib": loaded - before, "peak_mib": peak, "base_mib": before}))
"""


def measure_memory(ckpt: Path, res: int, batch: int, device: str, precision: str) -> dict:
    """In a fresh process: what loading one model adds, and the peak through one batch."""
    import json
    import subprocess

    repo = str(Path(__file__).resolve().parent.parent)
    out = subprocess.run([sys.executable, "-c", MEMORY_CHILD, repo, str(ckpt), str(res), str(batch), device,
                          precision], capture_output=True, text=True, check=True, cwd=repo)
    return json.loads(out.stdout.strip().splitlines()[-1])


def make_samples(n_frames: int, per_episode: int, size: int, seed: int):
    """Unique textured 256x256 JPEG frames in episodes of ``per_episode`` (batches cross episodes)."""
    from uniskill_data.shards.sample import EpisodeSample
    from uniskill_data.stages.transforms import encode_frame

    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size]
    frames = []
    for i in range(n_frames):
        base = np.stack([x * (1 + i % 3), y * (1 + i % 5), (x + y) // 2 + 7 * i], axis=-1) % 256
        frames.append(encode_frame((base + rng.integers(0, 30, (size, size, 3))).clip(0, 255).astype(np.uint8)))
    return [
        EpisodeSample(key=f"ep{e:04d}", meta={"source": "bench"}, frames=frames[e * per_episode:(e + 1) * per_episode])
        for e in range((n_frames + per_episode - 1) // per_episode)
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[252, 518])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--batches", type=int, default=2, help="batches per measurement (518 uses max(1, N-1))")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best of each is reported")
    ap.add_argument("--size", type=int, default=256, help="stored frame size")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--threads", type=int, default=None, help="CPU threads (default: all cores, as the stage)")
    args = ap.parse_args()

    import torch

    from uniskill_data.stages.depth import DepthConfig, DepthStage, load_depth_model
    from uniskill_data.stages.transforms import decode_frame

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ckpt = save_real_architecture(tmp / "Depth-Anything-V2-Small-arch")
        rows = []
        for res in args.resolutions:
            n_batches = args.batches if res < 518 else max(1, args.batches - 1)
            cfg = DepthConfig(model=ckpt, resolution=res, batch_size=args.batch, device=args.device,
                              precision=args.precision, threads=args.threads)
            samples = make_samples(args.batch * n_batches, 3, args.size, seed=res)
            n = sum(s.num_frames for s in samples)
            model = load_depth_model(cfg)
            rgb = [decode_frame(f) for s in samples for f in s.frames]
            inputs = [model.preprocess(rgb[i:i + args.batch]) for i in range(0, n, args.batch)]
            sync = torch.cuda.synchronize if model.device.startswith("cuda") else (lambda: None)

            def bare() -> float:
                sync()
                t = time.perf_counter()
                with torch.inference_mode():
                    for pv in inputs:
                        model.module(pixel_values=pv).predicted_depth.float().cpu()
                sync()
                return time.perf_counter() - t

            forward_s = [0.0]
            timed_forward = model.forward

            def forward(pixel_values):  # the stage's own forward passes, timed
                sync()
                t = time.perf_counter()
                raw = timed_forward(pixel_values)
                sync()
                forward_s[0] += time.perf_counter() - t
                return raw

            model.forward = forward

            def cold(round_: int) -> tuple[float, list]:
                stage = DepthStage(cfg, tmp / f"cache-{res}-{round_}", model=model)  # fresh, empty cache
                forward_s[0] = 0.0
                t = time.perf_counter()
                out = list(stage.process(samples))
                elapsed = time.perf_counter() - t
                overhead_ms.append((elapsed - forward_s[0]) / n * 1e3)
                if stage.stats["computed"] != n:
                    raise SystemExit(f"cold run computed {stage.stats['computed']} of {n} frames")
                stage.close()
                return elapsed, [list(s.per_frame["depth.png"]) for s in out]

            bare()  # warm-up (allocator, kernels)
            # Interleaved rounds, best of each: the cores are shared, and the minimum is the
            # measurement least disturbed by other load.
            t_bare, t_cold, overhead_ms = [], [], []
            for r in range(args.rounds):
                t_bare.append(bare())
                elapsed, cold_depth = cold(r)
                t_cold.append(elapsed)
            t_warm = []
            for _ in range(args.rounds):
                warm = DepthStage(cfg, tmp / f"cache-{res}-0")  # no model given: loaded only on a miss
                t = time.perf_counter()
                again = list(warm.process(samples))
                t_warm.append(time.perf_counter() - t)
                warm.close()
                if warm.stats != {"frames": n, "computed": 0, "cache_hits": n} or warm.model is not None:
                    raise SystemExit(f"warm run was not warm: {warm.stats}")
            if [s.per_frame["depth.png"] for s in again] != cold_depth:
                raise SystemExit("warm depth differs from cold depth")
            mem = measure_memory(ckpt, res, args.batch, args.device, args.precision)
            b, c, w = min(t_bare), min(t_cold), min(t_warm)
            rows.append((res, n, n / b, n / c, n / w, c / w, min(overhead_ms), mem["model_mib"],
                         mem["peak_mib"] - mem["base_mib"], model.device, model.precision))
            del model, inputs

        print(f"\nDepth-Anything-V2-Small architecture (random init), batch {args.batch}, "
              f"{args.size}x{args.size} stored JPEG frames, torch {torch.__version__}, "
              f"{torch.get_num_threads()} threads, best of {args.rounds} interleaved rounds, "
              f"load average {os.getloadavg()[0]:.1f}")
        print("| resolution | device | frames | bare forward fps | stage cold fps | stage / bare | "
              "stage work outside forward | stage warm fps | cold / warm |")
        print("|---|---|---|---|---|---|---|---|---|")
        for res, n, bare_fps, cold_fps, warm_fps, speedup, overhead, *_, dev, prec in rows:
            print(f"| {res} | {dev} {prec} | {n} | {bare_fps:.2f} | {cold_fps:.2f} | {cold_fps / bare_fps:.2f}x | "
                  f"{overhead:.1f} ms/frame | {warm_fps:.0f} | {speedup:.0f}x |")
        for res, *_, rss_model, peak, _dev, _prec in rows:
            print(f"memory at {res}, batch {args.batch}: loading one model adds {rss_model:.0f} MiB resident to a "
                  f"process, and one batch takes it to {peak:.0f} MiB above the process's base (torch and "
                  "transformers imported); each worker that loaded its own model would pay this again")


if __name__ == "__main__":
    main()
