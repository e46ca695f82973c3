"""``uniskill-data eval policy POLICY --prompt VIDEO_OR_DIR [--task T] [--robot R] [--rollouts N] [--seed S]
[--save-videos DIR] [--rerun FILE.rrd] [--json]``: closed-loop robosuite rollouts of a trained policy, conditioned on a prompt."""

from __future__ import annotations

import argparse
import json

from uniskill_data.cli._args import nonnegative_int, positive_int


def _episodes(text: str) -> list[int]:
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated episode indices, got {text!r}") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"expected comma-separated episode indices >= 0, got {text!r}")
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a trained model")
    what = p.add_subparsers(dest="eval_command", required=True, metavar="MODEL")
    e = what.add_parser("policy", help="roll a trained policy out in robosuite, conditioned on a prompt video",
                        description="Success rate over rollouts, with its standard error. The prompt gives z_t "
                                    "(skill policy) or the goal frame t+k (GCBC) at every control step.")
    e.add_argument("policy", help="policy folder written by `train policy`")
    e.add_argument("--prompt", required=True, metavar="VIDEO_OR_DIR",
                   help="a video file, a folder of videos (each a prompt), or a LeRobot dataset (its episodes)")
    e.add_argument("--prompt-episodes", type=_episodes, metavar="I,J,...",
                   help="with a LeRobot dataset prompt: the episodes to use (default: all)")
    e.add_argument("--task", help="robosuite task (default: the demos')")
    e.add_argument("--robot", help="robot that acts (default: the demos')")
    e.add_argument("--rollouts", type=positive_int, default=20, help="rollouts per prompt (default 20)")
    e.add_argument("--seed", type=nonnegative_int, default=1_000_000,
                   help="seed of the first rollout; rollout r uses seed+r (default 1000000, never a demo seed)")
    e.add_argument("--max-steps", type=positive_int, help="control steps per rollout (default: the task's horizon)")
    e.add_argument("--save-videos", metavar="DIR", help="write each rollout beside its prompt as an MP4")
    e.add_argument("--rerun", metavar="FILE.rrd", help="save a Rerun recording: each rollout's frames beside the prompt's")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from uniskill_training.policy.rollout import evaluate

    out = evaluate(args.policy, args.prompt, task=args.task, robot=args.robot, rollouts=args.rollouts, seed=args.seed,
                   max_steps=args.max_steps, prompt_episodes=args.prompt_episodes, save_videos=args.save_videos,
                   rerun=args.rerun,
                   progress=not args.quiet)
    if args.json:
        print(json.dumps({k: v for k, v in out.items() if k != "episodes"} | {"episodes": out["episodes"]}))
    else:
        print(f"{out['task']} / {out['robot']} ({out['conditioning']}): success {out['success_rate']:.2f} "
              f"+- {out['stderr']:.2f} over {out['rollouts']} rollouts")
        for name, r in out["prompts"].items():
            print(f"  {name:40s} {r['success_rate']:.2f} ({r['rollouts']} rollouts)")
    return 0
