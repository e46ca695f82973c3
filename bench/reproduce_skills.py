"""The skill-model proof on robosuite (issue 10), from one command, on CPU:

1. demos   `robosuite-demos --depth`: Lift and Door by all six arms, Stack and PickPlaceCan by
           Panda; agentview only, ``--size`` px, ``--episodes`` successful episodes each
           (in-process, two worker processes: imports and GL setup are paid once per worker);
2. build   two manifests with ``depth: {from: source}``, the same pipeline: ``train`` (episodes
           0..E-H-1 of every dataset) and ``heldout`` (the last H): whole episodes held out;
3. train   ``skills_tiny`` twice, ``isd.depth=true`` and ``isd.depth=false`` (the paper's depth
           ablation), random init (no ImageNet ResNet-18 here), the two runs side by side with one
           torch thread each (2 cores);
4. eval    on the held-out manifest: z for every frame (``skills extract``, k = 20 frames as in the
           paper's appendix C), K-means accuracy of z by task (all 14 datasets) and by robot (Lift +
           Door only, where all six arms do the same two tasks), per frame and over episode-mean z;
           FSD's PSNR against the copy-I_t baseline (``skills eval-fsd``); wall time, steps and
           the data-wait fraction from ``metrics.jsonl``.

Targets (issue 10): task accuracy >= 0.8; robot accuracy <= chance + 0.15; FSD beats the copy
baseline; data wait <= 5 %. Headline figures are per frame; episode-mean ones are reported beside
them. Nothing here is tuned to the evaluation: the sizes are chosen for the time budget only.

Every stage skips work whose output exists, so a killed run resumes (training resumes exactly).
Writes OUT/results.json, OUT/tsne_depth.png, OUT/tsne_nodepth.png and prints a README table.

Usage: .venv/bin/python bench/reproduce_skills.py --out DIR [--episodes 8] [--heldout 2]
           [--size 64] [--steps 600] [--quick]     (--quick: 2 arms, 3 episodes, 10 steps)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "training"))

ARMS = ["Panda", "Sawyer", "UR5e", "Kinova3", "IIWA", "Jaco"]
CAMERA = "agentview"
K_FRAMES = 20


def plan(arms: list[str]) -> list[tuple[str, str]]:
    return [(t, a) for t in ("Lift", "Door") for a in arms] + [("Stack", "Panda"), ("PickPlaceCan", "Panda")]


def say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def _record(job: tuple[str, str, int, str, int]) -> dict:
    task, robot, episodes, out, size = job
    from uniskill_data.robosuite.record import record_demos

    t0 = time.perf_counter()
    rep = record_demos(task, robot, episodes, out, seed=0, cameras=[CAMERA], size=size, depth=True)
    return {"task": task, "robot": robot, "attempts": rep.attempts, "episodes": rep.successes, "frames": rep.frames,
            "seconds": round(time.perf_counter() - t0, 1)}


def demos(out: Path, jobs: list[tuple[str, str]], episodes: int, size: int) -> list[dict]:
    todo = [(t, r, episodes, str(out / f"{t.lower()}_{r.lower()}"), size) for t, r in jobs
            if not (out / f"{t.lower()}_{r.lower()}" / "meta" / "robosuite_episodes.jsonl").is_file()]
    for _, _, _, path, _ in todo:  # a dataset a killed run left half-written is redone
        subprocess.run(["rm", "-rf", path], check=True)
    done = []
    with ProcessPoolExecutor(max_workers=2) as pool:
        for row in pool.map(_record, todo):
            say(f"demos: {row['task']}/{row['robot']}: {row['episodes']} episodes ({row['attempts']} attempts), "
                f"{row['frames']} frames, {row['seconds']} s")
            done.append(row)
    return done


def pipeline(out: Path, jobs: list[tuple[str, str]], episodes: list[int], size: int) -> dict:
    sources = [{"kind": "lerobot", "name": f"{t.lower()}_{r.lower()}", "path": str(out / f"{t.lower()}_{r.lower()}"),
                "embodiment": r.lower(), "cameras": [CAMERA], "episodes": episodes} for t, r in jobs]
    return {"sources": sources, "frames": {"size": size}, "depth": {"from": "source"}}


def build(demos_dir: Path, out: Path, jobs, episodes: list[int], size: int) -> Path:
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.preflight import check_pipeline

    if (out / "manifest.json").is_file():
        return out
    cfg = load_pipeline(data=pipeline(demos_dir, jobs, episodes, size))
    check_pipeline(cfg)
    m = run_build(cfg, out, workers=2, overwrite=True, progress=False)
    say(f"build {out.name}: {m.totals.episodes} episodes, {m.totals.frames} frames, {m.totals.pairs} pairs")
    return out


def cli(*args: str) -> list[str]:
    return [str(ROOT / ".venv" / "bin" / "uniskill-data"), *args]


def run_parallel(cmds: dict[str, list[str]], logs: Path, env: dict) -> None:
    """Start every command, print each one's last log line every 60 s, fail if one fails."""
    logs.mkdir(parents=True, exist_ok=True)
    procs = {name: subprocess.Popen(cmd, stdout=open(logs / f"{name}.log", "w"), stderr=subprocess.STDOUT, env=env)
             for name, cmd in cmds.items()}
    while any(p.poll() is None for p in procs.values()):
        time.sleep(60 if all(p.poll() is None for p in procs.values()) else 10)
        for name in procs:
            tail = (logs / f"{name}.log").read_text(errors="replace").replace("\r", "\n").strip().splitlines()[-1:]
            say(f"  {name}: {tail[0][:150] if tail else '(no output yet)'}")
    bad = [n for n, p in procs.items() if p.returncode != 0]
    if bad:
        raise SystemExit(f"failed: {', '.join(bad)} (see {logs})")


