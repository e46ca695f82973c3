"""The ``rosbag`` source on ROS1 bags, ROS2 bags (sqlite3, mcap) and a bare .mcap written by the
real writers, and on the real Spot bags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import rosbag as fx
from tests.fixtures.frames import marker_corner, read_index
from uniskill_data.errors import SourceError
from uniskill_data.sources import source_class
from uniskill_data.sources.base import Skipped
from uniskill_data.sources.rosbag import RosbagOptions, RosbagSource

REAL = Path(__file__).resolve().parents[1] / "../shared/data/rosbag"
SPOT_4CAMS = REAL / "ros1_spot_4cams_compressedimage.bag"
SPOT_RAW = REAL / "ros1_spot_handcam_raw_image_rgb8.bag"
needs_real = pytest.mark.skipif(not SPOT_4CAMS.is_file() or not SPOT_RAW.is_file(),
                                reason=f"real Spot bags not present in {REAL}")


def _source(path, **kw) -> RosbagSource:
    return RosbagSource(RosbagOptions(path=str(path), embodiment=kw.pop("embodiment", "human"), **kw))


def _split(src):
    items = list(src.list_episodes())
    return [r for r in items if not isinstance(r, Skipped)], [r for r in items if isinstance(r, Skipped)]


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    return fx.write_fixture(root, frames=6)


def test_registered():
    assert source_class("rosbag") is RosbagSource


def test_every_topic_of_every_storage_exact(bags):
    src = _source(bags["options"]["path"])
    refs, skipped = _split(src)
    assert [r.key for r in refs] == sorted(bags["episodes"])  # sorted by bag, then topic; /chatter ignored
    assert not skipped
    for ref in refs:
        ep = src.open_episode(ref)
        want = bags["episodes"][ep.id]
        frames = list(ep.iter_frames())
        assert len(frames) == ep.num_frames == want["num_frames"], ep.id
        assert [read_index(f) for f in frames] == list(range(want["first_index"], want["first_index"] + 6)), ep.id
        assert all(f.shape == (60, 80, 3) and f.dtype == np.uint8 for f in frames)
        if want["marker"]:  # colour stays colour, in the right channel order and orientation
            assert all(marker_corner(f) == "top-left" for f in frames), (ep.id, want["encoding"])
        np.testing.assert_allclose(ep.timestamps, np.arange(6) * 0.1, atol=1e-9)
        assert ep.fps == pytest.approx(10.0)
        assert ep.camera == ep.extra["topic"] and ep.embodiment == "human" and ep.language is None
        assert ep.extra["start_ns"] == fx.STAMP0_NS


def test_raw_images_are_exact(bags):
    """Lossless encodings give back the very pixels written (padding cut, byte order honoured)."""
    from tests.fixtures.frames import index_frame

    src = _source(bags["options"]["path"], topics=["/cam/rgb", "/cam/bgr", "/cam/bgra", "/cam/rgba", "/cam/png"])
    for ref in _split(src)[0]:
        ep = src.open_episode(ref)
        first = next(iter(ep.iter_frames()))
        np.testing.assert_array_equal(first, index_frame(fx.TOPIC_OFFSET[ep.camera], 60, 80), err_msg=ep.id)
    src = _source(Path(bags["options"]["path"]) / "ros1/run.bag", topics=["/cam/mono16"])
    first = next(iter(src.open_episode(_split(src)[0][0]).iter_frames()))
    import cv2

    grey = cv2.cvtColor(index_frame(200, 60, 80), cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(first[:, :, 0], grey)  # (g * 257) >> 8 == g


def test_depth_png_maps_millimetres_to_grey(bags):
    src = _source(Path(bags["options"]["path"]) / "ros2_sqlite", topics=["/cam/depth"])
    frame = next(iter(src.open_episode(_split(src)[0][0]).iter_frames()))
    assert set(np.unique(frame).tolist()) == {0, round(fx.DEPTH_WHITE_MM / 5000 * 255)}
    src = _source(Path(bags["options"]["path"]) / "ros2_sqlite", topics=["/cam/depth"], depth_max_m=8.0)
    frame = next(iter(src.open_episode(_split(src)[0][0]).iter_frames()))
    assert frame.max() == round(4.0 / 8.0 * 255)


def test_single_file_and_bag_directory_paths(bags):
    root = Path(bags["options"]["path"])
    assert [r.key for r in _split(_source(root / "bare.mcap"))[0]] == ["bare.mcap:/cam/image"]
    assert [r.key for r in _split(_source(root / "ros2_mcap"))[0]] == ["ros2_mcap:/cam/jpeg", "ros2_mcap:/cam/mono8"]
    # a ROS2 bag directory is one bag: its .db3 is not listed a second time
    assert all(not r.key.endswith(".db3") for r in _split(_source(root))[0])


def test_topics_select_and_missing_topics_are_reported(bags):
    root = Path(bags["options"]["path"])
    refs, skipped = _split(_source(root / "ros1/run.bag", topics=["/cam/jpeg", "/nope", "/chatter"]))
    assert [r.key for r in refs] == ["run.bag:/cam/jpeg"]
    reasons = {s.episode: s.reason for s in skipped}
    assert "not in this bag" in reasons["run.bag:/nope"] and "/cam/rgb" in reasons["run.bag:/nope"]
    assert "std_msgs/msg/String, not an image type" in reasons["run.bag:/chatter"]
    assert len(_split(_source(root, max_episodes=3))[0]) == 3


def test_log_time(bags):
    src = _source(Path(bags["options"]["path"]) / "ros1/run.bag", topics=["/cam/rgb"], time="log")
    ep = src.open_episode(_split(src)[0][0])
    want = fx.log_ns(fx.stamps_ns(6))
    np.testing.assert_allclose(ep.timestamps, (want - want[0]) / 1e9, atol=1e-12)
    assert ep.timestamps[1] == pytest.approx(0.102)
    assert [read_index(f) for f in ep.iter_frames()] == list(range(6))


def test_split_at_gaps(tmp_path):
    info = fx.write_fixture(tmp_path, frames=7, gap_after=3)
    src = _source(tmp_path / "ros1/run.bag", topics=["/cam/jpeg"], split_gap_s=1.0)
    refs = _split(src)[0]
    assert [r.key for r in refs] == ["run.bag:/cam/jpeg#000", "run.bag:/cam/jpeg#001"]
    a, b = (src.open_episode(r) for r in refs)
    assert [read_index(f) for f in a.iter_frames()] == [300, 301, 302, 303]
    assert [read_index(f) for f in b.iter_frames()] == [304, 305, 306]
    np.testing.assert_allclose(b.timestamps, [0, 0.1, 0.2], atol=1e-9)
    assert b.source_indices.tolist() == [4, 5, 6]
    assert info["episodes"]["ros1/run.bag:/cam/jpeg#001"]["num_frames"] == 3
    # without split_gap_s the gap stays inside one episode, with its real timing
    ep = _source(tmp_path / "ros1/run.bag", topics=["/cam/jpeg"]).open_episode(
        _split(_source(tmp_path / "ros1/run.bag", topics=["/cam/jpeg"]))[0][0])
    assert ep.num_frames == 7 and ep.timestamps[4] == pytest.approx(5.4)


def _bag_with(tmp_path, topics: dict, stamps=None, name="ros1/run.bag") -> Path:
    """A one-topic ROS1 bag with custom messages, through the fixture's real writer."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    T = ts.types
    with Writer(path) as w:
        for topic, (typ, fields_list) in topics.items():
            conn = w.add_connection(topic, typ, typestore=ts)
            for i, fields in enumerate(fields_list):
                s = int(stamps[i] if stamps is not None else fx.STAMP0_NS + i * fx.PERIOD_NS)
                hdr = T["std_msgs/msg/Header"](seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=s // 10**9, nanosec=s % 10**9),
                                               frame_id="cam")
                w.write(conn, fx.STAMP0_NS + i * fx.PERIOD_NS, ts.serialize_ros1(T[typ](header=hdr, **fields), typ))
    return path


