"""bridge: BridgeData V2 raw trajectories, and the restricted unpickler that guards them."""

from __future__ import annotations

import builtins
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import bridge as fixture
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.safe_pickle import load_data_pickle
from uniskill_data.sources.bridge import BridgeSource


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bridge")
    return root, fixture.write_fixture(root)


def source(root: Path, **options) -> BridgeSource:
    return BridgeSource(BridgeSource.Options(path=str(root), embodiment="widowx", **options))


def test_trajectories_frames_timestamps_actions_state_language(dataset):
    root, info = dataset
    src = source(root)
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == info["order"]  # traj0, traj2, traj10
    for ref in refs:
        ep = src.open_episode(ref)
        want = info["episodes"][ep.id]
        assert (ep.camera, ep.embodiment, ep.fps) == ("images0", "widowx", 5.0)
        assert ep.num_frames == want["num_frames"] and ep.language == want["language"]
        np.testing.assert_allclose(ep.timestamps, want["timestamps"], atol=1e-9)
        assert ep.extra["timestamp_source"] == "obs_dict.time_stamp"
        # T-1 actions: row t is the command after frame t; the last frame has none (NaN).
        assert ep.actions.shape == (ep.num_frames, 7)
        np.testing.assert_allclose(ep.actions[:-1], want["actions"])
        assert np.isnan(ep.actions[-1]).all()
        np.testing.assert_array_equal(ep.state, want["state"])  # full_state when present (the converter's)
        assert ep.extra["state_key"] == want["state_key"]
        assert ep.extra["latency_shift"] == want["latency_shift"]
        assert ep.extra.get("notices", []) == (["latency_shift"] if want["latency_shift"] else [])
        frames = list(ep.iter_frames())
        assert [read_index(f) for f in frames] == list(range(ep.num_frames))
        assert {marker_corner(f) for f in frames} == {"top-left"}
        assert frames[0].shape == (want["height"], want["width"], 3)
    assert src.open_episode(refs[2]).language is None  # traj10 has no lang.txt
    early = src.open_episode(refs[3])  # 2021-06-28: before the latency fix, 5-D state, no full_state
    assert early.extra["latency_shift"] == 1 and early.state.shape == (early.num_frames, 5)
    assert early.extra["state_key"] == "state"
    assert early.language == fixture.EARLY_TASK and early.extra["language_lines"] == [fixture.EARLY_TASK]


def test_other_cameras_and_state_key(dataset):
    root, _ = dataset
    src = source(root, cameras=["images1"], state_key="state")
    ref = next(iter(src.list_episodes()))
    ep = src.open_episode(ref)
    assert ep.id.endswith("traj0/images1") and ep.camera == "images1" and ep.extra["state_key"] == "state"
    assert ep.state.shape == (ep.num_frames, 7)
    assert source(root, state_key=None).open_episode(ref).state is None
    # Root may also be a single trajectory folder.
    traj = Path(ref.path)
    assert [r.key for r in source(traj).list_episodes()] == ["traj0/images0"]


def test_config_errors_name_the_key(dataset):
    root, _ = dataset
    base = {"kind": "bridge", "path": str(root), "embodiment": "widowx"}
    for entry, key in (({"cameras": ["wrist"]}, "cameras"), ({"state_keys": ["state"]}, "state_keys")):
        with pytest.raises(ConfigError, match=key):
            load_pipeline(data={"sources": [{**base, **entry}]})


class _RunsShell:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class _RunsEval:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return builtins.eval, (f"open({str(self.marker)!r}, 'w').write('pwned')",)


@pytest.mark.parametrize(
    "payload, protocol, forbidden",
    [(_RunsShell, 2, r"(posix|os)\.system"), (_RunsEval, 2, r"__builtin__\.eval"), (_RunsEval, 4, r"builtins\.eval")],
)
def test_malicious_pickles_are_refused_and_never_run(tmp_path, dataset, payload, protocol, forbidden):
    root = tmp_path / "bridge"
    shutil.copytree(dataset[0], root)
    marker = tmp_path / "PWNED"
    src = source(root)
    ref = next(iter(src.list_episodes()))
    evil = Path(ref.path) / "obs_dict.pkl"
    evil.write_bytes(pickle.dumps({"state": np.zeros((6, 7)), "hook": payload(marker)}, protocol=protocol))
    with pytest.raises(SourceError, match=forbidden) as err:
        src.open_episode(ref)
    assert err.value.path == str(evil) and err.value.episode == ref.key
    assert "refused without running it" in str(err.value)
    assert not marker.exists()


def test_safe_pickle_admits_plain_data(tmp_path):
    data = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": [1, 2.5, "x", b"y", None, True],
            "c": (np.int64(3), np.float64(0.5)), "d": {frozenset({1}), 2}}  # object arrays: tests/test_safe_pickle.py
    for protocol in (2, 4, 5):
        path = tmp_path / f"p{protocol}.pkl"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
        back = load_data_pickle(path)
        np.testing.assert_array_equal(back["a"], data["a"])
        assert back["b"] == data["b"] and back["c"] == data["c"] and back["d"] == data["d"]
    path.write_bytes(path.read_bytes()[:30])
    with pytest.raises(SourceError, match="unreadable pickle"):
        load_data_pickle(path, episode="ep")


@pytest.mark.parametrize(
    "damage, problem",
    [
        ("no_obs_dict", "file not found"),
        ("truncated_pickle", "unreadable pickle"),
        ("few_actions", "4 actions for 6 frames"),
        ("short_time_stamp", "time_stamp has 3 entries"),
        ("short_state", "full_state has 2 rows"),
        ("frame_gap", "im_2.jpg missing"),
        ("bad_jpeg", "not a decodable image"),
        ("no_camera", "camera folder images5/ missing"),
    ],
)
def test_bad_inputs_name_file_and_episode(tmp_path, dataset, damage, problem):
    root = tmp_path / "bridge"
    shutil.copytree(dataset[0], root)
    camera = "images5" if damage == "no_camera" else "images0"
    src = source(root, cameras=[camera])
    ref = next(iter(src.list_episodes()))
    traj = Path(ref.path)
    obs = load_data_pickle(traj / "obs_dict.pkl")
    if damage == "no_obs_dict":
        (traj / "obs_dict.pkl").unlink()
    elif damage == "truncated_pickle":
        (traj / "policy_out.pkl").write_bytes((traj / "policy_out.pkl").read_bytes()[:100])
    elif damage == "few_actions":
        policy = load_data_pickle(traj / "policy_out.pkl")
        (traj / "policy_out.pkl").write_bytes(fixture.numpy1_pickle(policy[:4]))
    elif damage == "short_time_stamp":
        (traj / "obs_dict.pkl").write_bytes(fixture.numpy1_pickle({**obs, "time_stamp": obs["time_stamp"][:3]}))
    elif damage == "short_state":
        (traj / "obs_dict.pkl").write_bytes(fixture.numpy1_pickle({**obs, "full_state": obs["full_state"][:2]}))
    elif damage == "frame_gap":
        (traj / "images0" / "im_2.jpg").unlink()
    elif damage == "bad_jpeg":
        (traj / "images0" / "im_3.jpg").write_bytes(b"\xff\xd8 not really")
    with pytest.raises(SourceError, match=problem) as err:
        list(src.open_episode(ref).iter_frames())
    assert err.value.episode == ref.key and Path(err.value.path).is_relative_to(traj)
