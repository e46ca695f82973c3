"""Bench for `uniskill-data robosuite-demos`: scripted success rate per task and robot, and the
cost of scripting and recording against a bare ``env.step`` loop run in the same process on the
same actions.

    .venv/bin/python bench/robosuite_demos.py --episodes 10          # both tables
    .venv/bin/python bench/robosuite_demos.py --skip-success         # throughput only

Success targets: >= 90% for Panda on every task, >= 80% for the other robots on Lift and Door.
Throughput target: recording (scripted controller + rendering + lerobot writer and video
encoding) runs at >= 75% of the steps/s of a bare env.step loop with the same cameras; both
rendered rows include building the environment, the bare loop replays the recorded actions.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from uniskill_data.robosuite.envs import ROBOTS, TASKS, env_spec, make_env  # noqa: E402
from uniskill_data.robosuite.rollout import reset, run_attempt  # noqa: E402

TARGETS = {("Panda", task): 0.9 for task in TASKS} | {(r, t): 0.8 for r in ROBOTS[1:] for t in ("Lift", "Door")}


def success_table(episodes: int, seed: int) -> list[tuple]:
    rows = []
    for (robot, task), target in TARGETS.items():
        env = make_env(env_spec(task, robot, cameras=[], size=64, render=False, model_seed=seed))
        start = time.perf_counter()
        attempts = [run_attempt(env, task, seed + i, TASKS[task].horizon) for i in range(episodes)]
        elapsed = time.perf_counter() - start
        env.close()
        ok = [a for a in attempts if a.success]
        steps = sum(a.steps for a in ok) / max(len(ok), 1)
        rate = len(ok) / episodes
        rows.append((task, robot, len(ok), episodes, rate, target, steps, sum(a.steps for a in attempts) / elapsed))
        print(f"  {task:12s} {robot:8s} {len(ok)}/{episodes}", flush=True)
    return rows


def _bare_loop(env, seeds, actions) -> tuple[int, float]:
    steps, start = 0, time.perf_counter()
    for seed, episode in zip(seeds, actions):
        reset(env, seed)
        for action in episode:
            env.step(action)
        steps += len(episode)
    return steps, time.perf_counter() - start


def throughput_table(task: str, robot: str, episodes: int, size: int, cameras: list[str], seed: int) -> list[tuple]:
    from uniskill_data.robosuite.record import import_lerobot_dataset, record_demos

    start = time.perf_counter()
    import_lerobot_dataset()  # one-time import (torch, datasets): not a per-run cost, reported apart
    import_time = time.perf_counter() - start
    seeds = list(range(seed, seed + episodes))
    plain = make_env(env_spec(task, robot, cameras=cameras, size=size, render=False, model_seed=seed))
    attempts = [run_attempt(plain, task, s, TASKS[task].horizon) for s in seeds]
    seeds = [a.seed for a in attempts if a.success]
    actions = [a.actions for a in attempts if a.success]

    rows = []
    bare_steps, bare_time = _bare_loop(plain, seeds, actions)
    start = time.perf_counter()
    scripted_steps = sum(run_attempt(plain, task, s, TASKS[task].horizon).steps for s in seeds)
    scripted_time = time.perf_counter() - start
    plain.close()
    bare_rate, scripted_rate = bare_steps / bare_time, scripted_steps / scripted_time
    rows.append(("no rendering", "bare env.step", bare_rate, 1.0))
    rows.append(("no rendering", "scripted controller", scripted_rate, scripted_rate / bare_rate))

    # Both rendered rows include building the environment (and its GL context), which
    # robosuite-demos does on every run.
    start = time.perf_counter()
    rendered = make_env(env_spec(task, robot, cameras=cameras, size=size, render=True, model_seed=seed))
    rbare_steps, _ = _bare_loop(rendered, seeds, actions)
    rbare_time = time.perf_counter() - start
    rendered.close()
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        report = record_demos(task, robot, len(seeds), Path(tmp) / "ds", seed=seed, cameras=cameras, size=size)
        record_time = time.perf_counter() - start
    label = f"{len(cameras)} x {size}px"
    bare_rate = rbare_steps / rbare_time
    rows.append((label, "bare env.step", bare_rate, 1.0))
    record_rate = report.frames / record_time
    rows.append((label, "robosuite-demos (script + lerobot write + encode)", record_rate, record_rate / bare_rate))
    print(f"(one-time import of lerobot's dataset module, not in the rows: {import_time:.1f} s)")
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=10, help="attempts per task/robot for the success table")
    parser.add_argument("--throughput-episodes", type=int, default=5)
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--cameras", default="agentview,robot0_eye_in_hand")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-success", action="store_true")
    parser.add_argument("--skip-throughput", action="store_true")
    args = parser.parse_args()

    failed = False
    if not args.skip_success:
        print(f"scripted success, {args.episodes} seeded attempts per row (seeds {args.seed}..):", flush=True)
        rows = success_table(args.episodes, args.seed)
        print("\n| task | robot | success | target | mean steps (successes) | physics steps/s |")
        print("|---|---|---|---|---|---|")
        for task, robot, ok, n, rate, target, steps, sps in rows:
            mark = "" if rate >= target else " **below target**"
            failed |= rate < target
            cells = [task, robot, f"{ok}/{n} ({100 * rate:.0f}%){mark}", f"{100 * target:.0f}%", f"{steps:.0f}", f"{sps:.0f}"]
            print("| " + " | ".join(cells) + " |")
    if not args.skip_throughput:
        cameras = [c for c in args.cameras.split(",") if c]
        print(f"\nthroughput, Lift/Panda, {args.throughput_episodes} episodes, same actions in every row:", flush=True)
        rows = throughput_table("Lift", "Panda", args.throughput_episodes, args.size, cameras, args.seed)
        print("\n| images | loop | steps/s | ratio to bare env.step |")
        print("|---|---|---|---|")
        for images, loop, rate, ratio in rows:
            print(f"| {images} | {loop} | {rate:.1f} | {ratio:.2f} |")
        overhead = 1.0 - rows[-1][3]
        print(f"\nrecording overhead vs bare rendered env.step: {100 * overhead:.0f}% (target <= 25%)")
        failed |= overhead > 0.25
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
