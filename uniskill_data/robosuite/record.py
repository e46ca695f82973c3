"""Recording scripted robosuite demos as a LeRobot v3.0 dataset, with lerobot's own writer
(``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``).

Frames go to lerobot while an attempt runs (its image writer threads overlap PNG writing with
the simulation); a failed attempt's buffer is discarded. What lerobot has no field for, the
environment and each episode's seed and start state, goes to two side files under ``meta/``:

- ``meta/robosuite_env.json``: the ``EnvSpec`` (robosuite.make arguments, controller config),
  the GL backend and package versions;
- ``meta/robosuite_episodes.jsonl``: one line per kept episode: index, seed, steps, the
  state-machine phases and the MuJoCo state right after reset.

With ``depth=True`` each camera's depth is recorded too, as ``observation.depth.<camera>``: an
``image`` feature of shape (H, W, 1), uint16 millimetres of metric z-depth (distance along the
camera axis), marked ``info: {is_depth_map: true, depth_unit: mm}`` as lerobot 0.6.1 marks depth.
lerobot writes single-channel uint16 images as 16-bit TIFFs embedded in the data parquet, so the
stored value is exact to the millimetre (the rounding, at most 0.5 mm); lerobot's depth *video*
path was not chosen because it quantises to 12-bit log codes. 65535 means "at or beyond 65.535
m" (MuJoCo's far plane, e.g. the sky); MuJoCo never leaves a pixel without depth, so 0 never
occurs. The metric value comes from robosuite's own ``get_real_depth_map`` on MuJoCo's
normalised z-buffer; robosuite flips the buffer's rows with the RGB (``IMAGE_CONVENTION``
``opencv``), so depth row 0 is the top of the picture, as in the video.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uniskill_data.errors import MissingDependencyError
from uniskill_data.robosuite.catalog import ENV_FILE, EPISODES_FILE
from uniskill_data.robosuite.envs import (
    CONTROL_FREQ,
    TASKS,
    EnvSpec,
    RobosuiteError,
    check_demo_args,
    check_demo_out,
    env_spec,
    make_env,
    select_gl_backend,
)
from uniskill_data.robosuite.rollout import run_attempt

log = logging.getLogger(__name__)

ACTION_NAMES = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper"]
DEPTH_PREFIX = "observation.depth."  # + camera: uint16 mm depth image (see the module docstring)
DEPTH_UNIT_M = 1e-3  # one stored step, in metres
DEPTH_MAX_CODE = 65535  # "at or beyond 65.535 m"


@dataclass(frozen=True)
class DemoReport:
    task: str
    robot: str
    attempts: int
    successes: int
    frames: int
    root: Path

    @property
    def success_rate(self) -> float:
        return self.successes / self.attempts if self.attempts else 0.0


def repo_id(task: str, robot: str) -> str:
    return f"uniskill/robosuite_{task.lower()}_{robot.lower()}"


def state_vector(obs: dict) -> np.ndarray:
    """eef position (3), eef quaternion xyzw (4), gripper joint positions, arm joint positions."""
    return np.concatenate(
        [obs["robot0_eef_pos"], obs["robot0_eef_quat"], obs["robot0_gripper_qpos"], obs["robot0_joint_pos"]]
    ).astype(np.float32)


def _features(spec: EnvSpec, obs: dict) -> dict:
    n_grip, n_joint = len(obs["robot0_gripper_qpos"]), len(obs["robot0_joint_pos"])
    state_names = (
        ["eef_x", "eef_y", "eef_z", "eef_qx", "eef_qy", "eef_qz", "eef_qw"]
        + [f"gripper_{i}" for i in range(n_grip)]
        + [f"joint_{i}" for i in range(n_joint)]
    )
    features = {
        f"observation.images.{camera}": {
            "dtype": "video",
            "shape": (spec.size, spec.size, 3),
            "names": ["height", "width", "channels"],
        }
        for camera in spec.cameras
    }
    for camera in spec.cameras if spec.depth else ():
        features[DEPTH_PREFIX + camera] = {
            "dtype": "image",
            "shape": (spec.size, spec.size, 1),
            "names": ["height", "width", "channels"],
            "info": {"is_depth_map": True, "depth_unit": "mm"},
        }
    features["observation.state"] = {"dtype": "float32", "shape": (len(state_names),), "names": state_names}
    features["action"] = {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": ACTION_NAMES}
    return features


def restore_normal_scheduling() -> None:
    """libsvtav1 (lerobot's AV1 encoder, through PyAV) switches the threads that call it to
    real-time SCHED_FIFO when run as root. Every process started afterwards inherits that, and a
    spinning real-time child starves a small machine (it hung the test suite). Put every thread
    of this process back on the normal policy after encoding."""
    if not hasattr(os, "sched_setscheduler"):
        return
    for tid in os.listdir("/proc/self/task") if os.path.isdir("/proc/self/task") else [0]:
        try:
            if os.sched_getscheduler(int(tid)) != os.SCHED_OTHER:
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        except OSError:  # a thread that ended meanwhile, or no permission: nothing to restore
            pass


def depth_mm(sim, zbuffer: np.ndarray) -> np.ndarray:
    """MuJoCo's normalised z-buffer (H, W, 1) in [0, 1] -> uint16 millimetres (H, W, 1), through
    robosuite's own conversion (near and far planes from the model's extent)."""
    from robosuite.utils.camera_utils import get_real_depth_map

    metres = get_real_depth_map(sim, np.asarray(zbuffer, dtype=np.float64))
    return np.clip(np.rint(metres / DEPTH_UNIT_M), 0, DEPTH_MAX_CODE).astype(np.uint16).reshape(zbuffer.shape[:2] + (1,))


def import_lerobot_dataset():
    """lerobot's dataset module needs its `dataset` extra (datasets, pandas, jsonlines) and
    PyAV < 16 (it uses ``av.option`` and ``Codec.descriptor``, which PyAV 16 removed)."""
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except (ImportError, AttributeError) as exc:
        import av

        raise MissingDependencyError(
            f"lerobot's LeRobotDataset cannot be imported ({type(exc).__name__}: {exc}); it needs "
            f"pip install 'lerobot[dataset]==0.6.1' with av>=15,<16 (installed av {av.__version__})"
        ) from exc
    return LeRobotDataset


def record_demos(
    task: str,
    robot: str,
    episodes: int,
    out: str | Path,
    *,
    seed: int = 0,
    cameras: list[str] = ("agentview", "robot0_eye_in_hand"),
    size: int = 128,
    max_steps: int | None = None,
    max_attempts: int | None = None,
    depth: bool = False,
) -> DemoReport:
    """Run seeded scripted attempts until ``episodes`` succeed (or ``max_attempts``, default
    3 x episodes + 5, run out) and write the successful ones to a LeRobot dataset at ``out``.
    ``depth``: also record each camera's metric depth (``observation.depth.<camera>``)."""
    root = Path(out)
    # Everything checkable is checked before lerobot and robosuite are imported (seconds).
    check_demo_args(task, robot, cameras=list(cameras), size=size)
    if episodes < 1:
        raise RobosuiteError(f"--episodes must be at least 1, got {episodes}")
    check_demo_out(root)
    LeRobotDataset = import_lerobot_dataset()
    os.environ.setdefault("SVT_LOG", "1")  # libsvtav1 (lerobot's encoder) prints its config otherwise
    spec = env_spec(task, robot, cameras=list(cameras), size=size, render=True, model_seed=seed,
                    depth=depth)
    instruction = TASKS[task].instruction
    max_steps = max_steps or TASKS[task].horizon
    max_attempts = max_attempts or 3 * episodes + 5
    env = make_env(spec)
    probe = env.reset()
    if root.exists():
        root.rmdir()  # lerobot creates the root itself and refuses an existing one
    dataset = LeRobotDataset.create(
        repo_id=repo_id(task, robot),
        fps=CONTROL_FREQ,
        features=_features(spec, probe),
        root=root,
        robot_type=robot.lower(),
        use_videos=True,
        image_writer_threads=2,
    )

    def add(obs: dict, action: np.ndarray) -> None:
        frame = {f"observation.images.{c}": obs[f"{c}_image"] for c in spec.cameras}
        for c in spec.cameras if spec.depth else ():
            frame[DEPTH_PREFIX + c] = depth_mm(env.sim, obs[f"{c}_depth"])
        frame["observation.state"] = state_vector(obs)
        frame["action"] = action.astype(np.float32)
        frame["task"] = instruction
        dataset.add_frame(frame)

    kept: list[dict] = []
    attempts = frames = 0
    try:
        while len(kept) < episodes and attempts < max_attempts:
            attempt_seed = seed + attempts
            attempts += 1
            attempt = run_attempt(env, task, attempt_seed, max_steps, on_step=add)
            outcome = "success" if attempt.success else "failure"
            log.info("%s/%s seed %d: %s in %d steps", task, robot, attempt_seed, outcome, attempt.steps)
            if not attempt.success or attempt.steps == 0:
                if dataset.writer.image_writer is not None:
                    dataset.writer.image_writer.wait_until_done()
                dataset.clear_episode_buffer(delete_images=True)
                continue
            dataset.save_episode()
            restore_normal_scheduling()
            frames += attempt.steps
            kept.append(
                {
                    "episode_index": len(kept),
                    "seed": attempt_seed,
                    "steps": attempt.steps,
                    "phases": attempt.phases,
                    "initial_state": attempt.initial_state.tolist(),
                    "final_state": attempt.final_state.tolist(),
                }
            )
    finally:
        dataset.finalize()
        restore_normal_scheduling()
        env.close()
    if not kept:
        shutil.rmtree(root, ignore_errors=True)
        raise RobosuiteError(
            f"no successful {task} episode for {robot} in {attempts} attempts (seeds {seed}..{seed + attempts - 1}); "
            "raise --max-steps or try another --seed"
        )
    _remove_empty_dirs(root / "images")  # lerobot's PNG staging area, emptied by its encoder
    _write_side_files(root, spec, kept)
    for camera, codec in written_codecs(root).items():
        log.info("%s: video codec written: %s", camera, codec)
    return DemoReport(task, robot, attempts, len(kept), frames, root)


