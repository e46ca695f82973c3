"""Skill-trainer throughput: can the loader keep up with the trainer? All measured in this one
run, on the same built dataset, at the same config (default skills_tiny, random init, CPU):

    (a) loader     pairs/s out of PairDataset(mode="random") through the trainer's own
                   StatefulDataLoader + collate (decode, resize to image_size), no model
    (b) trainer    pairs/s the training step consumes on a batch already in memory (forward,
                   backward, AdamW), no loader
    (c) the loop   `train()` end to end: pairs/s and the data-wait fraction (time blocked on the
                   loader / step time), from its metrics.jsonl

    (d) latents    FSD in latent space (``fsd.space=latent``, the paper's): training steps/s on one
                   batch with the latents the dataset stores (``latents:``, built with the trainer's
                   own VAE) against the same step encoding I_t and I_t+k with the VAE on the fly;
                   the two interleaved step by step, ratio = stored / on the fly

(b), (c) and (d) are medians over steps (bursts of other load on a shared machine skew a mean).

headroom = (a) / (b): above 1 the loader outruns the trainer and (c)'s data wait stays near 0.

Usage: .venv/bin/python bench/train_throughput.py [--steps 10] [--workers 1] [--clips 8]
           [--config skills_tiny] [--set KEY=VALUE ...] [--no-latents | --only-latents]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "training"))


def build(root: Path, clips: int, size: int, latents: dict | None = None, name: str = "ds") -> Path:
    from tests.fixtures.videos import write_video
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline

    for i in range(clips):  # 4-6 s at 15 fps, 160 x 120: small robot-camera-like clips
        if not (root / "in" / f"clip{i:02d}.mp4").exists():
            write_video(root / "in" / f"clip{i:02d}.mp4", 60 + 5 * i, fps=15, size=(120, 160))
    data = {"sources": [{"kind": "video_folder", "path": str(root / "in"), "embodiment": "human"}],
            "pairs": {"per_episode": 16}, "frames": {"size": size}, "shards": {"max_bytes": 200_000}}
    if latents is not None:
        data["latents"] = latents
    run_build(load_pipeline(data=data), root / name, workers=1, progress=False, depth_cache=root / "cache")
    return root / name


def latents_ratio(tmp: Path, args, sets: list[str]) -> tuple[float, float]:
    """(d): steps/s with stored latents and with on-the-fly encoding, same batch, interleaved."""
    import torch

    from uniskill_training.config import load_config, read_yaml
    from uniskill_training.data import PairStream, latents_plan
    from uniskill_training.model import SkillModel

    cfg = load_config(read_yaml(args.config), [*sets, "fsd.space=latent"])
    torch.manual_seed(cfg.seed)
    model = SkillModel(cfg).train()
    model.fsd.vae.save_pretrained(tmp / "vae")  # the trainer's own VAE: its latents are usable
    ds = build(tmp, args.clips, cfg.data.image_size, name="ds-latents", latents={
        "model": str(tmp / "vae"), "resolution": cfg.data.image_size, "device": "cpu"})
    from uniskill_data.shards.manifest import load_manifest

    use, why = latents_plan(load_manifest(ds)[0], model.fsd, cfg)
    assert use, why
    stored = next(iter(PairStream(ds, cfg, latents=True)))
    fly = {k: v for k, v in stored.items() if not k.startswith("latent_")}
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.optim.lr)
    gen = torch.Generator().manual_seed(0)

    def step(batch):
        t0 = time.perf_counter()
        loss = model(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        return time.perf_counter() - t0

    step(stored), step(fly)  # warm-up
    t_stored, t_fly = [], []
    for i in range(args.steps):
        t_stored.append(step(stored))
        t_fly.append(step(fly))
        print(f"    step {i + 1}: {t_stored[-1]:.3f} s with stored latents, {t_fly[-1]:.3f} s on the fly", flush=True)
    return 1 / statistics.median(t_stored), 1 / statistics.median(t_fly)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--clips", type=int, default=8)
    ap.add_argument("--config", default="skills_tiny")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--no-latents", action="store_true", help="skip (d)")
    ap.add_argument("--only-latents", action="store_true", help="run (d) only")
    args = ap.parse_args()

    import torch

    from uniskill_training.config import load_config, read_yaml
    from uniskill_training.data import PairStream
    from uniskill_training.loop import train
    from uniskill_training.model import SkillModel

    sets = ["init=random", "isd.depth=false", f"data.num_workers={args.workers}", "sample_every=0",
            "log_every=1", f"ckpt_every={10**9}", *args.overrides]
    cfg = load_config(read_yaml(args.config), sets)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.only_latents:
            s, f = latents_ratio(tmp, args, sets)
            print(f"(d) latents   {s:8.2f} steps/s with stored latents, {f:.2f} steps/s encoding on the fly: "
                  f"ratio {s / f:.2f}x")
            return
        ds = build(tmp, args.clips, cfg.data.image_size)
        bs = cfg.data.batch_size
        print(f"config {args.config} {' '.join(args.overrides)}: image {cfg.data.image_size}, batch {bs}, "
              f"workers {args.workers}, torch threads {torch.get_num_threads()}")

        # (a) the loader alone
        stream = iter(PairStream(ds, cfg))
        next(stream)  # start-up (worker start, first shard open) is not throughput
        n = max(args.steps * 20, 100)  # well past the batches prefetched during start-up
        t0 = time.perf_counter()
        for _ in range(n):
            batch = next(stream)
        loader_ps = n * bs / (time.perf_counter() - t0)
        del stream

        # (b) the training step alone, on the last batch, in memory
        torch.manual_seed(0)
        model = SkillModel(cfg).train()
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.optim.lr)
        gen = torch.Generator().manual_seed(0)

        def step():
            loss = model(batch, gen)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        step()  # warm-up
        times = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        trainer_ps = bs / statistics.median(times)  # the median: other load on a shared machine comes in bursts
        del model, opt

        # (c) the loop end to end
        train(ds, tmp / "run", config=args.config, overrides=sets, max_steps=args.steps + 1, progress=False)
        rows = [json.loads(x) for x in (tmp / "run" / "metrics.jsonl").read_text().splitlines()][1:]  # warm-up off
        loop_ps = statistics.median(r["pairs_per_s"] for r in rows)
        wait = sum(r["data_wait"] for r in rows) / len(rows)
        ratio = None if args.no_latents else latents_ratio(tmp, args, sets)

    print(f"(a) loader    {loader_ps:8.1f} pairs/s")
    print(f"(b) trainer   {trainer_ps:8.1f} pairs/s   headroom (a)/(b) = {loader_ps / trainer_ps:.1f}x")
    print(f"(c) the loop  {loop_ps:8.1f} pairs/s   data wait {wait:.1%} of step time")
    if ratio is not None:
        s, f = ratio
        print(f"(d) latents   {s:8.2f} steps/s with stored latents, {f:.2f} steps/s encoding on the fly: "
              f"ratio {s / f:.2f}x")


if __name__ == "__main__":
    main()
