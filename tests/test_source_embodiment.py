"""Embodiment defaults per format: fixed where the format fixes it, required where it varies,
and for LeRobot the ``robot_type`` its own writer puts in ``meta/info.json``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.fixtures.formats import libero as libero_fixture
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError
from uniskill_data.sources.libero import LiberoSource

FIXED = {"ssv2": "human", "h2o": "human", "droid": "franka", "libero": "franka", "bridge": "widowx"}


def embodiment_of(entry: dict) -> str:
    return load_pipeline(data={"sources": [entry]}).sources[0].embodiment


@pytest.mark.parametrize("kind", sorted(FIXED))
def test_formats_that_fix_the_embodiment_default_to_it(kind, tmp_path):
    assert embodiment_of({"kind": kind, "path": str(tmp_path)}) == FIXED[kind]
    assert embodiment_of({"kind": kind, "path": str(tmp_path), "embodiment": "ur5e"}) == "ur5e"  # still overridable


@pytest.mark.parametrize("kind", ["video_folder", "rosbag"])
def test_formats_that_do_not_fix_it_require_it(kind, tmp_path):
    with pytest.raises(ConfigError, match=rf"sources\[0\] \({kind}\): embodiment: .*required for `{kind}`"):
        load_pipeline(data={"sources": [{"kind": kind, "path": str(tmp_path)}]})
    with pytest.raises(ConfigError, match="embodiment: .*must not be empty"):
        load_pipeline(data={"sources": [{"kind": kind, "path": str(tmp_path), "embodiment": " "}]})


def _lerobot_dataset(root, robot_type):
    """An (empty) dataset made by lerobot's own writer, which records ``robot_type``."""
    pytest.importorskip("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {"observation.images.top": {"dtype": "video", "shape": (32, 32, 3), "names": ["height", "width", "channel"]}}
    LeRobotDataset.create(repo_id="test/embodiment", root=root, fps=10, features=feats, robot_type=robot_type,
                          use_videos=True)
    return root


@pytest.mark.timeout(300)  # the first lerobot import in a process takes ~20 s of CPU
def test_lerobot_defaults_to_info_json_robot_type(tmp_path):
    root = _lerobot_dataset(tmp_path / "ds", "koch")
    assert json.loads((root / "meta/info.json").read_text())["robot_type"] == "koch"
    assert embodiment_of({"kind": "lerobot", "path": str(root)}) == "koch"
    assert embodiment_of({"kind": "lerobot", "path": str(root), "embodiment": "human"}) == "human"


@pytest.mark.timeout(300)
def test_lerobot_without_robot_type_requires_it(tmp_path):
    root = _lerobot_dataset(tmp_path / "ds", None)
    with pytest.raises(ConfigError, match=r"embodiment: .*required for `lerobot` sources \(.*info.json has no robot_type\)"):
        load_pipeline(data={"sources": [{"kind": "lerobot", "path": str(root)}]})
    with pytest.raises(ConfigError, match=r"required for `lerobot` sources \(no readable .*info.json"):
        load_pipeline(data={"sources": [{"kind": "lerobot", "path": str(tmp_path / "missing")}]})


def test_the_default_reaches_every_episode(tmp_path):
    info = libero_fixture.write_fixture(tmp_path)
    cfg = load_pipeline(data={"sources": [{"kind": "libero", "path": info["options"]["path"]}]})
    src = LiberoSource(cfg.sources[0])
    eps = [src.open_episode(r) for r in src.list_episodes()]
    assert len(eps) == len(info["episodes"]) and {e.embodiment for e in eps} == {"franka"}
    assert cfg.resolved()["sources"][0]["embodiment"] == "franka"  # and the manifest's resolved pipeline
    assert np.all([e.num_frames > 0 for e in eps])