def written_codecs(root: Path) -> dict[str, str]:
    """The codec of each camera's first video file as the file itself says (PyAV's probe), not
    what lerobot announced: lerobot logs "Using video codec" for configs it never encodes with."""
    import av

    out = {}
    for camera_dir in sorted((root / "videos").glob("*")):
        files = sorted(camera_dir.glob("chunk-*/file-*.mp4"))
        if files:
            with av.open(str(files[0])) as container:
                codec = container.streams.video[0].codec_context.codec
                out[camera_dir.name] = codec.canonical_name
    return out


def _remove_empty_dirs(path: Path) -> None:
    if not path.is_dir():
        return
    for child in path.iterdir():
        _remove_empty_dirs(child)
    if not any(path.iterdir()):
        path.rmdir()


def _write_side_files(root: Path, spec: EnvSpec, kept: list[dict]) -> None:
    import mujoco
    import robosuite

    env_info = {
        "env_spec": spec.model_dump(mode="json"),
        "gl_backend": select_gl_backend(),
        "robosuite_version": robosuite.__version__,
        "mujoco_version": mujoco.__version__,
    }
    (root / ENV_FILE).write_text(json.dumps(env_info, indent=2) + "\n")
    with (root / EPISODES_FILE).open("w") as f:
        for row in kept:
            f.write(json.dumps(row) + "\n")
