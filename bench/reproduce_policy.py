"""The policy experiment of the paper's section 4, in robosuite: a policy trained on Panda demos
only, conditioned on skills (UniSkill), imitates prompts by Panda and by other arms; compared with
GCBC (a goal image 20 frames ahead) and with UniSkill without augmentation.

    make reproduce-policy                     # the CPU-sized run (see --help for the sizes)
    .venv/bin/python bench/reproduce_policy.py --full --device cuda --skills RUN   # the issue's sizes

Steps, each resumable (demos, runs and results already in --out are reused):
1. demos: robosuite-demos for Lift, Stack and PickPlaceCan by Panda (--demos each, training) and
   prompts: --prompts held-out Panda demos per task (other seeds) and the same by Sawyer and UR5e;
2. skills: --skills RUN (a trained skill run, e.g. from make reproduce-skills, with
   isd.depth=false), or a skills_tiny run trained here on the training demos;
3. three policies on all training demos together (one multi-task policy each): UniSkill
   (skill, colour jitter), UniSkill without augmentation, GCBC (--conditioning goal);
4. eval: every task x prompt type (panda, sawyer, ur5e) x prompt x --rollouts, seeds never used by
   a demo; success rate with its standard error, per method, task and prompt type.

Writes OUT/results.json and prints the table the README shows. Sizes on CPU are far below the
paper's; the script says what it ran, and `--full` is the run to make on a GPU.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "training"))

TASKS = ["Lift", "Stack", "PickPlaceCan"]
PROMPT_ROBOTS = ["Panda", "Sawyer", "UR5e"]
METHODS = {"uniskill": ("skill", []), "uniskill_noaug": ("skill", ["augment=false"]), "gcbc": ("goal", [])}
PROMPT_SEED = 500_000  # prompt demos: seeds far from the training demos' (0 up)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="reproduce_policy_out")
    ap.add_argument("--full", action="store_true", help="the issue's sizes: 50 demos/task, 3 prompts, 20 rollouts, "
                    "policy_paper, 50k steps (a GPU run)")
    ap.add_argument("--demos", type=int, default=10, help="training demos per task (Panda)")
    ap.add_argument("--prompts", type=int, default=1, help="prompts per task and prompt robot")
    ap.add_argument("--rollouts", type=int, default=2, help="rollouts per prompt")
    ap.add_argument("--steps", type=int, default=300, help="policy training steps")
    ap.add_argument("--max-rollout-steps", type=int, default=None, help="cap per rollout (default: the task's horizon)")
    ap.add_argument("--config", default="policy_tiny")
    ap.add_argument("--skills", help="a trained skill run (isd.depth=false); default: train a small one here")
    ap.add_argument("--skill-steps", type=int, default=300)
    ap.add_argument("--size", type=int, default=128, help="demo image size (the paper: 128)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    if args.full:
        args.demos, args.prompts, args.rollouts, args.steps, args.config = 50, 3, 20, 50_000, "policy_paper"

    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.robosuite.record import record_demos
    from uniskill_training.loop import train
    from uniskill_training.policy.loop import train_policy
    from uniskill_training.policy.rollout import evaluate

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()

    def demos(task: str, robot: str, n: int, seed: int, tag: str) -> Path:
        root = out / "demos" / f"{tag}_{task.lower()}_{robot.lower()}"
        if not (root / "meta" / "info.json").is_file():
            print(f"[demos] {task} by {robot}: {n} ({tag})", flush=True)
            record_demos(task, robot, n, root, seed=seed, size=args.size, cameras=["agentview"])
        return root

    train_demos = [demos(t, "Panda", args.demos, 0, "train") for t in TASKS]
    prompt_sets = {(t, r): demos(t, r, args.prompts, PROMPT_SEED, "prompt") for t in TASKS for r in PROMPT_ROBOTS}

    skills = Path(args.skills) if args.skills else out / "skills"
    if not args.skills:
        data = {"sources": [{"kind": "lerobot", "name": d.name, "path": str(d), "embodiment": "panda",
                             "cameras": ["observation.images.agentview"]} for d in train_demos],
                "frames": {"size": 64}, "pairs": {"per_episode": 16}}
        if not (out / "skills_ds" / "manifest.json").is_file():
            run_build(load_pipeline(data=data), out / "skills_ds", workers=1, progress=False)
        print("[skills] skills_tiny, isd.depth=false", flush=True)
        train(out / "skills_ds", skills, config="skills_tiny",
              overrides=["init=random", "isd.depth=false", "sample_every=0", "data.num_workers=1"],
              max_steps=args.skill_steps, device=args.device, progress=True)

    results = json.loads((out / "results.json").read_text()) if (out / "results.json").is_file() else {}
    for method, (conditioning, sets) in METHODS.items():
        policy = out / "policies" / method
        print(f"[train] {method}: {args.steps} steps", flush=True)
        train_policy(train_demos, policy, skills=skills if conditioning == "skill" else None, config=args.config,
                     overrides=sets + args.overrides, max_steps=args.steps, device=args.device,
                     conditioning=conditioning, progress=True)
        for task in TASKS:
            for robot in PROMPT_ROBOTS:
                key = f"{method}/{task}/{robot}"
                if key in results:
                    continue
                print(f"[eval] {key}", flush=True)
                r = evaluate(policy, prompt_sets[(task, robot)], task=task, robot="Panda", rollouts=args.rollouts,
                             max_steps=args.max_rollout_steps, progress=True)
                results[key] = {k: r[k] for k in ("success_rate", "stderr", "rollouts")}
                (out / "results.json").write_text(json.dumps(results, indent=1))
    wall = time.time() - t_start
    print(f"\nran: {args.demos} Panda demos/task, {args.steps} policy steps ({args.config}), {args.prompts} prompt(s) "
          f"per task and robot, {args.rollouts} rollout(s) each; wall {wall / 60:.0f} min")
    print("| method | prompt | " + " | ".join(TASKS) + " |")
    print("|---|---|" + "---|" * len(TASKS))
    for method in METHODS:
        for robot in PROMPT_ROBOTS:
            cells = []
            for task in TASKS:
                r = results.get(f"{method}/{task}/{robot}")
                cells.append(f"{r['success_rate']:.2f} +- {r['stderr']:.2f}" if r else "-")
            print(f"| {method} | {robot} | " + " | ".join(cells) + " |")
    gap = [results[f"uniskill/{t}/{r}"]["success_rate"] - results[f"gcbc/{t}/{r}"]["success_rate"]
           for t in TASKS for r in ("Sawyer", "UR5e") if f"uniskill/{t}/{r}" in results and f"gcbc/{t}/{r}" in results]
    if gap:
        print(f"UniSkill - GCBC on cross-embodiment prompts: {100 * sum(gap) / len(gap):+.0f} points "
              f"(target >= +20); {math.fsum(1 for g in gap if g > 0)}/{len(gap)} cells better")


if __name__ == "__main__":
    main()
