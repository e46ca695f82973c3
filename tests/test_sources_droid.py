"""droid: raw DROID trajectories (metadata JSON + trajectory.h5 + per-camera MP4s)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.fixtures.formats import droid as fixture
from tests.fixtures.formats._video import write_index_video
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.sources import Skipped
from uniskill_data.sources.droid import DroidSource

FIRST = "AUTOLab/success/2023-07-07/Fri_Jul__7_10:24:36_2023"  # ext1 <serial>.mp4 is side-by-side stereo
SECOND = "AUTOLab/success/2023-07-08/Sat_Jul__8_09:01:02_2023"  # ext1 MP4 one frame short (droid#54)
V = fixture.VERSION


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("droid")
    return root, fixture.write_fixture(root)


def source(root: Path, **options) -> DroidSource:
    return DroidSource(DroidSource.Options(path=str(root), embodiment="franka", **options))


def test_success_only_ext1_with_real_timestamps_actions_state(dataset):
    root, info = dataset
    src = source(root)  # droid_raw/, above the release-version folder 1.0.1/
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == list(info["episodes"])
    for ref in refs:
        ep = src.open_episode(ref)
        want = info["episodes"][ep.id]
        assert (ep.camera, ep.embodiment, ep.fps) == ("ext1", "franka", 15.0)
        assert ep.num_frames == want["num_frames"]
        np.testing.assert_allclose(ep.timestamps, want["timestamps"], atol=1e-9)
        assert ep.extra["timestamp_source"] == "camera_estimated_capture"
        assert ep.extra["container_fps"] == 60.0  # the MP4's nominal rate is not real time
        assert ep.language == want["language"] and ep.extra["uuid"] == want["uuid"]
        n = ep.num_frames
        with h5py.File(Path(ref.path) / "trajectory.h5") as f:
            assert len(f["action/cartesian_position"]) == want["steps"]
            np.testing.assert_array_equal(
                ep.actions, np.c_[f["action/cartesian_position"][:n], f["action/gripper_position"][:n]])
            np.testing.assert_array_equal(
                ep.state, np.c_[f["observation/robot_state/cartesian_position"][:n],
                                f["observation/robot_state/gripper_position"][:n]])
        frames = list(ep.iter_frames())
        assert [read_index(f) for f in frames] == list(range(ep.num_frames))
        assert {marker_corner(f) for f in frames} == {"top-left"}
        assert {f.shape for f in frames} == {(want["height"], want["width"], 3)}
        assert ep.extra.get("stereo") == ("left" if want["stereo"] else None)
        if want["truncated"]:
            assert ep.extra["truncated"] == {"video_frames": n, "trajectory_steps": n + 1, "kept": n}
            assert ep.extra["notices"] == ["truncated"]
        else:
            assert "truncated" not in ep.extra and "notices" not in ep.extra
        assert ep.extra["timestamps_json"]["compared"] == n and ep.extra["timestamps_json"]["disagree"] == 0
        assert ep.path.endswith(f"{fixture.SERIALS['ext1']}.mp4")


def test_cameras_failures_annotations_and_keys(dataset):
    root, info = dataset
    src = source(root, success_only=False, cameras=["wrist", "ext2"], annotations="aggregated-annotations.json",
                 action_keys=["action/joint_position", "action/gripper_position"])
    refs = list(src.list_episodes())
    assert len(refs) == 6 and refs[-1].key == "IPRL/failure/2023-05-15/Mon_May_15_00:51:15_2023/ext2"
    ep = src.open_episode(refs[-1])
    assert ep.path.endswith(f"{fixture.SERIALS['ext2']}.mp4") and ep.extra["outcome"] == "failure"
    assert ep.language == "open the laptop please"
    assert ep.extra["language_instructions"] == ["open the laptop please", "open the laptop"]
    assert ep.actions.shape == (ep.num_frames, 8)


def test_lab_folder_as_root(dataset):
    root, _ = dataset
    assert [r.key for r in source(root / V / "AUTOLab").list_episodes()][0] == f"{FIRST}/ext1"
    assert [r.key for r in source(root / V).list_episodes()] == [r.key for r in source(root).list_episodes()]


def _copy(root: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "droid"
    shutil.copytree(root, dst)
    return dst


def test_timestamp_fallbacks(tmp_path, dataset):
    root = _copy(dataset[0], tmp_path)
    h5 = root / V / FIRST / "trajectory.h5"
    with h5py.File(h5, "a") as f:
        del f[f"observation/timestamp/cameras/{fixture.SERIALS['ext1']}_estimated_capture"]
        step = f["observation/timestamp/control/step_start"][()]
    ep = source(root).open_episode(next(iter(source(root).list_episodes())))
    assert ep.extra["timestamp_source"] == "control_step_start"
    np.testing.assert_allclose(ep.timestamps, (step - step[0]) / 1000.0)
    with h5py.File(h5, "a") as f:
        del f["observation/timestamp/control/step_start"]
    ep = source(root).open_episode(next(iter(source(root).list_episodes())))
    assert ep.extra["timestamp_source"] == "nominal"
    np.testing.assert_allclose(ep.timestamps, np.arange(ep.num_frames) / 15.0)


def test_config_errors_name_the_key(dataset):
    root, _ = dataset
    base = {"kind": "droid", "path": str(root), "embodiment": "franka"}
    for entry, key in (({"cameras": ["left"]}, "cameras"), ({"success_only": "maybe"}, "success_only"),
                       ({"annotation": "x.json"}, "annotation"), ({"action_keys": []}, "action_keys")):
        with pytest.raises(ConfigError, match=key):
            load_pipeline(data={"sources": [{**base, **entry}]})


def _open_first(root: Path):
    src = source(root)
    ref = next(r for r in src.list_episodes() if not isinstance(r, Skipped))
    ep = src.open_episode(ref)
    list(ep.iter_frames())


@pytest.mark.parametrize(
    "damage, problem",
    [
        ("no_serial", "ext1_cam_serial"),
        ("no_video", "video .*missing"),
        ("truncated_h5", "not a readable HDF5"),
        ("no_action_key", "action/gripper_position"),
        ("short_video", "6 frames but trajectory.h5 has 9 steps"),
        ("length_mismatch", "trajectory_length is 99"),
        ("truncated_video", "not a readable video"),
        ("timestamps_short", "estimated_capture has 5 entries"),
    ],
)
def test_bad_inputs_name_file_and_episode(tmp_path, dataset, damage, problem):
    root = _copy(dataset[0], tmp_path)
    traj = root / V / FIRST
    meta_path = next(traj.glob("metadata_*.json"))
    meta = json.loads(meta_path.read_text())
    mp4 = traj / "recordings" / "MP4" / f"{fixture.SERIALS['ext1']}.mp4"
    h5 = traj / "trajectory.h5"
    if damage == "no_serial":
        del meta["ext1_cam_serial"]
        meta_path.write_text(json.dumps(meta))
    elif damage == "no_video":
        mp4.unlink()
    elif damage == "truncated_h5":
        h5.write_bytes(h5.read_bytes()[:2000])
    elif damage == "no_action_key":
        with h5py.File(h5, "a") as f:
            del f["action/gripper_position"]
    elif damage == "short_video":
        write_index_video(mp4, 6, 36, 64, 60, "libx264")  # 3 short: more than the 2 truncated
    elif damage == "length_mismatch":
        meta["trajectory_length"] = 99
        meta_path.write_text(json.dumps(meta))
    elif damage == "truncated_video":
        mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 2])
    elif damage == "timestamps_short":
        with h5py.File(h5, "a") as f:
            key = f"observation/timestamp/cameras/{fixture.SERIALS['ext1']}_estimated_capture"
            short = f[key][:5]
            del f[key]
            f[key] = short
    with pytest.raises(SourceError, match=problem) as err:
        _open_first(root)
    assert err.value.episode == f"{FIRST}/ext1"
    assert err.value.path and Path(err.value.path).is_relative_to(traj)


def test_incomplete_trajectory_is_skipped(tmp_path, dataset):
    root = _copy(dataset[0], tmp_path)
    next((root / V / FIRST).glob("metadata_*.json")).unlink()
    first = next(iter(source(root).list_episodes()))
    assert isinstance(first, Skipped) and "metadata" in first.reason and first.episode == FIRST


def test_stereo_serial_mp4_gives_its_left_view(dataset):
    root, info = dataset
    src = source(root)
    ep = src.open_episode(next(iter(src.list_episodes())))
    assert ep.id == f"{FIRST}/ext1" and ep.extra["stereo"] == "left"
    frames = list(ep.iter_frames())
    assert [read_index(f) for f in frames] == list(range(ep.num_frames))  # never the right view's i + 500
    assert all(f.shape == (36, 64, 3) and f.flags["C_CONTIGUOUS"] for f in frames)


def test_one_frame_short_video_is_truncated_not_dropped(dataset):
    root, info = dataset
    src = source(root)
    ref = next(r for r in src.list_episodes() if r.key == f"{SECOND}/ext1")
    ep = src.open_episode(ref)
    steps = info["episodes"][ref.key]["steps"]
    assert ep.num_frames == steps - 1 and len(ep.actions) == len(ep.state) == steps - 1
    assert len(list(ep.iter_frames())) == steps - 1
    assert ep.extra["truncated"]["video_frames"] == steps - 1 and ep.extra["notices"] == ["truncated"]


def test_longer_video_is_cut_to_the_trajectory(tmp_path, dataset):
    root = _copy(dataset[0], tmp_path)
    steps = dataset[1]["episodes"][f"{FIRST}/ext1"]["steps"]
    write_index_video(root / V / FIRST / "recordings/MP4" / f"{fixture.SERIALS['ext1']}.mp4", steps + 2, 36, 64, 60,
                      "libx264")
    src = source(root)
    ep = src.open_episode(next(iter(src.list_episodes())))
    assert ep.num_frames == steps and ep.extra["truncated"] == {"video_frames": steps + 2, "trajectory_steps": steps,
                                                                "kept": steps}
    assert [read_index(f) for f in ep.iter_frames()] == list(range(steps))


def test_timestamps_json_disagreement_is_reported(tmp_path, dataset):
    root = _copy(dataset[0], tmp_path)
    path = root / V / SECOND / "recordings/MP4" / f"{fixture.SERIALS['ext1']}_timestamps.json"
    stamps = json.loads(path.read_text())
    stamps[3] += 7
    path.write_text(json.dumps(stamps))
    src = source(root)
    ep = src.open_episode(next(r for r in src.list_episodes() if r.key == f"{SECOND}/ext1"))
    check = ep.extra["timestamps_json"]
    assert (check["disagree"], check["first_disagreement"], check["compared"]) == (1, 3, ep.num_frames)
    assert ep.extra["notices"] == ["truncated", "timestamps_json_disagree"]
    assert len(list(ep.iter_frames())) == ep.num_frames  # reported, nothing dropped
    path.write_text("{not json")
    with pytest.raises(SourceError, match="unreadable timestamps JSON") as err:
        src.open_episode(next(r for r in src.list_episodes() if r.key == f"{SECOND}/ext1"))
    assert err.value.path == str(path)


def test_release_root_versions(tmp_path, dataset):
    root = _copy(dataset[0], tmp_path)
    shutil.copytree(root / V, root / "1.0.0")
    skipped = list(source(root).list_episodes())
    assert len(skipped) == 1 and isinstance(skipped[0], Skipped)
    assert "1.0.0, 1.0.1" in skipped[0].reason and "point `path` at one of them" in skipped[0].reason
    assert [r.key for r in source(root / "1.0.0").list_episodes()][0] == f"{FIRST}/ext1"
    empty = tmp_path / "empty"
    (empty / "README").mkdir(parents=True)
    skipped = list(source(empty).list_episodes())
    assert "droid_raw/<version>/" in skipped[0].reason


@pytest.mark.timeout(180)
def test_build_counts_truncations_per_source(tmp_path, dataset):
    from uniskill_data.build import run_build

    root, info = dataset
    cfg = load_pipeline(data={
        "sources": [{"kind": "droid", "path": str(root), "embodiment": "franka"}],
        "pairs": {"k_frames": 2, "per_episode": 2}, "frames": {"size": 32},
    })
    manifest = run_build(cfg, tmp_path / "out", workers=1, progress=False)
    assert manifest.sources[0].episodes == 2 and not manifest.report.skipped
    assert manifest.sources[0].extra["notices"] == {"truncated": 1}
