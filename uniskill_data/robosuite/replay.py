"""Replaying a recorded episode: rebuild the environment from ``meta/robosuite_env.json``,
reset with the episode's seed, check the start state against the recorded one, send the
recorded actions and ask the environment whether the task succeeded."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uniskill_data.robosuite.envs import EnvSpec, RobosuiteError, make_env
from uniskill_data.robosuite.record import ENV_FILE, EPISODES_FILE
from uniskill_data.robosuite.rollout import replay_actions


@dataclass(frozen=True)
class ReplayResult:
    episode: int
    seed: int
    steps: int
    success: bool
    reset_drift: float  # max |seeded reset state - recorded start state| (the start is then restored)
    final_drift: float  # max |replayed final state - recorded final state|; 0 = deterministic


def load_env_spec(root: Path) -> EnvSpec:
    path = root / ENV_FILE
    if not path.is_file():
        raise RobosuiteError(f"{path} is missing: {root} is not a dataset written by `uniskill-data robosuite-demos`")
    return EnvSpec.model_validate(json.loads(path.read_text())["env_spec"])


def load_episode_row(root: Path, episode: int) -> dict:
    rows = [json.loads(line) for line in (root / EPISODES_FILE).read_text().splitlines() if line.strip()]
    for row in rows:
        if row["episode_index"] == episode:
            return row
    raise RobosuiteError(f"episode {episode} is not in {root / EPISODES_FILE}; it holds episodes 0..{len(rows) - 1}")


def load_actions(root: Path, episode: int) -> np.ndarray:
    """The episode's ``action`` column, in frame order, from the dataset's parquet files."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    tables = []
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path, columns=["episode_index", "frame_index", "action"])
        tables.append(table.filter(pc.equal(table["episode_index"], episode)))
    rows = [r for t in tables for r in zip(t["frame_index"].to_pylist(), t["action"].to_pylist())]
    if not rows:
        raise RobosuiteError(f"no frames of episode {episode} in {root / 'data'}")
    rows.sort(key=lambda r: r[0])
    return np.asarray([a for _, a in rows], dtype=np.float32).astype(np.float64)


def replay_episode(root: str | Path, episode: int) -> ReplayResult:
    root = Path(root)
    spec = load_env_spec(root).model_copy(update={"render": False})  # physics only: no images needed
    row = load_episode_row(root, episode)
    actions = load_actions(root, episode)
    env = make_env(spec)
    try:
        replay = replay_actions(
            env, row["seed"], np.asarray(row["initial_state"]), np.asarray(row["final_state"]), actions
        )
    finally:
        env.close()
    return ReplayResult(episode, row["seed"], len(actions), replay.success, replay.reset_drift, replay.final_drift)