def test_out_of_order_header_stamps_are_an_error(tmp_path):
    from tests.fixtures.frames import index_frame

    fields = [fx.image_fields(index_frame(i, 20, 20), "mono8") for i in range(3)]
    stamps = [fx.STAMP0_NS, fx.STAMP0_NS + 2 * fx.PERIOD_NS, fx.STAMP0_NS + fx.PERIOD_NS]
    bag = _bag_with(tmp_path, {"/cam": ("sensor_msgs/msg/Image", fields)}, stamps)
    src = _source(bag)
    with pytest.raises(SourceError, match=r"header stamps do not strictly increase at message 2.*time: log") as err:
        src.open_episode(_split(src)[0][0])
    assert err.value.path == str(bag) and err.value.episode == "run.bag:/cam"
    ep = _source(bag, time="log").open_episode(_split(src)[0][0])
    assert [read_index(f) for f in ep.iter_frames()] == [0, 1, 2]


def test_unknown_encodings_are_errors(tmp_path):
    from tests.fixtures.frames import index_frame

    raw = fx.image_fields(index_frame(0, 20, 20), "mono8")
    bag = _bag_with(tmp_path, {
        "/bayer": ("sensor_msgs/msg/Image", [{**raw, "encoding": "bayer_rggb8"}]),
        "/qoi": ("sensor_msgs/msg/CompressedImage", [{"format": "rgb8; qoi compressed", "data": np.zeros(20, np.uint8)}]),
        "/badjpeg": ("sensor_msgs/msg/CompressedImage", [{"format": "jpeg", "data": np.frombuffer(b"\xff\xd8\xff" + b"\0" * 30, np.uint8)}]),
        "/short": ("sensor_msgs/msg/Image", [{**raw, "data": raw["data"][:50]}]),
    })
    src = _source(bag)
    errors = {}
    for ref in _split(src)[0]:
        with pytest.raises(SourceError) as err:
            list(src.open_episode(ref).iter_frames())
        assert err.value.path == str(bag) and err.value.episode == ref.key
        errors[ref.key.split(":")[1]] = err.value.reason
    assert "/bayer" in errors["/bayer"] and "unsupported Image encoding 'bayer_rggb8'" in errors["/bayer"]
    assert "unsupported CompressedImage format 'rgb8; qoi compressed'" in errors["/qoi"]
    assert "has no readable JPEG or PNG header" in errors["/badjpeg"]  # refused before the decoder
    assert "step=20 and 50 bytes" in errors["/short"]


