"""The policy's training loop (nanoGPT style, one function read top to bottom).

    uniskill-data train policy --demos DIR [DIR ...] --skills RUN --out POLICY [--conditioning skill|goal]
        [--config FILE] [--set KEY=VALUE] [--max-steps N]

POLICY holds config.yaml, metrics.jsonl and checkpoints/. Each checkpoint is self-contained: the
policy, the frozen ISD it conditions on, the normalisation statistics, the demos' robosuite
environment (for eval) and the loop's place. Running the command again resumes exactly.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import torch
import yaml

from uniskill_training import checkpoint
from uniskill_training.config import _diff, read_yaml
from uniskill_training.errors import TrainError
from uniskill_training.loop import _truncate_metrics
from uniskill_training.policy.config import PolicyConfig, load_policy_config

log = logging.getLogger(__name__)
RESUMABLE_KEYS = {"max_steps", "device", "log_every", "ckpt_every", "keep_checkpoints", "num_workers"}


def resolve_policy_config(out: Path, config: str | None, overrides: list[str], max_steps: int | None,
                          device: str | None, conditioning: str | None) -> PolicyConfig:
    saved_path = out / "config.yaml"
    saved = load_policy_config(read_yaml(saved_path), where=str(saved_path)) if saved_path.exists() else None
    base = read_yaml(config or "policy_paper") if (config or saved is None) else saved.model_dump(mode="json")
    flags = list(overrides)
    for key, value in (("max_steps", max_steps), ("device", device), ("conditioning", conditioning)):
        if value is not None:
            flags.append(f"{key}={value}")
    cfg = load_policy_config(base, flags, where=str(config or saved_path))
    if saved is not None:
        changed = [k for k in _diff(saved.model_dump(mode="json"), cfg.model_dump(mode="json"), "")
                   if k not in RESUMABLE_KEYS]
        if changed:
            raise TrainError(f"{out} was trained with another config ({', '.join(changed)} differ); resume with the "
                             "same config, or train into a new --out")
    return cfg


def build_policy(cfg: PolicyConfig, stats: dict, skills: str | Path | None):
    """A new policy, with the trained ISD of ``skills`` (skill conditioning); and that run's config."""
    from uniskill_training.policy.model import ConditionedPolicy

    if cfg.conditioning == "skill":
        if skills is None:
            raise TrainError("conditioning=skill needs --skills RUN (a trained skill run); GCBC is --conditioning goal")
        from uniskill_training.extract import load_isd

        isd, skill_cfg = load_isd(skills)
        return (ConditionedPolicy(cfg, stats, isd, skill_cfg.data.image_size, skill_cfg.isd.depth),
                skill_cfg.model_dump(mode="json"))
    return ConditionedPolicy(cfg, stats, None, None), None


def policy_from_state(cfg: PolicyConfig, state: dict):
    """The policy a checkpoint holds (the ISD's weights are in it: the skill run need not exist)."""
    from uniskill_training.config import load_config
    from uniskill_training.isd import ISD
    from uniskill_training.policy.model import ConditionedPolicy

    isd = None
    if cfg.conditioning == "skill":
        skill_cfg = load_config(state["skill_config"], where="policy checkpoint's skill_config")
        isd = ISD(skill_cfg.isd, skill_cfg.data.image_size)
    model = ConditionedPolicy(cfg, state["stats"], isd, state["isd_size"])
    model.load_state_dict(state["model"])
    return model


