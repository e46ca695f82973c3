"""The training loop, nanoGPT style: one linear function, read top to bottom.

    uniskill-data train skills MANIFEST --out RUN [--config FILE] [--set KEY=VALUE] [--max-steps N]

RUN holds config.yaml (the resolved config), metrics.jsonl, checkpoints/ and samples/. Running
the same command again resumes exactly: model, optimiser, scheduler, step, RNG and loader
position all come from the latest checkpoint.
"""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import torch

from uniskill_training import checkpoint
from uniskill_training.config import TrainConfig, config_diff, dump_config, load_config, read_yaml
from uniskill_training.errors import TrainError

log = logging.getLogger("uniskill_training")

# Keys a resumed run may change: how long it trains and how it reports, never what it trains.
RESUMABLE_KEYS = {"max_steps", "device", "log_every", "ckpt_every", "keep_checkpoints", "sample_every",
                  "sample_pairs", "data.num_workers"}


def resolve_run_config(run: Path, config: str | None, overrides: list[str], max_steps: int | None,
                       device: str | None) -> TrainConfig:
    """The config file (or RUN's saved one, when resuming without --config) + --set + flags. A
    resume that would change what is trained is refused, naming the keys."""
    saved_path = run / "config.yaml"
    saved = load_config(read_yaml(saved_path), where=str(saved_path)) if saved_path.exists() else None
    if config is None and saved is None:
        config = "skills_paper"
    base = read_yaml(config) if config is not None else saved.model_dump(mode="json")
    flags = list(overrides)
    if max_steps is not None:
        flags.append(f"max_steps={max_steps}")
    if device is not None:
        flags.append(f"device={device}")
    cfg = load_config(base, flags, where=str(config or saved_path))
    if saved is not None:
        changed = [k for k in config_diff(saved, cfg) if k not in RESUMABLE_KEYS]
        if changed:
            raise TrainError(f"{run} was trained with another config ({', '.join(changed)} differ); "
                             "resume with the same config, or train into a new --out")
    return cfg


def pick_device(name: str) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainError("device=cuda but torch sees no CUDA device; use --device cpu or auto")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    return torch.device(name)


def _distributed() -> tuple[int, int]:
    """torchrun sets WORLD_SIZE/RANK/LOCAL_RANK: one process per GPU (gloo on CPU)."""
    world = int(os.environ.get("WORLD_SIZE", 1))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return int(os.environ.get("RANK", 0)), world


