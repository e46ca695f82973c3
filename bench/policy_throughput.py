"""Policy-stage throughput, all measured in this one run on the same real robosuite demos
(scripted Lift by Panda, recorded with lerobot's writer) at the same config (default
policy_tiny; a 1-step random-init skill run stands in for a trained ISD: speed does not depend
on the weights):

    (a) loader     samples/s out of DemoWindows (lerobot's LeRobotDataset, AV1 decode) through
                   the policy loop's DataLoader, no model
    (b) step       samples/s the training step consumes on a batch in memory (frozen ISD with
                   colour jitter, DiffusionPolicy forward/backward, AdamW), no loader
    (c) the loop   `train_policy()` end to end: steps/s and the data-wait fraction
    (d) rollouts   control steps/s of `eval policy`'s loop (policy.act + env.step) against a bare
                   env.step loop with the same cameras and the same number of steps

overhead = (d) time / bare time - 1. The README's target is <= 30%.

Usage: .venv/bin/python bench/policy_throughput.py [--steps 10] [--workers 1] [--episodes 3]
           [--size 128] [--rollout-steps 80] [--config policy_tiny] [--set KEY=VALUE ...]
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

SKILL_MICRO = ["init=random", "isd.depth=false", "data.image_size=64", "data.batch_size=4", "data.num_workers=0",
               "isd.resnet_layers=2", "isd.tokens=8", "isd.dim=64", "isd.blocks=2", "sample_every=0",
               "fsd.unet.block_out_channels=[8,16]", "fsd.unet.cross_attention=[false,true]",
               "fsd.unet.cross_attention_dim=32"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--size", type=int, default=128, help="demo image size (the paper: 128)")
    ap.add_argument("--rollout-steps", type=int, default=80)
    ap.add_argument("--config", default="policy_tiny")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()

    import numpy as np
    import torch
    from torchvision.transforms import v2

    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.robosuite.envs import EnvSpec, make_env
    from uniskill_data.robosuite.record import record_demos, state_vector
    from uniskill_data.robosuite.rollout import reset
    from uniskill_training.config import read_yaml
    from uniskill_training.loop import train
    from uniskill_training.policy.config import load_policy_config
    from uniskill_training.policy.data import DemoWindows, ResumableSampler
    from uniskill_training.policy.loop import load_policy, train_policy
    from uniskill_training.policy.rollout import conditions

    sets = [f"num_workers={args.workers}", "log_every=1", f"ckpt_every={10**9}", *args.overrides]
    cfg = load_policy_config(read_yaml(args.config), sets)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demos = tmp / "lift_panda"
        record_demos("Lift", "Panda", args.episodes, demos, size=args.size, cameras=["agentview"])
        data = {"sources": [{"kind": "lerobot", "path": str(demos), "embodiment": "panda",
                             "cameras": ["observation.images.agentview"]}], "frames": {"size": 64}}
        run_build(load_pipeline(data=data), tmp / "ds", workers=1, progress=False)
        train(tmp / "ds", tmp / "skills", config="skills_tiny", overrides=SKILL_MICRO, max_steps=1, progress=False)
        bs = cfg.batch_size
        print(f"config {args.config} {' '.join(args.overrides)}: demos {args.size} px -> policy {cfg.image_size} "
              f"(crop {cfg.crop}), batch {bs}, workers {args.workers}, torch threads {torch.get_num_threads()}")

        # (a) the loader alone
        windows = DemoWindows([demos], cfg)
        loader = torch.utils.data.DataLoader(windows, batch_size=bs, sampler=ResumableSampler(len(windows), 0),
                                             num_workers=args.workers,
                                             multiprocessing_context="forkserver" if args.workers else None)
        it = iter(loader)
        batch = next(it)  # start-up is not throughput
        n = max(args.steps, 5)
        t0 = time.perf_counter()
        for _ in range(n):
            batch = next(it)
        loader_ps = n * bs / (time.perf_counter() - t0)
        del it, loader

        # (b) the step alone
        train_policy([demos], tmp / "p0", skills=tmp / "skills", config=args.config, overrides=sets, max_steps=0,
                     progress=False)
        model, _ = load_policy(tmp / "p0")
        model.train()
        opt = torch.optim.AdamW(model.policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        jitter = v2.ColorJitter(0.3, 0.3, 0.3, 0.05) if cfg.augment and cfg.conditioning == "skill" else None
        tensors = {k: v for k, v in batch.items() if isinstance(v, torch.Tensor)}

        def step():
            loss = model(tensors, jitter)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        step()
        times = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        step_ps = bs / statistics.median(times)

        # (c) the loop
        train_policy([demos], tmp / "p1", skills=tmp / "skills", config=args.config, overrides=sets,
                     max_steps=args.steps + 1, progress=False)
        rows = [json.loads(x) for x in (tmp / "p1" / "metrics.jsonl").read_text().splitlines()][1:]
        loop_sps = statistics.median(r["steps_per_s"] for r in rows)
        wait = sum(r["data_wait"] for r in rows) / len(rows)

        # (d) rollouts against a bare env.step loop, same env, cameras, seeds and step count
        model.eval()
        spec = EnvSpec.model_validate(json.loads((demos / "meta" / "robosuite_env.json").read_text())["env_spec"])
        env = make_env(spec)
        camera = cfg.camera.rsplit(".", 1)[-1]
        prompt = [f for f in windows[0]["image"]]  # any frames: speed does not depend on them
        cond = conditions(model, [(x.permute(1, 2, 0).numpy() * 255).astype(np.uint8) for x in prompt], cfg.skill_k)
        rng = np.random.default_rng(0)
        actions = rng.uniform(-0.2, 0.2, (args.rollout_steps, 7))
        reset(env, 10**6)
        t0 = time.perf_counter()
        for a in actions:
            obs, *_ = env.step(a)
            env._check_success()
        bare = time.perf_counter() - t0
        obs = reset(env, 10**6)
        model.reset()
        t0 = time.perf_counter()
        for t in range(args.rollout_steps):
            image = torch.from_numpy(np.ascontiguousarray(obs[f"{camera}_image"])).permute(2, 0, 1)[None].float() / 255
            a = model.act(image, torch.from_numpy(state_vector(obs))[None], cond[min(t, len(cond) - 1)][None])
            obs, *_ = env.step(a[0].numpy().astype(np.float64))
            env._check_success()
        ours = time.perf_counter() - t0
        env.close()

    print(f"(a) loader    {loader_ps:8.1f} samples/s")
    print(f"(b) step      {step_ps:8.1f} samples/s   headroom (a)/(b) = {loader_ps / step_ps:.2f}x")
    print(f"(c) the loop  {loop_sps:8.2f} steps/s    data wait {wait:.1%} of step time")
    print(f"(d) rollouts  {args.rollout_steps / ours:8.1f} steps/s    bare env.step {args.rollout_steps / bare:.1f} steps/s"
          f"   overhead {ours / bare - 1:+.0%}")


if __name__ == "__main__":
    main()
