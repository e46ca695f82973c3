"""`uniskill-data robosuite-demos` and `uniskill-data robosuite-replay`: scripted robosuite
demonstrations recorded as LeRobot datasets, and their deterministic replay.

robosuite is imported only when a command runs, so `uniskill-data --help` stays fast."""

from __future__ import annotations

import argparse

from uniskill_data.cli._args import nonnegative_int, positive_int
from uniskill_data.robosuite import CAMERAS, ROBOTS, TASKS


def register(subparsers) -> None:
    demos = subparsers.add_parser(
        "robosuite-demos",
        help="record scripted robosuite demos (one task, one robot) as a LeRobot v3.0 dataset",
        description="Run a scripted state machine on a robosuite task with an OSC_POSE controller at 20 Hz, "
        "keep the episodes the environment judges successful and write them with lerobot's LeRobotDataset.",
    )
    demos.add_argument("--task", required=True, help=f"one of {', '.join(TASKS)}")
    demos.add_argument("--robot", required=True, help=f"one of {', '.join(ROBOTS)}")
    demos.add_argument("--episodes", type=positive_int, required=True, help="successful episodes to record")
    demos.add_argument("--out", required=True, help="dataset root to create (must not exist or be empty)")
    demos.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the first attempt; attempt k uses seed+k")
    demos.add_argument(
        "--cameras", default=",".join(CAMERAS), help=f"comma-separated cameras (default {','.join(CAMERAS)})"
    )
    demos.add_argument("--size", type=positive_int, default=128, help="square image size in pixels (default 128)")
    demos.add_argument("--max-steps", type=positive_int, default=None, help="step budget per attempt (default per task)")
    demos.add_argument("--depth", action="store_true",
                       help="also record each camera's metric depth as observation.depth.<camera> (uint16 mm PNG)")
    demos.add_argument("--max-attempts", type=positive_int, default=None, help="give up after this many attempts (default 3N+5)")
    demos.set_defaults(func=run_demos)

    replay = subparsers.add_parser(
        "robosuite-replay",
        help="re-simulate a recorded robosuite episode from its seed and report success",
        description="Rebuild the environment recorded with the dataset, reset it with the episode's seed and send the "
        "recorded actions. Exit code 0 when the replay succeeds and ends in exactly the recorded final state, else 1.",
    )
    replay.add_argument("dataset", help="dataset root written by robosuite-demos")
    replay.add_argument("--episode", type=nonnegative_int, default=0, help="episode index (default 0)")
    replay.set_defaults(func=run_replay)


def run_demos(args: argparse.Namespace) -> int:
    from uniskill_data.robosuite.catalog import check_demo_args, check_demo_out

    cameras = [c.strip() for c in args.cameras.split(",") if c.strip()]
    # Before record (numpy, scipy) and then robosuite, lerobot and torch are imported: a typo
    # is answered in well under a second instead of after 15-20 s of imports.
    check_demo_args(args.task, args.robot, cameras=cameras, size=args.size)
    check_demo_out(args.out)

    from uniskill_data.robosuite.record import record_demos

    report = record_demos(
        args.task,
        args.robot,
        args.episodes,
        args.out,
        seed=args.seed,
        cameras=cameras,
        size=args.size,
        max_steps=args.max_steps,
        max_attempts=args.max_attempts,
        depth=args.depth,
    )
    print(
        f"{report.task} {report.robot}: {report.successes}/{report.attempts} attempts succeeded "
        f"({100 * report.success_rate:.0f}%), {report.successes} episodes, {report.frames} frames -> {report.root}"
    )
    return 0 if report.successes >= args.episodes else 1


def run_replay(args: argparse.Namespace) -> int:
    from uniskill_data.robosuite.catalog import check_demo_dataset

    check_demo_dataset(args.dataset)
    from uniskill_data.robosuite.replay import replay_episode

    result = replay_episode(args.dataset, args.episode)
    deterministic = result.final_drift == 0.0
    print(
        f"episode {result.episode} (seed {result.seed}, {result.steps} steps): "
        f"{'success' if result.success else 'FAILURE'}; final state "
        f"{'identical to the recording' if deterministic else f'differs from the recording by {result.final_drift:.3g}'}"
    )
    return 0 if result.success and deterministic else 1