def train(manifest: str | Path, run: str | Path, *, config: str | None = None, overrides: list[str] = (),
          max_steps: int | None = None, device: str | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from uniskill_training.data import PairStream, check_manifest, latents_plan
    from uniskill_training.model import SkillModel
    from uniskill_training.samples import write_grid
    from uniskill_training.weights import check_weights

    run = Path(run)
    # -- config, checks: everything that can fail does so before anything heavy is built -------
    cfg = resolve_run_config(run, config, list(overrides), max_steps, device)
    check_weights(cfg)
    built = check_manifest(manifest, cfg)
    rank, world = _distributed()
    dev = pick_device(cfg.device)
    if dev.type == "cuda" and world > 1:
        dev = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
        torch.cuda.set_device(dev)
    master = rank == 0

    # -- model, optimiser, scheduler, RNG, data ------------------------------------------------
    torch.manual_seed(cfg.seed)
    model = SkillModel(cfg).to(dev)
    params = [p for p in model.parameters() if p.requires_grad]  # the frozen VAE is not trained
    o = cfg.optim
    opt = torch.optim.AdamW(params, lr=o.lr, betas=o.betas, weight_decay=o.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: min(1.0, (s + 1) / (o.warmup_steps + 1)))
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)  # timesteps, noise, CFG dropout
    use_latents, why = latents_plan(built, model.fsd, cfg)
    if why and rank == 0:
        (log.info if use_latents else log.warning)("%s: %s", manifest, why)  # once, at start
    stream = PairStream(manifest, cfg, latents=use_latents)
    step = 0

    # -- resume --------------------------------------------------------------------------------
    last = checkpoint.latest(run)
    if last is not None:
        state = checkpoint.load(last)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        ranks = state["ranks"]
        if len(ranks) != world:
            raise TrainError(f"{last} was saved by {len(ranks)} rank(s); resume it with the same number of "
                             f"processes, not {world} (each rank's loader and RNG are in it)")
        mine = ranks[rank]
        gen.set_state(mine["generator"])
        torch.set_rng_state(mine["torch_rng"])
        stream.load_state_dict(mine["loader"])
        step = int(state["step"])
    if master:
        run.mkdir(parents=True, exist_ok=True)
        (run / "config.yaml").write_text(dump_config(cfg))
        _truncate_metrics(run / "metrics.jsonl", step)  # rows after the checkpoint are redone
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)
    core = model.module if world > 1 else model
    bf16 = cfg.bf16 and dev.type == "cuda"

    def save() -> None:
        # every rank's own place: its generator, torch RNG and loader position
        ranks = [{"generator": gen.get_state(), "torch_rng": torch.get_rng_state(), "loader": stream.state_dict()}]
        if world > 1:
            mine, ranks = ranks[0], [None] * world
            torch.distributed.all_gather_object(ranks, mine)
        if master:
            checkpoint.save(run, step, {
                "step": step, "config": dump_config(cfg), "model": core.state_dict(), "optimizer": opt.state_dict(),
                "scheduler": sched.state_dict(), "ranks": ranks,
            }, cfg.keep_checkpoints)

    # -- the loop ------------------------------------------------------------------------------
    bar = tqdm(total=cfg.max_steps, initial=step, disable=not (progress and master), unit="step", dynamic_ncols=True)
    batches = iter(stream)
    losses, wait, busy, pairs = [], 0.0, 0.0, 0
    model.train()
    while step < cfg.max_steps:
        t0 = time.perf_counter()
        batch = next(batches)  # the time spent here is time the trainer waits for the loader
        t1 = time.perf_counter()
        batch = {k: v.to(dev, non_blocking=True) for k, v in batch.items()}
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=bf16):
            loss = model(batch, gen)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if o.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, o.grad_clip)
        opt.step()
        sched.step()
        step += 1
        losses.append(loss.item())  # .item() syncs the GPU, so the step time below is real
        t2 = time.perf_counter()
        wait, busy, pairs = wait + (t1 - t0), busy + (t2 - t0), pairs + len(batch["frame_t"])
        bar.update(1)

        if master and (step % cfg.log_every == 0 or step == cfg.max_steps):
            row = {"step": step, "epoch": stream.epoch, "loss": sum(losses) / len(losses),
                   "lr": sched.get_last_lr()[0], "pairs_per_s": pairs * world / busy, "data_wait": wait / busy}
            with open(run / "metrics.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix(loss=f"{row['loss']:.4f}", wait=f"{row['data_wait']:.0%}")
            losses, wait, busy, pairs = [], 0.0, 0.0, 0
        if master and cfg.sample_every and step % cfg.sample_every == 0:
            core.eval()
            n = cfg.sample_pairs
            few = {k: v[:n] for k, v in batch.items()}
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=bf16):
                pred = core.predict(few, torch.Generator().manual_seed(cfg.seed + step))
            write_grid(run / "samples" / f"step-{step}.png", few["frame_t"], pred, few["frame_tk"])
            core.train()
        if step % cfg.ckpt_every == 0 or step == cfg.max_steps:
            save()
    bar.close()
    if world > 1:
        torch.distributed.barrier()
    return {"run": str(run), "step": step, "checkpoint": str(checkpoint.latest(run))}


def _truncate_metrics(path: Path, step: int) -> None:
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines() if line.strip() and json.loads(line)["step"] <= step]
    path.write_text("".join(r + "\n" for r in rows))
