"""``uniskill-data train skills MANIFEST --out RUN [--config FILE] [--set KEY=VALUE] [--max-steps N]
[--device auto|cpu|cuda]``: train ISD + FSD (the trainer lives in training/, import uniskill_training)."""

from __future__ import annotations

import argparse
import os

from uniskill_data.cli._args import nonnegative_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model on a built dataset")
    what = p.add_subparsers(dest="train_command", required=True, metavar="MODEL")
    s = what.add_parser("skills", help="UniSkill's ISD + FSD, trained jointly on random pairs (k redrawn every step)",
                        description="Trains into RUN; running it again on the same RUN resumes exactly.")
    s.add_argument("manifest", help="built dataset directory (or its manifest.json)")
    s.add_argument("--out", required=True, metavar="RUN", help="run folder: config.yaml, metrics.jsonl, checkpoints/, samples/")
    s.add_argument("--config", metavar="FILE",
                   help="trainer config YAML, or a name in training/configs (skills_tiny, skills_paper); "
                        "default: RUN's own config when resuming, else skills_paper")
    s.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (dotted, value as YAML), e.g. --set isd.depth=false; repeatable")
    s.add_argument("--max-steps", type=nonnegative_int, metavar="N", help="train until step N (overrides max_steps)")
    s.add_argument("--device", choices=("auto", "cpu", "cuda"), help="default: the config's (auto)")
    s.set_defaults(func=run)

    p = what.add_parser("policy", help="a diffusion policy conditioned on skills (UniSkill) or on a goal image (GCBC)",
                        description="Behaviour cloning on LeRobot demos (lerobot's DiffusionPolicy). Trains into POLICY; "
                                    "running it again on the same POLICY resumes exactly.")
    p.add_argument("--demos", nargs="+", required=True, metavar="DIR", help="LeRobot datasets (robosuite-demos output)")
    p.add_argument("--skills", metavar="RUN", help="trained skill run whose frozen ISD makes z (needed for skill conditioning)")
    p.add_argument("--out", required=True, metavar="POLICY", help="policy folder: config.yaml, metrics.jsonl, checkpoints/")
    p.add_argument("--skills-table", nargs="+", default=[], metavar="SKILLS.parquet",
                   help="z precomputed by `skills extract RUN DEMOS --k-frames 20` (one per demo folder): the fast path, "
                        "with augment=false; --skills defaults to the run that made them")
    p.add_argument("--conditioning", choices=("skill", "goal"), help="skill (UniSkill, default) or goal (the GCBC baseline)")
    p.add_argument("--config", metavar="FILE", help="policy config YAML or a name in training/configs (policy_tiny, "
                   "policy_paper); default: POLICY's own config when resuming, else policy_paper")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key (dotted, value as YAML), e.g. --set augment=false; repeatable")
    p.add_argument("--max-steps", type=nonnegative_int, metavar="N", help="train until step N (overrides max_steps)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), help="default: the config's (auto)")
    p.set_defaults(func=run_policy)


def run(args: argparse.Namespace) -> int:
    from uniskill_training.loop import train

    out = train(args.manifest, args.out, config=args.config, overrides=args.overrides, max_steps=args.max_steps,
                device=args.device, progress=not args.quiet)
    if int(os.environ.get("RANK", 0)) == 0:  # under torchrun, one summary, not one per rank
        print(f"trained   {out['run']} to step {out['step']}\ncheckpoint {out['checkpoint']}")
    return 0


def run_policy(args: argparse.Namespace) -> int:
    from uniskill_training.policy.loop import train_policy

    out = train_policy(args.demos, args.out, skills=args.skills, config=args.config, overrides=args.overrides,
                       max_steps=args.max_steps, device=args.device, conditioning=args.conditioning,
                       skill_tables=args.skills_table, progress=not args.quiet)
    print(f"trained   {out['policy']} to step {out['step']}\ncheckpoint {out['checkpoint']}")
    return 0