def train_metrics(run: Path) -> dict:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x.strip()]
    if not rows:
        return {}
    steps = [r["step"] for r in rows]
    widths = [s - p for s, p in zip(steps, [0] + steps[:-1])]  # each row averages its own steps
    wait = sum(r["data_wait"] * w for r, w in zip(rows, widths)) / sum(widths)
    rate = sum(r["pairs_per_s"] * w for r, w in zip(rows, widths)) / sum(widths)
    return {"steps": steps[-1], "loss_first": rows[0]["loss"], "loss_last": rows[-1]["loss"],
            "data_wait": wait, "pairs_per_s": rate}


def skill_scores(parquet: Path, robot_tasks: set[str]) -> dict:
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from uniskill_training.evaluate import evaluate

    scores = evaluate(parquet, label="language")
    table = pq.read_table(parquet)
    keep = pc.is_in(table.column("language"), value_set=__import__("pyarrow").array(sorted(robot_tasks)))
    sub = parquet.with_name(parquet.stem + "_lift_door.parquet")
    pq.write_table(table.filter(keep), sub)
    robots = evaluate(sub, label="language")["embodiment"]
    return {"task": scores["label"], "robot_lift_door": robots, "frames": scores["frames"],
            "episodes": scores["episodes"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--episodes", type=int, default=8, help="successful episodes per (task, robot)")
    ap.add_argument("--heldout", type=int, default=2, help="of which the last N are held out")
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--quick", action="store_true", help="a smoke run: 2 arms, 3 episodes, 10 steps")
    ap.add_argument("--set", dest="overrides", action="append", default=[], help="extra trainer --set")
    ap.add_argument("--plan", default=None, help="only these TASK:ROBOT datasets, comma-separated (development)")
    ap.add_argument("--until", choices=["demos", "build", "train", "eval"], default="eval", help="stop after this stage")
    args = ap.parse_args()
    arms = ARMS[:2] if args.quick else ARMS
    if args.quick:
        args.episodes, args.heldout, args.steps = 3, 1, 10
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    jobs = plan(arms) if not args.plan else [tuple(x.split(":")) for x in args.plan.split(",")]
    t0 = time.perf_counter()
    timings = {}

    say(f"1/4 demos: {len(jobs)} datasets x {args.episodes} episodes at {args.size} px, with depth")
    recorded = demos(out / "demos", jobs, args.episodes, args.size)
    timings["demos_s"] = time.perf_counter() - t0
    if args.until == "demos":
        return log_timings(out, timings)

    say("2/4 build: train and held-out manifests, depth: {from: source}")
    t1 = time.perf_counter()
    n_train = args.episodes - args.heldout
    train_ds = build(out / "demos", out / "ds_train", jobs, list(range(n_train)), args.size)
    held_ds = build(out / "demos", out / "ds_heldout", jobs, list(range(n_train, args.episodes)), args.size)
    timings["build_s"] = time.perf_counter() - t1
    if args.until == "build":
        return log_timings(out, timings)

    say(f"3/4 train: skills_tiny, {args.steps} steps, isd.depth true and false side by side")
    t2 = time.perf_counter()
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONPATH=f"{ROOT}:{ROOT / 'training'}")
    runs = {"depth": out / "run_depth", "nodepth": out / "run_nodepth"}
    sets = {"depth": ["isd.depth=true"], "nodepth": ["isd.depth=false"]}
    common = ["--set", "init=random", "--set", f"data.image_size={args.size}", "--set", "sample_every=0"]
    extra = [x for o in args.overrides for x in ("--set", o)]
    run_parallel({name: cli("train", "skills", str(train_ds), "--out", str(run), "--config", "skills_tiny",
                            *common, *[x for o in sets[name] for x in ("--set", o)], *extra,
                            "--max-steps", str(args.steps), "--device", "cpu")
                  for name, run in runs.items()}, out / "logs", env)
    timings["train_s"] = time.perf_counter() - t2
    if args.until == "train":
        return log_timings(out, timings)

    say("4/4 eval: extract z on the held-out episodes, K-means by task and robot, FSD vs copy")
    t3 = time.perf_counter()
    cmds = {}
    for name, run in runs.items():
        cmds[f"extract_{name}"] = cli("skills", "extract", str(run), str(held_ds), "--out",
                                      str(out / f"z_{name}.parquet"), "--k-frames", str(K_FRAMES))
        cmds[f"fsd_{name}"] = cli("skills", "eval-fsd", str(run), str(held_ds), "--json", "--limit", "256")
    run_parallel({k: v for k, v in cmds.items() if k.startswith("extract")}, out / "logs", env)
    run_parallel({k: v for k, v in cmds.items() if k.startswith("fsd")}, out / "logs", env)
    from uniskill_data.robosuite.catalog import TASKS
    from uniskill_training.evaluate import plot

    robot_tasks = {TASKS["Lift"].instruction, TASKS["Door"].instruction}
    results = {"config": {"episodes": args.episodes, "heldout": args.heldout, "size": args.size,
                          "steps": args.steps, "arms": arms, "datasets": len(jobs), "init": "random",
                          "k_frames": K_FRAMES, "overrides": args.overrides},
               "demos": recorded, "runs": {}}
    for name, run in runs.items():
        fsd_log = (out / "logs" / f"fsd_{name}.log").read_text()
        fsd = json.loads(fsd_log[fsd_log.index("{"):])
        results["runs"][name] = {"train": train_metrics(run), "skills": skill_scores(out / f"z_{name}.parquet", robot_tasks),
                                 "fsd": fsd}
        plot(out / f"z_{name}.parquet", out / f"tsne_{name}.png", label="language", max_points=1000)
    timings["eval_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    results["timings"] = timings
    results["invocations"] = log_timings(out, timings)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    say(f"results: {out / 'results.json'}")
    print(table(results))


def log_timings(out: Path, timings: dict) -> list[dict]:
    """Each invocation's stage times, appended: a resumed proof reports every run it took."""
    with open(out / "timings.jsonl", "a") as f:
        f.write(json.dumps({"at": time.strftime("%Y-%m-%dT%H:%M:%S"), **timings}) + "\n")
    return [json.loads(x) for x in (out / "timings.jsonl").read_text().splitlines() if x.strip()]


def table(r: dict) -> str:
    lines = ["| isd.depth | task acc (frame / episode-mean) | chance | robot acc, Lift+Door (frame / ep-mean) | "
             "chance | FSD PSNR | copy PSNR | steps | data wait |", "|---|---|---|---|---|---|---|---|---|"]
    for name, v in r["runs"].items():
        t, rb, f, tr = v["skills"]["task"], v["skills"]["robot_lift_door"], v["fsd"], v["train"]
        lines.append(
            f"| {'true' if name == 'depth' else 'false'} | {t['per_frame']['accuracy']:.3f} / "
            f"{t['episode_mean']['accuracy']:.3f} | {t['per_frame']['chance']:.3f} | "
            f"{rb['per_frame']['accuracy']:.3f} / {rb['episode_mean']['accuracy']:.3f} | {rb['per_frame']['chance']:.3f} | "
            f"{f['fsd']['psnr']:.2f} | {f['copy_baseline']['psnr']:.2f} | {tr.get('steps')} | {100 * tr.get('data_wait', 0):.1f} % |")
    for tm in r["invocations"]:
        parts = ", ".join(f"{k[:-2]} {v / 60:.1f}" for k, v in tm.items() if k.endswith("_s") and k != "total_s")
        lines.append(f"\ninvocation at {tm['at']}: {parts} min")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
