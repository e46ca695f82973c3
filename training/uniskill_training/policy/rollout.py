"""``uniskill-data eval policy``: closed-loop rollouts in robosuite, conditioned on a prompt video.

The prompt gives the condition of every control step, as in the paper's appendix C: z_t =
ISD(P_t, P_min(t+k, last)) for the skill policy, the frame P_min(t+k, last) itself for GCBC.
At control step t the policy uses the prompt's condition t, and after the prompt's end its last
one. Rollouts run with the demos' own environment arguments (saved in the policy's checkpoint),
seeded with seeds the demos never used.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from uniskill_training.errors import TrainError

DEFAULT_SEED = 1_000_000  # robosuite-demos counts attempts up from --seed (default 0)


@dataclass
class Prompt:
    name: str
    frames: list[np.ndarray]  # uint8 (H, W, 3), as the prompt shows them


def prompts(path: str | Path, camera: str, episodes: list[int] | None = None) -> Iterator[Prompt]:
    """A video file, a folder of videos, or a LeRobot dataset (its ``camera`` stream, episodes
    ``episodes`` or all)."""
    from uniskill_training.policy.data import is_lerobot_dataset, lerobot_episodes

    path = Path(path)
    if is_lerobot_dataset(path):
        for e, frames, _ in lerobot_episodes(path, camera, episodes):
            yield Prompt(f"{path.name}/episode_{e}", frames)
        return
    from uniskill_data.sources.video_folder import VIDEO_EXTENSIONS
    from uniskill_data.video import video_episode

    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.rglob("*") if p.suffix.lower() in VIDEO_EXTENSIONS)
    else:
        raise TrainError(f"--prompt {path}: no such video, folder or LeRobot dataset")
    if not files:
        raise TrainError(f"--prompt {path}: no video files under this folder")
    for f in files:
        ep = video_episode(f, id=f.name, source="video", embodiment="unknown")
        yield Prompt(f.name, list(ep.frames()))


def conditions(model, frames: list[np.ndarray], k: int) -> torch.Tensor:
    """The condition of every prompt frame: z_t (skill) or the goal frame (GCBC), (T, ...)."""
    x = torch.stack([torch.from_numpy(np.ascontiguousarray(f)).permute(2, 0, 1) for f in frames]).float().div_(255)
    j = np.minimum(np.arange(len(frames)) + k, len(frames) - 1)  # I_min(t+k, last)
    if model.cfg.conditioning == "goal":
        return x[j]
    return torch.cat([model.skills(x[lo:lo + 64], x[j[lo:lo + 64]]) for lo in range(0, len(frames), 64)])


def evaluate(policy_path: str | Path, prompt: str | Path, *, task: str | None = None, robot: str | None = None,
             rollouts: int = 20, seed: int = DEFAULT_SEED, max_steps: int | None = None,
             prompt_episodes: list[int] | None = None, save_videos: str | Path | None = None,
             rerun: str | Path | None = None, progress: bool = True) -> dict:
    from tqdm import tqdm

    from uniskill_data.robosuite.catalog import TASKS
    from uniskill_data.robosuite.envs import EnvSpec, make_env
    from uniskill_data.robosuite.record import state_vector
    from uniskill_data.robosuite.rollout import reset
    from uniskill_training.policy.loop import load_policy

    model, state = load_policy(policy_path)
    cfg = model.cfg
    if state.get("env") is None:
        raise TrainError(f"{policy_path}: its demos carry no meta/robosuite_env.json, so the environment to roll out "
                         "in is unknown; train on robosuite-demos datasets")
    spec = EnvSpec.model_validate(state["env"]["env_spec"])
    camera = cfg.camera.rsplit(".", 1)[-1]
    if task or robot:
        from uniskill_data.robosuite.envs import env_spec

        spec = env_spec(task or spec.task, robot or spec.robot, cameras=[camera], size=spec.size)
    else:
        spec = spec.model_copy(update={"cameras": [camera]})
    _check_seeds(state["demos"], seed, rollouts)
    horizon = max_steps or TASKS[spec.task].horizon
    env = make_env(spec)
    results, steps_total = [], 0
    rec = _recording(rerun) if rerun is not None else None
    try:
        for p in prompts(prompt, cfg.camera, prompt_episodes):
            cond = conditions(model, p.frames, cfg.skill_k)
            bar = tqdm(range(rollouts), disable=not progress, desc=p.name, unit="rollout")
            for r in bar:
                obs = reset(env, seed + r)
                model.reset()
                frames, success, t = [], False, 0
                for t in range(horizon):
                    image = torch.from_numpy(np.ascontiguousarray(obs[f"{camera}_image"])).permute(2, 0, 1)[None].float() / 255
                    s = torch.from_numpy(state_vector(obs))[None]
                    if s.shape[1] != model.state_min.shape[0]:
                        raise TrainError(f"{spec.robot}'s state has {s.shape[1]} values but the policy was trained on "
                                         f"{model.state_min.shape[0]}: evaluate with the demos' robot")
                    c = cond[min(t, len(cond) - 1)][None]
                    action = model.act(image, s, c)[0].numpy().astype(np.float64)
                    if save_videos is not None or rec is not None:
                        frames.append(obs[f"{camera}_image"])
                    obs, _, _, _ = env.step(action)
                    if env._check_success():
                        success = True
                        break
                steps_total += t + 1
                results.append({"prompt": p.name, "seed": seed + r, "success": success, "steps": t + 1})
                if rec is not None:
                    _log_rollout(rec, f"rollouts/{_safe(p.name)}/seed_{seed + r}", frames, p.frames, success)
                if save_videos is not None:
                    _write_video(Path(save_videos) / f"{_safe(p.name)}_seed{seed + r}.mp4", frames, p.frames, spec.size)
                bar.set_postfix(success=f"{sum(x['success'] for x in results)}/{len(results)}")
    finally:
        env.close()
        if rec is not None:
            rec.flush()
            rec.disconnect()
    n = len(results)
    rate = sum(x["success"] for x in results) / n if n else 0.0
    per_prompt = {}
    for x in results:
        per_prompt.setdefault(x["prompt"], []).append(x["success"])
    return {"success_rate": rate, "stderr": math.sqrt(rate * (1 - rate) / n) if n else 0.0, "rollouts": n,
            "task": spec.task, "robot": spec.robot, "conditioning": cfg.conditioning, "seed": seed,
            "prompts": {k: {"success_rate": sum(v) / len(v), "rollouts": len(v)} for k, v in per_prompt.items()},
            "episodes": results}


def _check_seeds(demos: list[str], seed: int, rollouts: int) -> None:
    used = set()
    for root in demos:
        f = Path(root) / "meta" / "robosuite_episodes.jsonl"
        if f.is_file():
            used |= {json.loads(line)["seed"] for line in f.read_text().splitlines() if line.strip()}
    clash = sorted(used & set(range(seed, seed + rollouts)))
    if clash:
        raise TrainError(f"--seed {seed}: seeds {clash[:5]} made training demos; evaluate on unseen seeds "
                         f"(e.g. --seed {max(used) + 1})")


def _recording(path: str | Path):
    """A recording of its own (never rerun's global one, which would outlive the call), saved to ``path``."""
    import rerun as rr

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("uniskill-data-eval")
    rec.save(str(path))
    return rec


def _log_rollout(rec, root: str, frames: list[np.ndarray], prompt: list[np.ndarray], success: bool) -> None:
    """Each control step's camera frame beside the prompt frame it was conditioned on, on the
    ``step`` timeline, and the outcome."""
    import rerun as rr

    for t, f in enumerate(frames):
        rec.set_time("step", sequence=t)
        rec.log(f"{root}/camera", rr.Image(f))
        rec.log(f"{root}/prompt", rr.Image(prompt[min(t, len(prompt) - 1)]))
    rec.log(f"{root}/outcome", rr.TextDocument("success" if success else "failure"), static=True)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _write_video(path: Path, frames: list[np.ndarray], prompt: list[np.ndarray], size: int) -> None:
    """The rollout beside its prompt (the prompt frame of the same control step, then its last)."""
    import av
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=20)
        stream.width, stream.height, stream.pix_fmt = 2 * size, size, "yuv420p"
        for t, f in enumerate(frames):
            q = prompt[min(t, len(prompt) - 1)]
            if q.shape[:2] != (size, size):
                q = cv2.resize(q, (size, size), interpolation=cv2.INTER_AREA)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(np.concatenate([f, q], axis=1)), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)
