"""robosuite scripted demos: record one short episode per task with real robosuite rendering and
lerobot's own writer, load it back with LeRobotDataset, check the pictures are upright, and
replay it bit for bit. Kept small (64 px, one episode each) for CI on two CPU cores."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uniskill_data.cli import main
from uniskill_data.errors import UniskillError
from uniskill_data.robosuite import envs
from uniskill_data.robosuite.envs import ROBOTS, TASKS, RobosuiteError, env_spec

SIZE = 64
CAMERAS = ["agentview", "robot0_eye_in_hand"]


def _lerobot_dataset_class():
    from uniskill_data.errors import MissingDependencyError
    from uniskill_data.robosuite.record import import_lerobot_dataset

    try:
        return import_lerobot_dataset()
    except MissingDependencyError as exc:
        pytest.skip(f"lerobot's dataset module is unusable here: {exc}")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One successful Panda episode per task, recorded once for the module."""
    _lerobot_dataset_class()
    from uniskill_data.robosuite.record import record_demos

    out = {}
    for task in TASKS:
        root = tmp_path_factory.mktemp("demos") / task
        report = record_demos(task, "Panda", 1, root, seed=0, cameras=CAMERAS, size=SIZE, max_attempts=3)
        out[task] = report
    return out


@pytest.mark.parametrize("task", list(TASKS))
def test_dataset_loads_with_lerobot(recorded, task):
    LeRobotDataset = _lerobot_dataset_class()
    from uniskill_data.robosuite.record import repo_id

    report = recorded[task]
    ds = LeRobotDataset(repo_id=repo_id(task, "Panda"), root=report.root)
    assert ds.fps == 20
    assert ds.num_episodes == 1
    assert ds.num_frames == report.frames > 0
    assert ds.meta.video_keys == [f"observation.images.{c}" for c in CAMERAS]
    # Panda: eef pos 3 + quat 4 + 2 finger joints + 7 arm joints
    assert tuple(ds.features["observation.state"]["shape"]) == (16,)
    assert tuple(ds.features["action"]["shape"]) == (7,)
    info = json.loads((report.root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert len(list((report.root / "videos").rglob("*.mp4"))) == len(CAMERAS)  # one video per camera
    frame = ds[ds.num_frames - 1]
    for camera in CAMERAS:
        assert tuple(frame[f"observation.images.{camera}"].shape) == (3, SIZE, SIZE)
    assert frame["task"] == TASKS[task].instruction
    actions = np.stack([ds[i]["action"].numpy() for i in range(ds.num_frames)])
    assert np.all(np.abs(actions) <= 1.0)
    assert set(np.unique(actions[:, 6])) <= {-1.0, 0.0, 1.0}  # gripper open/hold/close as sent


def test_images_are_upright(recorded):
    """agentview looks at the white table from the front and above: the table fills the bottom
    of an upright picture, the grey wall and the robot the top."""
    LeRobotDataset = _lerobot_dataset_class()
    from uniskill_data.robosuite.record import repo_id

    ds = LeRobotDataset(repo_id=repo_id("Lift", "Panda"), root=recorded["Lift"].root)
    image = ds[0]["observation.images.agentview"].numpy()  # C, H, W in [0, 1]
    top, bottom = image[:, : SIZE // 4].mean(), image[:, -SIZE // 4 :].mean()
    assert bottom > top + 0.2, f"bottom rows {bottom:.2f} not brighter than top rows {top:.2f}: image upside down?"


@pytest.mark.parametrize("task", list(TASKS))
def test_replay_reproduces_success(recorded, task):
    from uniskill_data.robosuite.replay import replay_episode

    result = replay_episode(recorded[task].root, 0)
    assert result.success
    assert result.steps == recorded[task].frames
    assert result.final_drift == 0.0  # bit-identical physics


def test_side_files_describe_the_episode(recorded):
    root = recorded["Door"].root
    env_info = json.loads((root / "meta/robosuite_env.json").read_text())
    assert env_info["env_spec"]["robot"] == "Panda"
    assert env_info["env_spec"]["controller"] == "OSC_POSE"
    assert env_info["env_spec"]["control_freq"] == 20
    assert env_info["gl_backend"] in ("egl", "osmesa")
    rows = [json.loads(line) for line in (root / "meta/robosuite_episodes.jsonl").read_text().splitlines()]
    assert [r["episode_index"] for r in rows] == [0]
    assert rows[0]["steps"] == recorded["Door"].frames
    assert not (root / "images").exists()  # lerobot's PNG staging dir is cleaned up


def test_replay_cli_reports_success(recorded, capsys):
    assert main(["robosuite-replay", str(recorded["Lift"].root), "--episode", "0"]) == 0
    assert "success" in capsys.readouterr().out
    assert main(["robosuite-replay", str(recorded["Lift"].root), "--episode", "5"]) == 2
    assert "episode 5 is not in" in capsys.readouterr().err


def test_bad_task_and_robot_names_are_clear(tmp_path, capsys):
    with pytest.raises(RobosuiteError) as err:
        env_spec("Lfit", "Panda", cameras=CAMERAS, size=SIZE)
    assert isinstance(err.value, UniskillError)
    assert "'Lfit'" in str(err.value) and all(t in str(err.value) for t in TASKS)
    with pytest.raises(RobosuiteError) as err:
        env_spec("Lift", "Baxter", cameras=CAMERAS, size=SIZE)
    assert "'Baxter'" in str(err.value) and all(r in str(err.value) for r in ROBOTS)
    with pytest.raises(RobosuiteError, match="frontview2"):
        env_spec("Lift", "Panda", cameras=["frontview2"], size=SIZE)
    code = main(["robosuite-demos", "--task", "Lift", "--robot", "Baxter", "--episodes", "1", "--out", str(tmp_path / "x")])
    assert code == 2
    assert "unknown robot 'Baxter'" in capsys.readouterr().err


def test_missing_gl_names_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(envs, "_gl_backend", None)
    monkeypatch.setattr(envs.sys, "modules", {k: v for k, v in envs.sys.modules.items() if k != "mujoco"})
    monkeypatch.setattr(envs, "_probe_gl", lambda backend: f"cannot open {backend} display")
    with pytest.raises(RobosuiteError) as err:
        envs.select_gl_backend()
    message = str(err.value)
    assert "libegl1 libegl-mesa0 libgl1-mesa-dri" in message and "libosmesa6" in message
    assert "cannot open egl display" in message


def test_pipeline_reads_the_demos_through_the_lerobot_source(recorded):
    """pipelines/robosuite_multirobot.yaml is valid, and its source kind reads a recorded dataset:
    one episode per camera key, 20 fps, the task string, actions and state per frame."""
    from pathlib import Path

    from uniskill_data.config import load_pipeline
    from uniskill_data.sources import source_class

    pipeline = load_pipeline(Path(__file__).resolve().parents[1] / "pipelines" / "robosuite_multirobot.yaml")
    assert {s.embodiment for s in pipeline.sources} == {r.lower() for r in ROBOTS}
    entry = pipeline.sources[0]
    cls = source_class(entry.kind)
    options = entry.model_copy(update={"path": str(recorded["Lift"].root)})
    refs = list(cls(options).list_episodes())
    assert len(refs) == 1
    episode = cls(options).open_episode(refs[0])
    frames = list(episode.iter_frames())
    assert len(frames) == recorded["Lift"].frames
    assert frames[0].shape == (SIZE, SIZE, 3)
    assert episode.fps == pytest.approx(20.0)
    assert episode.language == TASKS["Lift"].instruction
    assert episode.actions.shape == (len(frames), 7)
    assert episode.state.shape == (len(frames), 16)


@pytest.mark.timeout(300)
def test_recording_leaves_the_process_on_normal_scheduling(tmp_path):
    """lerobot's AV1 encoder makes its calling thread real-time (SCHED_FIFO) when run as root;
    recording must hand the process back on the normal policy (children inherit it)."""
    import os

    from uniskill_data.robosuite.record import record_demos

    record_demos("Lift", "Panda", 1, tmp_path / "d", size=32, cameras=["agentview"])
    tasks = os.listdir("/proc/self/task")
    assert all(os.sched_getscheduler(int(t)) == os.SCHED_OTHER for t in tasks if os.path.exists(f"/proc/self/task/{t}"))


def test_a_size_the_av1_encoder_cannot_take_is_refused_up_front(tmp_path):
    from uniskill_data.robosuite.record import record_demos

    with pytest.raises(RobosuiteError, match="32..1024"):
        record_demos("Lift", "Panda", 1, tmp_path / "d", size=24, cameras=["agentview"])
