"""Generated edge inputs, per format: NaN, inf, repeated and decreasing timestamps, 1x1 and
10000x10 frames, zero-frame episodes. The byte mutations of test_fuzz_sources.py reach these only
by chance; here each is written on purpose, with the format's own library (PyAV for MP4/WebM,
pyarrow for parquet, h5py for HDF5, pickle for Bridge, rosbags/mcap for bags), into a copy of the
format's real fixture. Hypothesis picks where in the episode the bad value goes.

Each input goes through what a build does with an episode (list, open, limits, pairs, decode,
resize, encode: ``fuzz_harness.encode_source``) in a child process, and the edited episode must
come out as stated: a skip whose reason says what is wrong, or, for frames that are merely odd
(1x1, 10000x10) and for documented fallbacks, a clean sample. Never a traceback, a hang or a
dead process; every other episode still reads.

Where a format carries no per-frame time (LIBERO: step / 20; H2O: index / 30) only sizes and
zero frames apply; container pts and bag stamps are integers, so NaN applies to parquet, HDF5
and pickles only.
"""

from __future__ import annotations

import os
import pickle
import re
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from tests.fixtures.formats import fixture_module
from tests.fixtures.frames import index_frame
from tests.fuzz_harness import Child

pytest.importorskip("hypothesis", reason="hypothesis is not installed (dev extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

# Positions per case: 2 in CI; the longer run (UNISKILL_FUZZ_EXAMPLES=500) tries more.
EXAMPLES = max(2, int(os.environ.get("UNISKILL_FUZZ_EXAMPLES", "6")) // 3)
N = 3  # frames of every episode written here
PIPELINE = {"pairs": {"k_frames": 1, "per_episode": 1}, "frames": {"size": 16}}

OK = ("ok", None)
NOT_FINITE = ("skipped", r"timestamp of frame \d is (nan|inf) \(not finite\)")
NOT_INCREASING = ("skipped", r"timestamps are not strictly increasing: frame \d (goes back|repeats)")
NO_FRAMES = ("skipped", r"no frames|no messages|no im_<t>.jpg frames|\(0, 128, 128, 3\)")


# ---- writers, with each format's own library ------------------------------------------------

def write_video(path: Path, n: int = N, size: tuple[int, int] = (32, 24), pts: list[int] | None = None,
                bframes: int = 0) -> Path:
    """MP4 (libx264, yuv444p so 1x1 works) or WebM (VP9); frame i is grey 30*i. ``pts`` sets each
    packet's pts in decode order (dts = index - 1 keeps dts <= pts for one swap or repeat)."""
    import av

    w, h = size
    path.parent.mkdir(parents=True, exist_ok=True)
    webm = path.suffix == ".webm"
    with av.open(str(path), "w") as out:
        opts = {} if webm else {"bframes": str(bframes), "g": "12", "preset": "ultrafast" if not bframes else "fast"}
        s = out.add_stream("libvpx-vp9" if webm else "libx264", rate=10, options=opts)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p" if webm else "yuv444p"
        s.codec_context.time_base = Fraction(1, 10)
        out.start_encoding()  # header and stream written even when no frame follows
        packets = []
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(np.full((h, w, 3), 30 * i, np.uint8), format="rgb24")
            frame.pts = i
            packets += s.encode(frame)
        packets += s.encode()
        for k, p in enumerate(packets):
            if pts is not None:
                p.pts, p.dts = pts[k], k - 1
            out.mux(p)
    return path


def _swap(values: list, i: int) -> list:
    values = list(values)
    values[i], values[i + 1] = values[i + 1], values[i]
    return values


def _bad_times(times: np.ndarray, edit: str, i: int) -> np.ndarray:
    t = np.array(times, dtype=np.float64)
    if edit == "ts_nan":
        t[i] = np.nan
    elif edit == "ts_inf":
        t[i + 1] = np.inf
    elif edit == "ts_back":
        t[i], t[i + 1] = t[i + 1], t[i]
    elif edit == "ts_repeat":
        t[i + 1] = t[i]
    return t


# ---- one edit per (format, case): (writes the input, expected outcome of the edited episode) --

def video_folder_case(root: Path, case: str, i: int, ext: str):
    path = root / f"clip.{ext}"
    (root / "other.mp4").parent.mkdir(parents=True, exist_ok=True)
    write_video(root / "other.mp4")  # an untouched neighbour
    if case == "ts_back":
        # The first pts stays the first: an MP4 edit list starts at it, and a player drops
        # anything earlier, so a swap at 0 would just drop a frame.
        write_video(path, n=N + 1, pts=_swap(list(range(N + 1)), i + 1))
        return path.name, ("skipped", r"decoded frame \d has pts \d+ where presentation order puts pts \d+")
    if case == "ts_repeat":
        pts = list(range(N))
        pts[i + 1] = pts[i]
        write_video(path, pts=pts)
        return path.name, ("skipped", "duplicate presentation timestamps")
    if case == "bframes":  # decode-order pts go down with B-frames: fine
        if ext == "webm":
            return None
        write_video(path, n=8, bframes=2)
        return path.name, OK
    if case == "zero":
        write_video(path, n=0)
        return path.name, ("skipped", "no frames|not a readable video|no video stream")
    write_video(path, size={"1x1": (1, 1), "10000x10": (10000, 10)}[case])
    return path.name, OK


def lerobot_case(root: Path, case: str, i: int):
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = root / "data/chunk-000/episode_000000.parquet"
    table = pq.read_table(data)
    if case.startswith("ts_"):
        ts = _bad_times(table["timestamp"].to_numpy(), case, i).astype(np.float32)
        pq.write_table(table.set_column(table.column_names.index("timestamp"), "timestamp", pa.array(ts)), data)
        return "episode_000000", NOT_FINITE if case in ("ts_nan", "ts_inf") else NOT_INCREASING
    if case == "zero":
        pq.write_table(table.slice(0, 0), data)
        lines = (root / "meta/episodes.jsonl").read_text().splitlines()
        lines[0] = lines[0].replace(f'"length": {table.num_rows}', '"length": 0')
        (root / "meta/episodes.jsonl").write_text("\n".join(lines) + "\n")
        return "episode_000000", NO_FRAMES
    for video in sorted(root.glob("videos/chunk-000/*/episode_000000.mp4")):
        write_video(video, n=table.num_rows, size={"1x1": (1, 1), "10000x10": (10000, 10)}[case])
    return "episode_000000", OK


def droid_case(root: Path, case: str, i: int, info: dict):
    import h5py

    eid = next(iter(info["episodes"]))  # <lab>/success/<date>/<time>/ext1
    time_dir = eid.rsplit("/", 2)[1]
    traj = next(h.parent for h in root.rglob("trajectory.h5") if h.parent.name == time_dir and "success" in h.parts)
    steps = info["episodes"][eid]["num_frames"]
    serial = info["serials"]["ext1"]
    if case.startswith("ts_"):
        # Documented fallback: camera capture times that are not finite and increasing give way
        # to the control loop's step_start (extra.timestamp_source says which).
        with h5py.File(traj / "trajectory.h5", "r+") as f:
            key = f"observation/timestamp/cameras/{serial}_estimated_capture"
            bad = _bad_times(f[key][()], case, i)
            del f[key]
            f[key] = bad
        return eid, ("ok", "control_step_start")
    mp4 = traj / "recordings/MP4" / f"{serial}.mp4"
    if case == "zero":
        write_video(mp4, n=0)
        return eid, ("skipped", "no frames|not a readable video|no video stream")
    write_video(mp4, n=steps, size={"1x1": (1, 1), "10000x10": (10000, 10)}[case])
    return eid, OK


def bridge_case(root: Path, case: str, i: int, info: dict):
    import cv2

    from tests.fixtures.formats.bridge import numpy1_pickle

    traj = Path(info["traj_dirs"][0].replace(str(info["root"]), str(root)))
    eid = next(iter(info["episodes"]))
    if case.startswith("ts_"):
        obs = pickle.loads((traj / "obs_dict.pkl").read_bytes())
        obs["time_stamp"] = _bad_times(obs["time_stamp"], case, i).tolist()
        (traj / "obs_dict.pkl").write_bytes(numpy1_pickle(obs))
        return eid, ("ok", "nominal")  # documented: time_stamp not finite and increasing -> step / 5
    images = sorted((traj / "images0").glob("im_*.jpg"))
    if case == "zero":
        for p in images:
            p.unlink()
        return eid, NO_FRAMES
    w, h = {"1x1": (1, 1), "10000x10": (10000, 10)}[case]
    for t, p in enumerate(images):
        cv2.imwrite(str(p), index_frame(t, h, w))
    return eid, OK


def libero_case(root: Path, case: str, i: int, info: dict):
    import h5py

    eid = next(iter(info["episodes"]))
    rel, name, demo = eid.split("/")[:3]
    with h5py.File(root / rel / name, "r+") as f:
        g = f[f"data/{demo}"]
        steps = g["obs/agentview_rgb"].shape[0]
        if case == "zero":
            for key in list(g.keys()) + [f"obs/{k}" for k in g["obs"].keys()]:
                if isinstance(g[key], h5py.Dataset):
                    shape = g[key].shape
                    dtype = g[key].dtype
                    del g[key]
                    g.create_dataset(key, shape=(0, *shape[1:]), dtype=dtype)
            return eid, ("skipped", r"no frames")
        w, h = {"1x1": (1, 1), "10000x10": (10000, 10)}[case]
        del g["obs/agentview_rgb"]
        g["obs/agentview_rgb"] = np.stack([index_frame(t, h, w) for t in range(steps)])
    return eid, OK


def rosbag_case(root: Path, case: str, i: int, storage: str):
    from tests.fixtures.formats import rosbag as fx

    topics = {"/cam/jpeg": "rgb8; jpeg compressed bgr8", "/cam/rgb": "rgb8"}
    stamps = fx.stamps_ns(N)
    if case == "ts_back":
        stamps = np.array(_swap(stamps.tolist(), i), dtype=np.int64)
    elif case == "ts_repeat":
        stamps[i + 1] = stamps[i]
    w, h = {"1x1": (1, 1), "10000x10": (10000, 10)}.get(case, (20, 10))
    n = 0 if case == "zero" else N
    path = root / ("run.bag" if storage == "ros1" else "bare.mcap")
    root.mkdir(parents=True, exist_ok=True)
    write_bag(path, topics, n, h, w, stamps, logs=fx.log_ns(fx.stamps_ns(N)))  # log times keep increasing
    expect = {"ts_back": ("skipped", "header stamps do not strictly increase"),
              "ts_repeat": ("skipped", "header stamps do not strictly increase"),
              "zero": ("skipped", "has no messages")}.get(case, OK)
    return f"{path.name}:/cam/jpeg", expect


def write_bag(path: Path, topics: dict, n: int, h: int, w: int, stamps: np.ndarray, logs: np.ndarray) -> None:
    """A ROS1 bag (rosbags) or a bare MCAP (mcap) with the fixture's messages, but header stamps
    and log times given separately: a recorder logs in arrival order, whatever the stamps say."""
    from rosbags.typesys import Stores, get_typestore

    from tests.fixtures.formats import rosbag as fx

    ros1 = path.suffix == ".bag"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    msgs = {t: list(fx._msgs(ts, t, enc, n, h, w, stamps, ros1=ros1)) for t, enc in topics.items()}
    types = {t: "sensor_msgs/msg/CompressedImage" if "jpeg" in enc else "sensor_msgs/msg/Image" for t, enc in topics.items()}
    if ros1:
        from rosbags.rosbag1 import Writer

        with Writer(path) as writer:
            for topic, typ in types.items():
                conn = writer.add_connection(topic, typ, typestore=ts)
                for i, (_, msg) in enumerate(msgs[topic]):
                    writer.write(conn, int(logs[i]), ts.serialize_ros1(msg, typ))
        return
    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="uniskill-data tests")
        for topic, typ in types.items():
            schema = writer.register_schema(name=typ, encoding="ros2msg", data=ts.generate_msgdef(typ, ros_version=2)[0].encode())
            channel = writer.register_channel(topic=topic, message_encoding="cdr", schema_id=schema)
            for i, (_, msg) in enumerate(msgs[topic]):
                writer.add_message(channel_id=channel, log_time=int(logs[i]), publish_time=int(logs[i]), sequence=i,
                                   data=bytes(ts.serialize_cdr(msg, typ)))
        writer.finish()


TS = ["ts_nan", "ts_inf", "ts_back", "ts_repeat"]
SIZES = ["1x1", "10000x10", "zero"]
CASES = (
    [("video_folder", ext, c) for ext in ("mp4", "webm") for c in ["ts_back", "ts_repeat", "bframes", *SIZES]]
    + [("lerobot", "v2.1", c) for c in TS + SIZES]
    + [("droid", "", c) for c in TS + SIZES]
    + [("bridge", "", c) for c in TS + SIZES]
    + [("libero", "", c) for c in SIZES]
    + [("rosbag", storage, c) for storage in ("ros1", "mcap") for c in ["ts_back", "ts_repeat", *SIZES]]
)
# Tiny fixtures: N frames, one camera where the writer allows it, one episode of LeRobot v2.1
# (read without importing lerobot).
FIXTURE_KW = {"lerobot": dict(frames=N, episodes=1, version="v2.1"), "droid": dict(frames=N),
              "bridge": dict(frames=N, cameras=1), "libero": dict(frames=N)}


@pytest.fixture(scope="module")
def child():
    c = Child(timeout_s=60)
    yield c
    c.close()


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """kind -> (root, info) of each format's tiny real fixture, written once per module."""
    cache: dict[str, tuple[Path, dict]] = {}

    def get(kind: str) -> tuple[Path, dict]:
        if kind not in cache:
            root = tmp_path_factory.mktemp(f"edge-{kind}") / "data"
            info = fixture_module(kind).write_fixture(root, **FIXTURE_KW[kind])
            cache[kind] = (root, {**info, "root": str(root)})
        return cache[kind]

    return get


def _input(kind: str, variant: str, case: str, i: int, work: Path, pristine) -> tuple[dict, str, tuple] | None:
    if kind in ("video_folder", "rosbag"):
        made = (video_folder_case(work, case, i, variant) if kind == "video_folder"
                else rosbag_case(work, case, i, variant))
        if made is None:
            return None
        options = {"kind": kind, "path": str(work), "embodiment": "human"}
        return options, *made
    root, info = pristine(kind)
    shutil.copytree(root, work)
    made = {"lerobot": lambda: lerobot_case(work, case, i), "droid": lambda: droid_case(work, case, i, info),
            "bridge": lambda: bridge_case(work, case, i, info), "libero": lambda: libero_case(work, case, i, info)}[kind]()
    return {**info["options"], "path": str(work)}, *made


@pytest.mark.timeout(300)
@pytest.mark.parametrize(("kind", "variant", "case"), CASES, ids=["-".join(c for c in x if c) for x in CASES])
def test_edge_input_is_read_or_skipped_with_its_reason(kind, variant, case, child, pristine, tmp_path):
    tried = []

    @settings(max_examples=EXAMPLES if case.startswith("ts_") else 1, derandomize=True, deadline=None,
              database=None, suppress_health_check=list(HealthCheck))
    @given(st.integers(0, N - 2))
    def run(i):
        work = tmp_path / f"in{len(tried)}"
        tried.append(i)
        made = _input(kind, variant, case, i, work, pristine)
        if made is None:
            return
        options, edited, (outcome, pattern) = made
        result = child.call("encode_source", {"sources": [options], **PIPELINE})
        assert result["outcome"] == "ok", result.get("traceback", result)
        episodes = result["episodes"]
        assert episodes, result
        mine = [e for e in episodes if edited in (e.get("episode") or "")]
        assert mine, (edited, episodes)
        for ep in mine:
            assert ep["outcome"] == outcome, (case, i, ep)
            if outcome == "skipped":
                assert ep["path"] and re.search(pattern, ep["reason"]), (case, i, ep)
                continue
            assert ep["frames"] > 0, ep
            if pattern:  # the documented fallback that was taken
                assert ep["timestamp_source"] == pattern, ep
            if case in ("1x1", "10000x10") and ep["size"][0] is not None:
                assert ep["size"] == [int(v) for v in case.split("x")], ep
        for ep in episodes:  # the untouched ones read; anything skipped says why
            assert ep["outcome"] == "ok" or (ep["reason"] and ep["path"]), ep

    run()
    assert tried
