"""ssv2: Something-Something V2 read as released (webm + label JSONs)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import ssv2 as fixture
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.sources import Skipped
from uniskill_data.sources.ssv2 import SSv2Source

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "ssv2" / "ssv2_121896_with_sam_masks_vp8.webm"


@pytest.fixture(scope="module", params=["qualcomm", "20bn"])
def dataset(request, tmp_path_factory):
    """Both released namings of the label files: today's download and the original package."""
    root = tmp_path_factory.mktemp(f"ssv2_{request.param}")
    return root, fixture.write_fixture(root, naming=request.param)


def source(root: Path, **options) -> SSv2Source:
    return SSv2Source(SSv2Source.Options(path=str(root), embodiment="human", **options))


def episodes(src: SSv2Source):
    return [src.open_episode(r) for r in src.list_episodes()]


def test_train_split_frames_timestamps_language(dataset):
    root, info = dataset
    eps = episodes(source(root))
    assert [e.id for e in eps] == ["2", "7", "10"]  # numeric id order
    for ep in eps:
        want = info["episodes"][ep.id]
        assert ep.embodiment == "human" and ep.camera == "default"
        assert ep.fps == 12.0
        assert ep.num_frames == want["num_frames"]
        np.testing.assert_allclose(ep.timestamps, want["timestamps"], atol=1e-9)
        assert ep.language == want["language"]
        assert ep.extra["template"] == want["template"]
        assert ep.extra["label_index"] == want["label_index"]
        assert ep.extra["codec"] == info["codec"] == "vp9"
        frames = list(ep.iter_frames())
        assert [read_index(f) for f in frames] == list(range(want["num_frames"]))
        assert {marker_corner(f) for f in frames} == {"top-left"}
        assert frames[0].shape == (want["height"], want["width"], 3)
    assert eps[0].language == "Pushing a pen from left to right"
    assert eps[0].extra["placeholders"] == ["a pen"]
    assert eps[0].extra["width"] == 85  # odd widths survive


def test_validation_and_test_splits(dataset):
    root, info = dataset
    (val,) = episodes(source(root, split="validation"))
    assert val.id == "31" and val.language == "Putting a box on a surface"
    (test,) = episodes(source(root, split="test"))
    assert test.id == "55"
    if info["naming"] == "qualcomm":  # test-answers.csv labels the test split
        assert test.language == test.extra["template"] == "Tearing something into two pieces"
        assert test.extra["label_index"] == 159 and test.extra["label_source"] == "test-answers.csv"
        assert [r.key for r in source(root, split="test", templates=["Tearing [something] into two pieces"])
                .list_episodes()] == ["55"]
    else:
        assert test.language is None and test.extra["template"] is None
        with pytest.raises(ConfigError, match="test-answers.csv"):
            list(source(root, split="test", templates=["Tearing [something] into two pieces"]).list_episodes())


def test_bad_test_answers(tmp_path):
    fixture.write_fixture(tmp_path, frames=4)
    answers = tmp_path / "labels" / "test-answers.csv"
    answers.write_text("55;Juggling something\n")
    (skipped,) = list(source(tmp_path, split="test").list_episodes())
    assert skipped.path == str(answers) and "Juggling something" in skipped.reason
    answers.write_text("55 Tearing something into two pieces\n")
    (skipped,) = list(source(tmp_path, split="test").list_episodes())
    assert "line 1 is not `<id>;<template>`" in skipped.reason


def test_template_allow_list(dataset):
    root, _ = dataset
    keep = ["Pushing [something] from left to right", "Tearing something into two pieces"]  # brackets optional
    assert [r.key for r in source(root, templates=keep).list_episodes()] == ["2", "7"]
    with pytest.raises(ConfigError, match=r"templates.*Pushing something upside down"):
        list(source(root, templates=["Pushing something upside down"]).list_episodes())