def test_bag_without_images_and_unreadable_bags(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(tmp_path / "a_strings.bag") as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        w.write(c, 1, ts.serialize_ros1(ts.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    (tmp_path / "b_broken.bag").write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 40)
    refs, skipped = _split(_source(tmp_path))
    assert not refs
    assert skipped[0].path.endswith("a_strings.bag") and "no image topics" in skipped[0].reason
    assert "/chatter (std_msgs/msg/String)" in skipped[0].reason
    assert skipped[1].path.endswith("b_broken.bag") and "not a readable bag" in skipped[1].reason
    (tmp_path / "empty").mkdir()
    assert "no bags here" in _split(_source(tmp_path / "empty"))[1][0].reason


def test_truncated_bag_is_an_error(tmp_path):
    info = fx.write_fixture(tmp_path, frames=6)
    bag = tmp_path / "ros1/run.bag"
    bag.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    refs, skipped = _split(_source(bag))
    assert not refs and "not a readable bag" in skipped[0].reason and info


@needs_real
def test_real_spot_compressed_bag():
    src = _source(SPOT_4CAMS, embodiment="spot")
    refs, skipped = _split(src)
    assert not skipped
    want = {  # topic: (height, width, grey?)
        "/spot/camera/frontleft/image/cv": (480, 640, True),
        "/spot/camera/hand_color/image/cv": (480, 640, False),
        "/spot/camera/hand_mono/image/cv": (171, 224, True),
        "/spot/depth/frontleft/image/cv": (240, 424, True),
    }
    assert [r.key.split(":", 1)[1] for r in refs] == sorted(want)
    for ref in refs:
        ep = src.open_episode(ref)
        frames = list(ep.iter_frames())
        h, w, grey = want[ep.camera]
        assert ep.num_frames == 1 and ep.fps == 1.0 and ep.timestamps.tolist() == [0.0]
        assert frames[0].shape == (h, w, 3)
        assert (np.ptp(frames[0].astype(int), axis=2).max() == 0) == grey
        assert 2022 == 1970 + ep.extra["start_ns"] // (365.2425 * 86400 * 10**9)
    depth = src.open_episode(refs[-1])
    assert depth.extra["encoding"] == "16UC1; png compressed "


@needs_real
def test_real_spot_raw_bag_matches_its_jpeg_twin():
    raw_src = _source(SPOT_RAW, embodiment="spot")
    (ref,) = _split(raw_src)[0]
    raw_ep = raw_src.open_episode(ref)
    assert raw_ep.id == "ros1_spot_handcam_raw_image_rgb8.bag:/spot/camera/hand_color/image"
    assert raw_ep.extra["encoding"] == "rgb8" and raw_ep.num_frames == 1
    raw = next(iter(raw_ep.iter_frames()))
    assert raw.shape == (480, 640, 3)
    # The compressed bag holds the same hand-camera image (same stamp) as 'rgb8; jpeg compressed bgr8':
    # decoded, it must match the raw pixels channel for channel, which pins the BGR/RGB handling.
    jpg_src = _source(SPOT_4CAMS, topics=["/spot/camera/hand_color/image/cv"])
    jpg_ep = jpg_src.open_episode(_split(jpg_src)[0][0])
    assert jpg_ep.extra["start_ns"] == raw_ep.extra["start_ns"]
    jpg = next(iter(jpg_ep.iter_frames())).astype(int)
    assert np.abs(jpg - raw).mean() < 6  # JPEG loss only
    assert np.abs(jpg[:, :, ::-1] - raw).mean() > np.abs(jpg - raw).mean() + 2  # swapped channels: clearly worse
    np.testing.assert_allclose(jpg.mean(axis=(0, 1)), raw.mean(axis=(0, 1)), atol=1.0)
