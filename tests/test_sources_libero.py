"""libero: LIBERO task HDF5 files, frames stored with OpenGL's bottom-up rows and emitted upright
(rows flipped, never mirrored). The real-render check is tests/test_libero_render.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.fixtures.formats import libero as fixture
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.sources import Skipped
from uniskill_data.sources.libero import LiberoSource

KITCHEN = f"{fixture.SUITE}/{fixture.TASKS[0][0]}_demo.hdf5"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("libero")
    return root, fixture.write_fixture(root)


def source(root: Path, **options) -> LiberoSource:
    return LiberoSource(LiberoSource.Options(path=str(root), embodiment="franka", **options))


def test_demos_in_numeric_order_upright_frames(dataset):
    root, info = dataset
    src = source(root, chunk_frames=3)  # several chunks per demo
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == info["order"]
    assert [r.key.split("/")[2] for r in refs[:3]] == ["demo_0", "demo_2", "demo_10"]
    for ref in refs:
        ep = src.open_episode(ref)
        want = info["episodes"][ep.id]
        assert (ep.camera, ep.embodiment, ep.fps) == ("agentview", "franka", 20.0)
        assert ep.num_frames == want["num_frames"] and ep.language == want["language"]
        np.testing.assert_allclose(ep.timestamps, np.arange(ep.num_frames) / 20.0)
        frames = list(ep.iter_frames())
        assert [read_index(f) for f in frames] == list(range(ep.num_frames))
        assert {marker_corner(f) for f in frames} == {"top-left"}  # stored bottom-left, emitted upright
        assert all(f.flags["C_CONTIGUOUS"] and f.shape == (128, 128, 3) for f in frames)
        with h5py.File(ref.path) as f:
            demo = f[f"data/{ep.extra['demo']}"]
            assert marker_corner(demo["obs/agentview_rgb"][0]) == "bottom-left"
            np.testing.assert_array_equal(ep.actions, demo["actions"][()])
            np.testing.assert_array_equal(ep.state, np.c_[demo["obs/ee_states"][()], demo["obs/gripper_states"][()]])
        assert ep.actions.shape == (ep.num_frames, 7) and ep.state.shape == (ep.num_frames, 8)
        assert ep.extra["image_convention"] == "opengl" and ep.extra["first_done"] == ep.num_frames - 1


def test_eye_in_hand_single_file_and_state_keys(dataset):
    root, _ = dataset
    src = source(root / KITCHEN, cameras=["eye_in_hand"], state_keys=["joint_states", "gripper_states"])
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == [f"{Path(KITCHEN).name}/demo_{d}/eye_in_hand" for d in (0, 2, 10)]
    ep = src.open_episode(refs[1])
    assert ep.camera == "eye_in_hand" and ep.state.shape == (ep.num_frames, 9)
    assert marker_corner(next(ep.iter_frames())) == "top-left"


def test_opencv_convention_is_emitted_as_stored(tmp_path, dataset):
    path = tmp_path / "upright_demo.hdf5"
    shutil.copy(dataset[0] / KITCHEN, path)
    with h5py.File(path, "a") as f:
        f["data"].attrs["macros_image_convention"] = "opencv"
    ep = source(path).open_episode(next(iter(source(path).list_episodes())))
    assert marker_corner(next(ep.iter_frames())) == "bottom-left"  # the file said it was upright already
    assert ep.extra["stored_rows_flipped"] is False
    mirrored = source(path, orientation="rot180").open_episode(next(iter(source(path).list_episodes())))
    assert marker_corner(next(mirrored.iter_frames())) == "bottom-right"


@pytest.mark.parametrize("chunk", [1, 3, 64])
def test_rot180_is_openvlas_mirrored_convention(dataset, chunk):
    """orientation: rot180 = the stored OpenGL frame rotated 180 degrees = upright mirrored
    left-right, frame order kept whatever the chunking."""
    root, _ = dataset
    refs = list(source(root).list_episodes())[:2]
    for ref in refs:
        upright = list(source(root).open_episode(ref).iter_frames())
        ep = source(root, orientation="rot180", chunk_frames=chunk).open_episode(ref)
        frames = list(ep.iter_frames())
        assert [read_index(f[:, ::-1]) for f in frames] == list(range(ep.num_frames))
        assert {marker_corner(f) for f in frames} == {"top-right"}
        np.testing.assert_array_equal(np.stack(frames), np.stack(upright)[:, :, ::-1])
        assert all(f.flags["C_CONTIGUOUS"] for f in frames)
        assert ep.extra["orientation"] == "rot180" and ep.extra["stored_rows_flipped"] is True


def test_config_errors_name_the_key(dataset):
    root, _ = dataset
    base = {"kind": "libero", "path": str(root), "embodiment": "franka"}
    for entry, key in (({"cameras": ["wrist"]}, "cameras"), ({"chunk_frames": 0}, "chunk_frames"),
                       ({"flip": True}, "flip"), ({"orientation": "flipud"}, "orientation")):
        with pytest.raises(ConfigError, match=key):
            load_pipeline(data={"sources": [{**base, **entry}]})


@pytest.mark.parametrize(
    "damage, problem",
    [
        ("no_actions", "missing `data/demo_0/actions`"),
        ("short_actions", "`actions` has 3 rows but `obs/agentview_rgb` has 5 frames"),
        ("float_images", "expected uint8 \\(T, H, W, 3\\)"),
        ("no_state", "missing `data/demo_0/obs/ee_states`"),
        ("bad_problem_info", "problem_info is not JSON"),
    ],
)
def test_bad_demos_name_file_and_episode(tmp_path, dataset, damage, problem):
    path = tmp_path / "task_demo.hdf5"
    shutil.copy(dataset[0] / KITCHEN, path)
    with h5py.File(path, "a") as f:
        demo = f["data/demo_0"]
        if damage == "no_actions":
            del demo["actions"]
        elif damage == "short_actions":
            short = demo["actions"][:3]
            del demo["actions"]
            demo["actions"] = short
        elif damage == "float_images":
            imgs = demo["obs/agentview_rgb"][()].astype(np.float32)
            del demo["obs/agentview_rgb"]
            demo["obs/agentview_rgb"] = imgs
        elif damage == "no_state":
            del demo["obs/ee_states"]
        elif damage == "bad_problem_info":
            f["data"].attrs["problem_info"] = "{language_instruction: oops"
    src = source(path)
    ref = next(iter(src.list_episodes()))
    with pytest.raises(SourceError, match=problem) as err:
        list(src.open_episode(ref).iter_frames())
    assert err.value.path == str(path) and err.value.episode == "task_demo.hdf5/demo_0/agentview"


def test_truncated_and_foreign_files_are_skipped(tmp_path, dataset):
    root = tmp_path / "suite"
    root.mkdir()
    full = (dataset[0] / KITCHEN).read_bytes()
    (root / "a_truncated_demo.hdf5").write_bytes(full[: len(full) // 2])
    with h5py.File(root / "b_foreign.hdf5", "w") as f:
        f["x"] = np.zeros(3)
    shutil.copy(dataset[0] / KITCHEN, root / "c_good_demo.hdf5")
    listed = list(source(root).list_episodes())
    assert isinstance(listed[0], Skipped) and "truncated" in listed[0].reason
    assert listed[0].path.endswith("a_truncated_demo.hdf5")
    assert isinstance(listed[1], Skipped) and "no `data` group" in listed[1].reason
    assert [r.key for r in listed[2:]] == [f"c_good_demo.hdf5/demo_{d}/agentview" for d in (0, 2, 10)]


def test_observation_action_pairing_is_kept(tmp_path):
    """LIBERO's create_dataset.py stores, beside action_j, the observation env.step(action_j)
    returned (and drops the first 5 steps): frame k shows the result of actions[k]. The reader
    must keep that pairing: no shift, no dropped or padded row, state from the same obs."""
    path = tmp_path / "paired_demo.hdf5"
    fixture.write_task_file(path, "pick up the bowl", [0, 1], frames=7, size=128)
    with h5py.File(path, "a") as f:
        for demo in ("demo_0", "demo_1"):
            g = f[f"data/{demo}"]
            steps = g["actions"].shape[0]
            # Tag row k of every per-step array with k; the frames already encode k in their pixels.
            for key in ("actions", "obs/ee_states", "obs/gripper_states"):
                arr = g[key][()]
                arr[:, 0] = np.arange(steps)
                g[key][...] = arr
    src = source(path)
    for ref in src.list_episodes():
        ep = src.open_episode(ref)
        frames = list(ep.iter_frames())
        shown = [read_index(f) for f in frames]
        assert shown == list(range(ep.num_frames))
        assert ep.actions[:, 0].tolist() == shown  # action k beside the frame it produced
        assert ep.state[:, 0].tolist() == shown  # ee_states of that same observation
        assert ep.state[:, 6].tolist() == shown  # gripper_states, concatenated after ee_states (6)
        assert not np.isnan(ep.actions).any()  # every frame has its action: none invented, none dropped
        assert ep.extra["first_done"] == ep.num_frames - 1