def train_policy(demos: list[str | Path], out: str | Path, *, skills: str | Path | None = None,
                 config: str | None = None, overrides: list[str] = (), max_steps: int | None = None,
                 device: str | None = None, conditioning: str | None = None, skill_tables: list[str | Path] = (),
                 progress: bool = True) -> dict:
    from torchvision.transforms import v2
    from tqdm import tqdm

    from uniskill_training.loop import pick_device
    from uniskill_training.policy.data import DemoWindows, ResumableSampler, SkillTable

    out = Path(out)
    cfg = resolve_policy_config(out, config, list(overrides), max_steps, device, conditioning)
    if cfg.pretrained_backbone is None:
        log.warning("pretrained_backbone is null: the policy's ResNet-18 starts from random weights "
                    "(set pretrained_backbone=PATH to a local torchvision resnet18 .pth)")
    table = None
    if skill_tables:
        if cfg.conditioning != "skill":
            raise TrainError("--skills-table is for skill conditioning; GCBC conditions on goal frames")
        if cfg.augment:
            raise TrainError("--skills-table holds un-augmented z (computed once); set augment=false, or drop "
                             "--skills-table to redraw colour jitter every sample")
        table = SkillTable(list(skill_tables), cfg.skill_k)
        if skills is None and len(table.runs) == 1 and None not in table.runs:
            skills = next(iter(table.runs))  # the ISD that made the table is the one eval must use
    data = DemoWindows(list(demos), cfg, table)
    last = checkpoint.latest(out)
    state = checkpoint.load(last) if last is not None else None
    stats = state["stats"] if state is not None else data.stats()
    dev = pick_device(cfg.device)

    # -- model, optimiser, RNG ---------------------------------------------------------------------
    torch.manual_seed(cfg.seed)
    if state is None:
        model, skill_config = build_policy(cfg, stats, skills)
    else:
        model, skill_config = policy_from_state(cfg, state), state["skill_config"]
    model.to(dev)
    params = list(model.policy.parameters())  # the ISD is frozen
    opt = torch.optim.AdamW(params, lr=cfg.lr, betas=(0.95, 0.999), weight_decay=cfg.weight_decay)
    j = cfg.jitter
    jitter = (v2.ColorJitter(brightness=j.brightness, contrast=j.contrast, saturation=j.saturation, hue=j.hue)
              if cfg.augment and cfg.conditioning == "skill" else None)
    step = int(state["step"]) if state is not None else 0
    loader = torch.utils.data.DataLoader(
        data, batch_size=cfg.batch_size, sampler=ResumableSampler(len(data), cfg.seed, start=step * cfg.batch_size),
        num_workers=cfg.num_workers, multiprocessing_context="forkserver" if cfg.num_workers else None)
    batches = iter(loader)  # draws its worker seed from torch's RNG: before that RNG is restored
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False))
    _truncate_metrics(out / "metrics.jsonl", step)
    env = _demo_env(data.roots[0])

    def save() -> None:
        checkpoint.save(out, step, {
            "step": step, "config": cfg.model_dump(mode="json"), "model": model.state_dict(),
            "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(), "stats": stats,
            "demos": data.roots, "fps": data.fps, "env": env, "skills": str(skills) if skills else None,
            "skill_config": skill_config,
            "isd_size": getattr(model, "isd_size", None),
        }, cfg.keep_checkpoints)

    # -- the loop ------------------------------------------------------------------------------------
    bar = tqdm(total=cfg.max_steps, initial=step, disable=not progress, unit="step", dynamic_ncols=True)
    losses, wait, busy, samples = [], 0.0, 0.0, 0
    model.train()
    while step < cfg.max_steps:
        t0 = time.perf_counter()
        batch = next(batches)  # time spent here is time the trainer waits for demos
        t1 = time.perf_counter()
        batch = {k: v.to(dev) for k, v in batch.items() if isinstance(v, torch.Tensor)}
        loss = model(batch, jitter)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        step += 1
        losses.append(loss.item())
        t2 = time.perf_counter()
        wait, busy, samples = wait + (t1 - t0), busy + (t2 - t0), samples + len(batch["state"])
        bar.update(1)
        if step % cfg.log_every == 0 or step == cfg.max_steps:
            row = {"step": step, "loss": sum(losses) / len(losses), "lr": cfg.lr, "samples_per_s": samples / busy,
                   "steps_per_s": len(losses) / busy, "data_wait": wait / busy}
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix(loss=f"{row['loss']:.4f}", wait=f"{row['data_wait']:.0%}")
            losses, wait, busy, samples = [], 0.0, 0.0, 0
        if step % cfg.ckpt_every == 0 or step == cfg.max_steps:
            save()
    bar.close()
    if last is None and step == 0:
        save()
    return {"policy": str(out), "step": step, "checkpoint": str(checkpoint.latest(out))}


def load_policy(path: str | Path, device: str = "cpu"):
    """The trained policy of POLICY's latest checkpoint (ISD included), in eval mode, and the checkpoint."""
    state = checkpoint.load_latest(Path(path), "train policy")
    cfg = PolicyConfig.model_validate(state["config"])
    return policy_from_state(cfg, state).to(device).eval(), state


def _demo_env(root: str) -> dict | None:
    p = Path(root) / "meta" / "robosuite_env.json"
    return json.loads(p.read_text()) if p.is_file() else None