def test_skip_front_reaches_the_pair_settings(dataset):
    root, _ = dataset

    def pairs(**entry):
        cfg = load_pipeline(data={"sources": [{"kind": "ssv2", "path": str(root), "embodiment": "human", **entry}]})
        return cfg.pairs_for(cfg.sources[0])

    assert pairs().skip_front == 0.4  # the official code's default
    assert pairs(skip_front=0.0).skip_front == 0.0
    merged = pairs(pairs={"k_seconds": 1.0})
    assert merged.skip_front == 0.4 and merged.k_range == (1.0, 1.0)
    assert pairs(pairs={"skip_front": 0.2}).skip_front == 0.2
    with pytest.raises(ConfigError, match="skip_front"):
        pairs(skip_front=0.3, pairs={"skip_front": 0.2})


def test_videos_directly_in_root(tmp_path, dataset):
    root, info = dataset
    flat = tmp_path / "flat"
    shutil.copytree(root / "labels", flat / "labels")
    for f in (root / fixture.VIDEOS_DIR).glob("*.webm"):
        shutil.copy(f, flat / f.name)
    eps = episodes(source(flat))
    assert [e.num_frames for e in eps] == [info["episodes"][e.id]["num_frames"] for e in eps]


def test_config_errors_name_the_key(dataset):
    root, _ = dataset
    base = {"kind": "ssv2", "path": str(root), "embodiment": "human"}
    for entry, key in (({"split": "trian"}, "split"), ({"templtes": []}, "templtes"), ({"cameras": ["cam1"]}, "cameras"),
                       ({"skip_front": 1.5}, "skip_front")):
        with pytest.raises(ConfigError, match=key):
            load_pipeline(data={"sources": [{**base, **entry}]})


def test_bad_inputs(tmp_path, dataset):
    root, info = dataset
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    videos = bad / fixture.VIDEOS_DIR
    (videos / "2.webm").unlink()  # missing
    full = (videos / "7.webm").read_bytes()
    (videos / "7.webm").write_bytes(full[: len(full) // 2])  # truncated
    (videos / "10.webm").write_bytes(b"not a webm" * 100)  # not a video
    src = source(bad)
    for ref, problem in zip(src.list_episodes(), ("file not found", "truncated", "not a readable video")):
        with pytest.raises(SourceError, match=problem) as err:
            ep = src.open_episode(ref)
            list(ep.iter_frames())
        assert err.value.path == ref.path and err.value.episode == ref.key

    train = bad / "labels" / fixture.label_file("train", info["naming"])
    train.write_text("[{]")
    (skipped,) = list(source(bad).list_episodes())
    assert isinstance(skipped, Skipped) and skipped.path == str(train)
    train.unlink()
    (skipped,) = list(source(bad).list_episodes())
    assert isinstance(skipped, Skipped) and "missing" in skipped.reason
    assert "train.json or something-something-v2-train.json" in skipped.reason


def test_real_vp8_sample_odd_width(tmp_path):
    if not REAL.exists():
        pytest.skip(f"real SSv2 sample {REAL} is not on this machine (see ../shared/data/README.md)")
    root = tmp_path / "ssv2"
    (root / fixture.VIDEOS_DIR).mkdir(parents=True)
    (root / fixture.VIDEOS_DIR / "121896.webm").symlink_to(REAL)
    (root / "labels").mkdir()
    template = "Putting [something] on a surface"
    (root / "labels" / "something-something-v2-labels.json").write_text(json.dumps({"Putting something on a surface": "140"}))
    (root / "labels" / "something-something-v2-train.json").write_text(
        json.dumps([{"id": "121896", "label": "Putting a cup on a surface", "template": template, "placeholders": ["a cup"]}])
    )
    (ep,) = episodes(source(root))
    assert (ep.num_frames, ep.fps, ep.extra["codec"], ep.extra["width"], ep.extra["height"]) == (132, 12.0, "vp8", 427, 240)
    assert ep.duration == pytest.approx(131 / 12, abs=1e-3)
    frames = list(ep.iter_frames())
    assert len(frames) == 132 and frames[0].shape == (240, 427, 3) and frames[0].dtype == np.uint8
