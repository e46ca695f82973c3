"""h2o: H2O PNG sequences, whole sequences or action segments."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import h2o as fixture
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.sources import Skipped
from uniskill_data.sources.h2o import H2OSource


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("h2o")
    return root, fixture.write_fixture(root)


def source(root: Path, **options) -> H2OSource:
    return H2OSource(H2OSource.Options(path=str(root), embodiment="human", **options))


def test_sequences_default_to_the_egocentric_camera(dataset):
    root, info = dataset
    src = source(root)
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == info["order"]
    for ref in refs:
        ep = src.open_episode(ref)
        want = info["episodes"][ep.id]
        assert (ep.camera, ep.embodiment, ep.fps, ep.language) == ("cam4", "human", 30.0, None)
        assert ep.num_frames == want["num_frames"]
        np.testing.assert_allclose(ep.timestamps, np.arange(want["num_frames"]) / 30.0)
        frames = list(ep.iter_frames())
        assert [read_index(f) for f in frames] == list(range(want["num_frames"]))
        assert {marker_corner(f) for f in frames} == {"top-left"}  # BGR->RGB done: the marker is red
        assert ep.extra["subject"] == ref.key.split("/")[0]


def test_action_segments(dataset):
    root, info = dataset
    src = source(root, segments="train", cameras=["cam0", "cam4"])
    refs = list(src.list_episodes())
    assert [r.key for r in refs] == [
        "subject1/h1/0/cam0/action1", "subject1/h1/0/cam4/action1",
        "subject1/h1/0/cam0/action2", "subject1/h1/0/cam4/action2",
        "subject3/k2/1/cam0/action3", "subject3/k2/1/cam4/action3",
    ]
    ep = src.open_episode(refs[-1])  # segment 3: pour milk, frames 2..6 inclusive
    assert ep.language == "pour milk" and ep.camera == "cam4"
    assert ep.num_frames == 5 and list(ep.source_indices) == [2, 3, 4, 5, 6]
    np.testing.assert_allclose(ep.timestamps, np.arange(5) / 30.0)
    assert [read_index(f) for f in ep.iter_frames()] == [2, 3, 4, 5, 6]
    assert ep.extra["action_label"] == 23 and ep.extra["start_act"] == 2 and ep.extra["end_act"] == 6
    (val,) = [src for src in source(root, segments="val").list_episodes()]
    assert val.key == "subject1/h1/2/cam4/action4"


def test_six_column_test_segments(tmp_path, dataset):
    root, info = dataset
    assert (root / "label_split/action_test.txt").read_text().split("\n")[0].split() == [
        "id", "path", "start_act", "end_act", "start_frame", "end_frame"]
    src = source(root, segments="test")
    (ref,) = list(src.list_episodes())
    assert ref.key == "subject1/h1/2/cam4/action5"
    ep = src.open_episode(ref)
    assert ep.language is None and ep.extra["action_label"] is None
    assert list(ep.source_indices) == [0, 1, 2] and [read_index(f) for f in ep.iter_frames()] == [0, 1, 2]
    # the split files may sit in action_labels/ as well
    moved = tmp_path / "moved"
    shutil.copytree(root, moved)
    (moved / "label_split").rename(moved / "action_labels")
    assert [r.key for r in source(moved, segments="test").list_episodes()] == [ref.key]


def test_subject_archive_layouts(tmp_path, dataset):
    root, _ = dataset
    want = ["subject1/h1/0/cam4", "subject1/h1/2/cam4"]
    # unpacked without a subject folder above: the root is subject1/
    assert [r.key for r in source(root / "subject1").list_episodes()] == want
    # unpacked into a folder already named subject1: subject1/subject1/h1/...
    nested = tmp_path / "nested"
    shutil.copytree(root / "subject1", nested / "subject1" / "subject1")
    assert [r.key for r in source(nested).list_episodes()] == want
    # scenes straight under an unnamed folder: no subject to name them by
    bare = tmp_path / "bare"
    shutil.copytree(root / "subject1", bare)
    (skipped,) = list(source(bare).list_episodes())
    assert isinstance(skipped, Skipped) and "subject<N>/" in skipped.reason and skipped.path == str(bare)


def test_ego_folder_names_are_read(tmp_path, dataset):
    root, info = dataset
    ego = tmp_path / "ego"
    shutil.copytree(root / "subject1", ego / "subject1_ego")
    assert [r.key for r in source(ego).list_episodes()] == ["subject1/h1/0/cam4", "subject1/h1/2/cam4"]


def test_config_errors_name_the_key(dataset):
    root, _ = dataset
    base = {"kind": "h2o", "path": str(root), "embodiment": "human"}
    for entry, key in (({"cameras": ["cam9"]}, "cameras"), ({"segments": "training"}, "segments"),
                       ({"segment": "train"}, "segment")):
        with pytest.raises(ConfigError, match=key):
            load_pipeline(data={"sources": [{**base, **entry}]})


def test_bad_inputs(tmp_path, dataset):
    root, _ = dataset
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    rgb = bad / "subject1" / "h1" / "0" / "cam4" / "rgb"
    (rgb / "000003.png").unlink()  # a gap
    png = bad / "subject1" / "h1" / "2" / "cam4" / "rgb" / "000004.png"
    png.write_bytes(png.read_bytes()[:40])  # truncated PNG
    jpg_in_disguise = bad / "subject3" / "k2" / "1" / "cam4" / "rgb" / "000001.png"
    jpg_in_disguise.write_bytes(b"GIF89a" + b"\0" * 64)  # an encoding cv2 cannot read
    src = source(bad)
    refs = list(src.list_episodes())
    with pytest.raises(SourceError, match="000003.png") as err:
        src.open_episode(refs[0])
    assert err.value.episode == "subject1/h1/0/cam4"
    for ref, name in ((refs[1], "000004.png"), (refs[2], "000001.png")):
        with pytest.raises(SourceError, match="not a decodable image") as err:
            list(src.open_episode(ref).iter_frames())
        assert err.value.path.endswith(name) and err.value.episode == ref.key

    shutil.rmtree(bad / "subject3" / "k2" / "1" / "cam0")
    skipped = [r for r in source(bad, cameras=["cam0"]).list_episodes() if isinstance(r, Skipped)]
    assert len(skipped) == 1 and skipped[0].episode == "subject3/k2/1/cam0"

    (bad / "label_split" / "action_test.txt").write_text("id path label\n1 subject1/h1/0 3\n")
    (skipped,) = list(source(bad, segments="test").list_episodes())
    assert isinstance(skipped, Skipped) and "header" in skipped.reason and skipped.path.endswith("action_test.txt")
    (bad / "label_split" / "action_val.txt").unlink()
    (skipped,) = list(source(bad, segments="val").list_episodes())
    assert "missing" in skipped.reason
