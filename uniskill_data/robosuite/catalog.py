"""The robosuite task, robot and camera catalogue and the checks of demo arguments, in plain
Python: the CLI imports only this module, so ``--help`` and a rejected argument never pay for
pydantic, numpy, robosuite, lerobot or torch."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uniskill_data.errors import UniskillError

ENV_FILE = "meta/robosuite_env.json"
EPISODES_FILE = "meta/robosuite_episodes.jsonl"

CONTROL_FREQ = 20  # Hz; also the fps of the recorded datasets
CONTROLLER = "OSC_POSE"
CAMERAS = ("agentview", "robot0_eye_in_hand")
ROBOTS = ("Panda", "Sawyer", "UR5e", "Kinova3", "IIWA", "Jaco")


class RobosuiteError(UniskillError):
    """A robosuite demo cannot be made or replayed; the message names the bad value."""


@dataclass(frozen=True)
class TaskSpec:
    env_name: str
    instruction: str  # the natural-language `task` string stored with every frame
    horizon: int  # default step budget of one scripted attempt
    env_kwargs: tuple[tuple[str, Any], ...] = ()


TASKS: dict[str, TaskSpec] = {
    "Lift": TaskSpec("Lift", "pick up the red cube", horizon=300),
    "Stack": TaskSpec("Stack", "stack the red cube on top of the green cube", horizon=400),
    "PickPlaceCan": TaskSpec("PickPlaceCan", "pick up the can and place it in its bin", horizon=500),
    "Door": TaskSpec("Door", "pull the door open by its handle", horizon=400, env_kwargs=(("use_latch", False),)),
}

GL_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}


def check_task(task: str) -> TaskSpec:
    if task not in TASKS:
        raise RobosuiteError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[task]


def check_robot(robot: str) -> str:
    if robot not in ROBOTS:
        raise RobosuiteError(f"unknown robot {robot!r}; valid robots: {', '.join(ROBOTS)}")
    return robot


def check_cameras(cameras: list[str]) -> list[str]:
    if not cameras:
        raise RobosuiteError(f"no camera given (--cameras); valid cameras: {', '.join(CAMERAS)}")
    bad = [c for c in cameras if c not in CAMERAS]
    if bad:
        raise RobosuiteError(f"unknown camera(s) {', '.join(map(repr, bad))}; valid cameras: {', '.join(CAMERAS)}")
    if len(set(cameras)) != len(cameras):
        raise RobosuiteError(f"camera listed twice in {','.join(cameras)} (--cameras)")
    return list(cameras)


def check_demo_args(task: str, robot: str, *, cameras: list[str], size: int, render: bool = True) -> TaskSpec:
    """Every argument that can be checked without robosuite: callers run this before the heavy
    imports (robosuite, lerobot, torch: 15-20 s), so a typo is answered at once."""
    spec = check_task(task)
    check_robot(robot)
    if render:
        check_cameras(cameras)
    # lerobot's AV1 encoder (libsvtav1) dies with SIGFPE below 26 px: refuse before it can.
    if size < 32 or size > 1024:
        raise RobosuiteError(f"image size {size} is out of range; use 32..1024 pixels (--size; lerobot's AV1 "
                             "encoder cannot encode smaller frames)")
    return spec


def check_demo_out(root) -> None:
    """``--out`` must be a new or empty directory (lerobot creates the dataset root itself)."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise RobosuiteError(f"--out {root} is a file; choose a new directory")
    if root.exists() and any(root.iterdir()):
        raise RobosuiteError(f"output directory {root} already exists and is not empty; choose a new --out")


def check_demo_dataset(root) -> Path:
    """A dataset written by ``robosuite-demos`` has its env side file."""
    root = Path(root)
    if not (root / ENV_FILE).is_file():
        raise RobosuiteError(f"{root / ENV_FILE} is missing: {root} is not a dataset written by `uniskill-data robosuite-demos`")
    return root
