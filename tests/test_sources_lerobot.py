"""The ``lerobot`` source on LeRobotDataset v3.0 and v2.1 datasets in their exact layouts, and on
the real (partial) v2.1 Unitree G1 sample."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import lerobot as fx
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.errors import SourceError
from uniskill_data.sources import source_class
from uniskill_data.sources.base import Skipped
from uniskill_data.sources.lerobot import LeRobotOptions, LeRobotSource

REAL_V21 = Path(__file__).resolve().parents[1] / "../shared/data/lerobot/lerobot_v21_unitree_g1_ep29"


def _source(info: dict, **kw) -> LeRobotSource:
    return LeRobotSource(LeRobotOptions(**{**info["options"], **kw}))


def _split(src):
    items = list(src.list_episodes())
    return [r for r in items if not isinstance(r, Skipped)], [r for r in items if isinstance(r, Skipped)]


@pytest.fixture(scope="module")
def v30(tmp_path_factory):
    return fx.write_fixture(tmp_path_factory.mktemp("v30") / "ds", frames=6, episodes=3)


@pytest.fixture(scope="module")
def v21(tmp_path_factory):
    return fx.write_fixture(tmp_path_factory.mktemp("v21") / "ds", frames=5, episodes=3, version="v2.1", listed_only=(1,))


def test_registered():
    assert source_class("lerobot") is LeRobotSource


@pytest.mark.parametrize("which", ["v30", "v21"])
def test_every_episode_exact(which, request):
    info = request.getfixturevalue(which)
    src = _source(info)
    refs, _ = _split(src)
    episodes = [src.open_episode(r) for r in refs]
    assert [e.id for e in episodes] == sorted(info["episodes"])
    for ep in episodes:
        want = info["episodes"][ep.id]
        frames = list(ep.iter_frames())
        assert len(frames) == ep.num_frames == want["num_frames"]
        # each frame is the right one: seek-once + forward decode lands on the episode's own frames
        assert [read_index(f) for f in frames] == list(range(want["first_index"], want["first_index"] + len(frames)))
        assert all(marker_corner(f) == "top-left" for f in frames)
        assert frames[0].shape == (want["height"], want["width"], 3) and frames[0].dtype == np.uint8
        np.testing.assert_array_equal(ep.timestamps, want["timestamps"] - want["timestamps"][0])
        assert ep.fps == want["fps"] == 10.0
        assert ep.language == want["language"]
        assert ep.embodiment == "so100" and ep.camera in fx.CAMERAS
        np.testing.assert_array_equal(ep.state, want["state"])
        np.testing.assert_array_equal(ep.actions, want["actions"])
        assert ep.extra["robot_type"] == fx.ROBOT_TYPE


def test_v30_episodes_share_one_video_file(v30):
    src = _source(v30, cameras=["top"])
    eps = [src.open_episode(r) for r in _split(src)[0]]
    assert len({e.path for e in eps}) == 1 and len(eps) == 3
    assert [e.extra["from_timestamp"] for e in eps] == [0.0, 0.6, 1.3]


def test_cameras_and_episodes_select(v30):
    refs, _ = _split(_source(v30, cameras=["observation.images.wrist"], episodes=[2, 0]))
    assert [r.key for r in refs] == ["0:observation.images.wrist", "2:observation.images.wrist"]
    refs, _ = _split(_source(v30, cameras=["top"], max_episodes=2))
    assert len(refs) == 2


def test_unknown_camera_is_reported(v30):
    refs, skipped = _split(_source(v30, cameras=["side"]))
    assert not refs and len(skipped) == 1
    assert "side" in skipped[0].reason and "observation.images.top" in skipped[0].reason


def test_v21_missing_files_are_skipped(v21):
    refs, skipped = _split(_source(v21))
    assert {r.key.split(":")[0] for r in refs} == {"0", "2"}
    assert [s.episode for s in skipped] == v21["listed_only"] == ["episode_000001"]
    assert "missing" in skipped[0].reason and "episode_000001.parquet" in skipped[0].path


def test_v30_video_shorter_than_parquet_is_an_error(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=2)
    path = tmp_path / "ds/meta/episodes/chunk-000/file-000.parquet"
    import pyarrow as pa
    import pyarrow.parquet as pq

    # Claim episode 1 is one frame longer than its video span holds (rows and length agree).
    table = pq.read_table(path).to_pylist()
    data_path = tmp_path / "ds/data/chunk-000/file-000.parquet"
    data = pq.read_table(data_path)
    extra = data.slice(data.num_rows - 1, 1).to_pylist()[0]
    extra.update(frame_index=5, timestamp=np.float32(0.5), index=extra["index"] + 1)
    pq.write_table(pa.concat_tables([data, pa.Table.from_pylist([extra], schema=data.schema)]), data_path)
    table[1]["length"] = 6
    for cam in fx.CAMERAS:
        table[1][f"videos/{cam}/to_timestamp"] += 0.1
    pq.write_table(pa.Table.from_pylist(table), path)
    src = _source(info, cameras=["top"])
    ep = src.open_episode(_split(src)[0][1])
    with pytest.raises(SourceError, match=r"ends after 5 of the episode's 6 frames") as err:
        list(ep.iter_frames())
    assert err.value.episode == "episode_000001/observation.images.top"


def test_timestamps_disagreeing_with_video_are_an_error(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=1, version="v2.1")
    import pyarrow.parquet as pq

    path = tmp_path / "ds/data/chunk-000/episode_000000.parquet"
    table = pq.read_table(path)
    ts = table.column("timestamp").to_numpy().copy()
    ts[2:] += 0.05  # half a frame late from frame 2 on
    import pyarrow as pa

    table = table.set_column(table.schema.get_field_index("timestamp"), "timestamp", pa.array(ts, pa.float32()))
    pq.write_table(table, path)
    src = _source(info, cameras=["top"])
    ep = src.open_episode(_split(src)[0][0])
    with pytest.raises(SourceError, match=r"frame 2: the video frame is at 0.200000 s") as err:
        list(ep.iter_frames())
    assert err.value.episode == "episode_000000/observation.images.top" and err.value.path.endswith(".mp4")


def test_row_count_disagreeing_with_metadata_is_an_error(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=1, version="v2.1")
    meta = tmp_path / "ds/meta/episodes.jsonl"
    row = json.loads(meta.read_text())
    meta.write_text(json.dumps({**row, "length": 9}) + "\n")
    src = _source(info)
    with pytest.raises(SourceError, match="says 9 frames but the data parquet has 4 rows"):
        src.open_episode(_split(src)[0][0])


def test_truncated_parquet_and_missing_info(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=1, version="v2.1")
    path = tmp_path / "ds/data/chunk-000/episode_000000.parquet"
    path.write_bytes(path.read_bytes()[:100])
    src = _source(info)
    with pytest.raises(SourceError, match="unreadable parquet") as err:
        src.open_episode(_split(src)[0][0])
    assert err.value.path == str(path)
    (tmp_path / "ds/meta/info.json").unlink()
    refs, skipped = _split(_source(info))
    assert not refs and "info.json" in skipped[0].path and "not found" in skipped[0].reason


def test_unsupported_version(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=1)
    p = tmp_path / "ds/meta/info.json"
    p.write_text(json.dumps({**json.loads(p.read_text()), "codebase_version": "v1.6"}))
    _, skipped = _split(_source(info))
    assert "unsupported codebase_version 'v1.6'" in skipped[0].reason


def test_reads_what_lerobot_itself_writes(tmp_path):
    """Cross-check against lerobot's own writer with its default encoder (libsvtav1: AV1)."""
    import av
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tests.fixtures.frames import index_frame

    feats = {"observation.images.top": {"dtype": "video", "shape": (96, 128, 3), "names": ["height", "width", "channel"]},
             "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
             "action": {"dtype": "float32", "shape": (2,), "names": None}}
    ds = LeRobotDataset.create(repo_id="test/tiny", root=tmp_path / "ds", fps=10, features=feats, use_videos=True)
    k = 0
    for ep in range(2):
        for i in range(4 + ep):
            ds.add_frame({"observation.images.top": index_frame(k, 96, 128), "task": f"task {ep}",
                          "observation.state": np.array([ep, i], np.float32), "action": np.array([i, ep], np.float32)})
            k += 1
        ds.save_episode()
    ds.finalize()
    info = json.loads((tmp_path / "ds/meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["features"]["observation.images.top"]["info"]["video.codec"] == "av1"
    video = tmp_path / "ds/videos/observation.images.top/chunk-000/file-000.mp4"
    with av.open(str(video)) as container:  # both episodes back to back in one AV1 file
        assert container.streams.video[0].codec_context.name in ("libdav1d", "libaom-av1", "av1")

    from uniskill_data.sources.lerobot import _load_v3_lerobot, _load_v3_parquet

    assert _load_v3_parquet(tmp_path / "ds", info) == _load_v3_lerobot(tmp_path / "ds", info)
    src = LeRobotSource(LeRobotOptions(path=str(tmp_path / "ds"), embodiment="so100"))
    eps = [src.open_episode(r) for r in _split(src)[0]]
    assert [e.id for e in eps] == ["episode_000000/observation.images.top", "episode_000001/observation.images.top"]
    assert [read_index(f) for e in eps for f in e.iter_frames()] == list(range(9))
    assert [e.language for e in eps] == ["task 0", "task 1"]
    assert [e.extra["from_timestamp"] for e in eps] == [0.0, 0.4]
    assert all(e.fps == 10.0 and e.extra["codebase_version"] == "v3.0" for e in eps)
    np.testing.assert_allclose(eps[1].timestamps, np.arange(5) / 10, atol=1e-6)
    np.testing.assert_array_equal(eps[1].state, [[1, i] for i in range(5)])
    np.testing.assert_array_equal(eps[1].actions, [[i, 1] for i in range(5)])


def test_v30_metadata_is_loaded_by_lerobot_on_request(v30, monkeypatch):
    from collections import OrderedDict

    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    import uniskill_data.sources.lerobot as lerobot_source

    monkeypatch.setattr(lerobot_source, "_LOADED", OrderedDict())  # earlier tests loaded this dataset
    loaded = []
    real_init = LeRobotDatasetMetadata.__init__

    def spy(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        loaded.append(self)

    monkeypatch.setattr(LeRobotDatasetMetadata, "__init__", spy)
    assert len(_split(_source(v30))[0]) == 6 and not loaded  # the default reads the parquet itself
    refs, _ = _split(_source(v30, metadata="lerobot"))
    assert len(refs) == 6 and len(loaded) == 1 and isinstance(loaded[0], LeRobotDatasetMetadata)
    assert loaded[0].root == Path(v30["options"]["path"]) and loaded[0].total_episodes == 3
    _split(_source(v30, metadata="lerobot"))  # a second source on the same, unchanged dataset reuses it
    assert len(loaded) == 1
    meta = Path(v30["options"]["path"]) / "meta/info.json"
    os.utime(meta, ns=(meta.stat().st_atime_ns, meta.stat().st_mtime_ns + 1))  # touched: loaded again
    _split(_source(v30, metadata="lerobot"))
    assert len(loaded) == 2


def test_v30_missing_metadata_is_reported_never_downloaded(tmp_path, monkeypatch):
    import lerobot.datasets.dataset_metadata as lerobot_meta

    from uniskill_data.sources.lerobot import LOCAL_REVISION, _metadata_class, _NotOnDisk

    def no_network(*args, **kwargs):
        raise AssertionError("lerobot tried to reach the hub")

    monkeypatch.setattr(lerobot_meta, "get_safe_version", no_network)
    monkeypatch.setattr(lerobot_meta, "snapshot_download", no_network)
    info = fx.write_fixture(tmp_path / "ds", frames=4, episodes=1)
    (tmp_path / "ds/meta/tasks.parquet").unlink()
    refs, skipped = _split(_source(info, metadata="lerobot"))
    assert not refs and skipped[0].path.endswith("meta/tasks.parquet") and "not found" in skipped[0].reason
    for f in (tmp_path / "ds/meta/episodes").rglob("*.parquet"):
        f.unlink()
    refs, skipped = _split(_source(info, metadata="lerobot"))
    assert not refs and "no episode metadata" in skipped[0].reason
    refs, skipped = _split(_source(info))  # the parquet reader says the same
    assert not refs and "no episode metadata" in skipped[0].reason
    # lerobot's own fallback for a file it finds missing is disabled, whatever HF_HUB_OFFLINE says
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    with pytest.raises(_NotOnDisk):
        _metadata_class()(repo_id="local/empty", root=tmp_path / "empty", revision=LOCAL_REVISION)


@pytest.mark.skipif(not REAL_V21.is_dir(), reason=f"real sample not present at {REAL_V21}")
def test_real_v21_unitree_g1_sample():
    src = LeRobotSource(LeRobotOptions(path=str(REAL_V21), embodiment="unitree_g1"))
    refs, skipped = _split(src)
    assert [r.key for r in refs] == ["29:observation.images.cam_high"]
    assert len(skipped) == 99 and all("missing" in s.reason for s in skipped)
    ep = src.open_episode(refs[0])
    assert ep.id == "episode_000029/observation.images.cam_high"
    assert ep.num_frames == 221 and ep.fps == 30.0
    assert ep.language == "Pick up the yellow bottle on the table."
    assert ep.state.shape == (221, 26) and ep.actions.shape == (221, 26)
    assert ep.extra["robot_type"] == "Unitree_G1_Inspire" and ep.extra["codebase_version"] == "v2.1"
    np.testing.assert_allclose(ep.timestamps, np.arange(221) / 30, atol=1e-5)
    n = 0
    for frame in ep.iter_frames():  # AV1, decoded by PyAV's bundled libdav1d
        assert frame.shape == (480, 640, 3)
        n += 1
    assert n == 221


def test_v30_late_start_matches_lerobots_own_decode(tmp_path, monkeypatch):
    """A v3.0 file whose stream starts one frame late (start_time != 0), episode by episode and
    frame by frame against LeRobotDataset's own decode (absolute pts, as lerobot's video_utils)."""
    import av

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = fx.write_fixture(tmp_path / "ds", frames=5, episodes=2, start_frames=1)
    video = tmp_path / "ds/videos/observation.images.top/chunk-000/file-000.mp4"
    with av.open(str(video)) as c:
        assert c.streams.video[0].start_time > 0  # the variant under test
    ref = LeRobotDataset(repo_id="local/ds", root=tmp_path / "ds", video_backend="pyav")
    src = _source(info, cameras=["top"])
    eps = [src.open_episode(r) for r in _split(src)[0]]
    assert [e.extra["from_timestamp"] for e in eps] == [0.1, 0.6]
    k = 0
    for ep in eps:
        ours = list(ep.iter_frames())
        assert len(ours) == ep.num_frames
        for i, frame in enumerate(ours):
            item = ref[k]
            assert int(item["episode_index"]) == ep.extra["episode_index"] and int(item["frame_index"]) == i
            theirs = (item["observation.images.top"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            assert read_index(frame) == read_index(theirs) == k, f"{ep.id} frame {i}"
            np.testing.assert_array_equal(frame, theirs)
            k += 1


def test_v30_parquet_metadata_agrees_with_lerobots_loader(tmp_path, v30):
    """The direct read (info.json + meta/episodes parquet) against LeRobotDatasetMetadata, on our
    fixture and on a late-start file (test_reads_what_lerobot_itself_writes checks lerobot's own)."""
    from uniskill_data.sources.lerobot import _load_v3_lerobot, _load_v3_parquet, _read_json

    late = fx.write_fixture(tmp_path / "late", frames=3, episodes=4, start_frames=2)
    for info in (v30, late):
        root = Path(info["options"]["path"])
        meta = _read_json(root / "meta/info.json")
        direct, api = _load_v3_parquet(root, meta), _load_v3_lerobot(root, meta)
        assert direct == api and len(direct.episodes) == int(meta["total_episodes"])


@pytest.mark.timeout(120)
def test_listing_never_imports_lerobot(v30):
    """Listing (what a no-op rebuild does) in a fresh process: lerobot, torch and pandas stay out."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from uniskill_data.sources.lerobot import LeRobotSource, LeRobotOptions\n"
        f"src = LeRobotSource(LeRobotOptions(path={v30['options']['path']!r}, embodiment='so100'))\n"
        "refs = list(src.list_episodes())\n"
        "assert len(refs) == 6, refs\n"
        "heavy = [m for m in ('lerobot', 'torch', 'pandas', 'datasets') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root, timeout=100)


def test_video_path_template_mismatch_is_reported_with_the_sibling(tmp_path):
    info = fx.write_fixture(tmp_path / "ds", frames=3, episodes=2)
    (tmp_path / "ds/videos").rename(tmp_path / "ds/video")  # files under video/, info.json says videos/
    refs, skipped = _split(_source(info))
    assert not refs and len(skipped) == 4 and all("video file missing" in s.reason for s in skipped)
    reason = skipped[0].reason
    assert "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4" in reason
    assert "sibling folder video/ has video/observation.images.top/chunk-000/file-000.mp4" in reason
    (tmp_path / "ds/video").rename(tmp_path / "ds/elsewhere_not_matching")
    (tmp_path / "ds/elsewhere_not_matching/observation.images.top").rename(tmp_path / "ds/elsewhere_not_matching/x")
    _, skipped = _split(_source(info, cameras=["top"]))
    assert "sibling" not in skipped[0].reason and "info.json video_path is" in skipped[0].reason
