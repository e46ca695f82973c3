"""Decompression bombs and huge episodes are refused from their headers, before decoding.

Sizes are checked against Pillow's header reader (an independent parser); "not decoded" is shown
by raising the limit: the same file then reaches the decoder and fails or decodes differently.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from tests.fixtures.formats import bridge as bridge_fixture
from tests.fixtures.videos import write_video
from uniskill_data.build_task import EpisodeTask
from uniskill_data.config import FramesConfig, PairsConfig
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.image_files import ImageFiles, image_size
from uniskill_data.stages.encode import EncodeEpisode
from uniskill_data.video import decode_frames, video_episode

Image.MAX_IMAGE_PIXELS = None  # let Pillow report a bomb's size instead of refusing it


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_claiming(path: Path, width: int, height: int, rows: int | None = None) -> Path:
    """A PNG whose IHDR says width x height (RGB 8-bit); ``rows`` of black pixel data (all when
    None: a complete, valid image; fewer: what a bomb's first few KB look like)."""
    rows = height if rows is None else rows
    comp = zlib.compressobj(9)
    line = bytes(1 + 3 * width)  # filter byte 0 + black pixels
    idat = b"".join(comp.compress(line) for _ in range(rows)) + comp.flush()
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                     + _chunk(b"IDAT", idat) + _chunk(b"IEND", b""))
    return path


def jpeg_claiming(path: Path, width: int, height: int, progressive: bool = False) -> Path:
    """A real cv2-encoded JPEG (with an EXIF-like APP1 in front) whose SOF says width x height."""
    params = [cv2.IMWRITE_JPEG_QUALITY, 90, cv2.IMWRITE_JPEG_PROGRESSIVE, int(progressive)]
    blob = bytearray(cv2.imencode(".jpg", np.full((16, 16, 3), 128, np.uint8), params)[1].tobytes())
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 300) + b"Exif\0\0" + bytes(294)
    blob[2:2] = app1
    sof = next(i for i in range(2, len(blob) - 1) if blob[i] == 0xFF and blob[i + 1] in (0xC0, 0xC2))
    blob[sof + 5:sof + 9] = struct.pack(">HH", height, width)
    path.write_bytes(bytes(blob))
    return path


@pytest.mark.parametrize("progressive", [False, True])
def test_header_sizes_match_pillow(tmp_path, progressive):
    for w, h in [(1, 1), (640, 480), (30000, 30000), (10000, 10)]:
        jpg = jpeg_claiming(tmp_path / f"{w}x{h}.jpg", w, h, progressive)
        png = png_claiming(tmp_path / f"{w}x{h}.png", w, h, rows=1)
        assert image_size(jpg) == Image.open(jpg).size == (w, h)
        assert image_size(png) == Image.open(png).size == (w, h)
    real = tmp_path / "real.png"
    cv2.imwrite(str(real), np.zeros((37, 53, 3), np.uint8))
    assert image_size(real) == Image.open(real).size == (53, 37)
    for bad in (b"", b"\xff\xd8", b"\xff\xd8\xff\xe0\x00", b"GIF89a", b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR"):
        (tmp_path / "bad").write_bytes(bad)
        assert image_size(tmp_path / "bad") is None


@pytest.mark.parametrize("kind", ["png", "jpg"])
def test_30000x30000_image_is_skipped_with_the_reason_not_decoded(tmp_path, kind):
    path = tmp_path / f"bomb.{kind}"
    (png_claiming(path, 30000, 30000, rows=4) if kind == "png" else jpeg_claiming(path, 30000, 30000))
    with pytest.raises(SourceError, match=r"frame claims 30000x30000 = 900.0 MP, over frames.max_pixels \(40.0 MP\); "
                                          "not decoded") as exc:
        next(ImageFiles([path], "ep")())
    assert exc.value.path == str(path) and exc.value.episode == "ep"
    if kind == "png":
        # With the limit raised the same file reaches the decoder (which then fails on the
        # missing rows): so it was the header check that stopped it above.
        with pytest.raises(SourceError, match="not a decodable image"):
            next(ImageFiles([path], "ep", max_pixels=10**9)())


def test_a_small_jpeg_bomb_really_expands_unless_refused(tmp_path):
    # libjpeg pads missing scan data, so a 1 KB JPEG claiming 3000x3000 decodes to 27 MB of RGB
    # (claiming 30000x30000 it takes 20 s and 2.7 GB here): the limit is what stops it.
    path = jpeg_claiming(tmp_path / "b.jpg", 3000, 3000)
    assert path.stat().st_size < 2000
    with pytest.raises(SourceError, match="3000x3000 = 9.0 MP, over frames.max_pixels"):
        next(ImageFiles([path], "ep", max_pixels=1_000_000)())
    assert next(ImageFiles([path], "ep")()).shape == (3000, 3000, 3)


def test_a_valid_png_over_the_limit_is_refused_and_decodes_under_it(tmp_path):
    path = png_claiming(tmp_path / "big.png", 2000, 1500)  # complete and valid
    with pytest.raises(SourceError, match="2000x1500 = 3.0 MP, over frames.max_pixels"):
        next(ImageFiles([path], "ep", max_pixels=2_999_999)())
    assert next(ImageFiles([path], "ep", max_pixels=3_000_000)()).shape == (1500, 2000, 3)


def test_bomb_in_a_bridge_episode_is_a_skip_naming_the_file(tmp_path):
    info = bridge_fixture.write_fixture(tmp_path / "b", frames=6, cameras=1)
    bomb = Path(info["traj_dirs"][1]) / "images0" / "im_3.jpg"  # a later frame: frame 0 is fine
    jpeg_claiming(bomb, 30000, 30000)
    pipeline = {"sources": [info["options"]], "pairs": {"k_seconds": [0.2, 0.4], "per_episode": 2}}
    task = EpisodeTask.from_pipeline(pipeline)
    from uniskill_data.sources import source_class

    refs = list(source_class("bridge")(task.sources[0].options).list_episodes())
    results = [task(i, ref) for i, ref in enumerate(refs)]
    assert [r.skip is None for r in results] == [i != 1 for i in range(len(refs))]
    assert "frame claims 30000x30000" in results[1].skip["reason"]
    # The configured limit is the one applied: 64x48 frames with max_pixels 1000 are refused at
    # the first file, before any decode.
    pipeline["frames"] = {"max_pixels": 1000}
    small = EpisodeTask.from_pipeline(pipeline)(0, refs[0])
    assert "64x48 = 0.0 MP, over frames.max_pixels (0.0 MP)" in small.skip["reason"]


def test_max_frames_and_video_stream_size_are_checked_before_decoding(tmp_path):
    path = tmp_path / "v.mp4"
    write_video(path, 12, size=(48, 64))
    ep = video_episode(path, id="v", source="s", embodiment="human")
    pairs = PairsConfig(k_seconds=[0.05, 0.2], per_episode=2)
    assert EncodeEpisode(FramesConfig(size=16), pairs)(ep, "e0").num_frames == 12
    with pytest.raises(SourceError, match=r"12 frames, over frames.max_frames \(10\)"):
        EncodeEpisode(FramesConfig(size=16, max_frames=10), pairs)(ep, "e0")
    with pytest.raises(SourceError, match="64x48 = 0.0 MP, over frames.max_pixels"):
        EncodeEpisode(FramesConfig(size=16, max_pixels=64 * 48 - 1), pairs)(ep, "e0")
    with pytest.raises(SourceError, match="64x48 = 0.0 MP, over frames.max_pixels") as exc:
        next(decode_frames(path, episode="v", max_pixels=100))
    assert exc.value.path == str(path)


def test_limits_are_typed_config_keys():
    from uniskill_data.config import load_pipeline

    with pytest.raises(ConfigError, match="frames.max_pixels"):
        load_pipeline(data={"sources": [{"kind": "video_folder", "path": "/x", "embodiment": "h"}],
                            "frames": {"max_pixels": 0}})


def _child_thread_state(_):
    import os

    import cv2

    from uniskill_data.engines import worker_init

    try:
        from threadpoolctl import threadpool_info

        pools = sorted({p["num_threads"] for p in threadpool_info()})
    except ImportError:
        pools = None
    return ({k: os.environ.get(k) for k in (*worker_init.THREAD_ENV, worker_init.DECODE_THREADS)},
            cv2.getNumThreads(), pools)


@pytest.mark.timeout(180)
def test_spawned_workers_start_with_thread_limits(monkeypatch):
    from concurrent.futures import ProcessPoolExecutor

    from uniskill_data.engines.worker_init import THREAD_ENV, spawn_context

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")  # a value the user chose is kept
    import os

    before = dict(os.environ)
    cores = os.cpu_count() or 1
    with ProcessPoolExecutor(2, mp_context=spawn_context(2)) as pool:
        env, cv2_threads, pools = pool.submit(_child_thread_state, 0).result(timeout=120)
    share = str(max(1, cores // 2))
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == env["UNISKILL_DECODE_THREADS"] == share
    assert env["MKL_NUM_THREADS"] == "3"
    assert cv2_threads == int(share)
    if pools is not None:  # the BLAS/OpenMP pools numpy and cv2 loaded were sized by the env
        assert max(pools) <= max(int(share), 3), pools
    assert dict(os.environ) == before  # the parent's environment is untouched
    assert all(k not in os.environ or k == "MKL_NUM_THREADS" for k in THREAD_ENV)


# ---- limits inside ROS bags and LeRobot video spans -----------------------------------------

def _jpeg_msg(path_bytes: bytes) -> dict:
    return {"format": "rgb8; jpeg compressed bgr8", "data": np.frombuffer(path_bytes, np.uint8)}


def _bag_task(tmp_path, payloads: list[bytes], **frames):
    from tests.test_sources_rosbag import _bag_with
    from uniskill_data.sources import source_class

    bag = _bag_with(tmp_path, {"/cam/jpeg": ("sensor_msgs/msg/CompressedImage", [_jpeg_msg(p) for p in payloads])})
    pipeline = {"sources": [{"kind": "rosbag", "path": str(bag), "embodiment": "human"}],
                "pairs": {"k_seconds": [0.1, 0.2], "per_episode": 1}, "frames": {"size": 16, **frames}}
    task = EpisodeTask.from_pipeline(pipeline)
    refs = list(source_class("rosbag")(task.sources[0].options).list_episodes())
    return bag, task, refs


def _small_jpeg(value: int = 128) -> bytes:
    return cv2.imencode(".jpg", np.full((20, 20, 3), value, np.uint8))[1].tobytes()


def test_30000x30000_jpeg_in_a_bag_is_skipped_with_the_reason(tmp_path):
    bomb = jpeg_claiming(tmp_path / "bomb.jpg", 30000, 30000).read_bytes()
    assert Image.open(tmp_path / "bomb.jpg").size == (30000, 30000)  # what Pillow's header reader says
    # The bomb first (refused when the episode is opened, from its header) and later in the
    # topic (refused at that message, before it reaches the decoder: decoding it takes 20 s, 2.7 GB).
    for payloads in ([bomb, _small_jpeg(), _small_jpeg()], [_small_jpeg(), _small_jpeg(), bomb]):
        bag, task, refs = _bag_task(tmp_path / str(len(payloads[0])), payloads)
        result = task(0, refs[0])
        assert result.sample is None, "the bomb was decoded"
        assert result.skip["path"] == str(bag) and result.skip["episode"] == "run.bag:/cam/jpeg"
        assert "frame claims 30000x30000 = 900.0 MP, over frames.max_pixels (40.0 MP); not decoded" in result.skip["reason"]


def test_bag_frames_are_checked_against_the_configured_limit(tmp_path):
    # 1 KB claiming 3000x3000 really decodes (libjpeg pads the scan) to 27 MB: the configured
    # limit refuses it at its own message, the default lets it through.
    mid = jpeg_claiming(tmp_path / "mid.jpg", 3000, 3000).read_bytes()
    payloads = [_small_jpeg(), mid, _small_jpeg()]
    _, task, refs = _bag_task(tmp_path / "a", payloads, max_pixels=1_000_000)
    result = task(0, refs[0])
    assert "message 1: frame claims 3000x3000 = 9.0 MP, over frames.max_pixels (1.0 MP)" in result.skip["reason"]
    _, task, refs = _bag_task(tmp_path / "b", payloads)
    assert task(0, refs[0]).sample.meta["num_frames"] == 3
    # Raw Images: width x height is the declared size.
    from tests.fixtures.formats import rosbag as fx
    from tests.test_sources_rosbag import _bag_with

    raw = fx.image_fields(np.zeros((40, 50, 3), np.uint8), "bgr8")
    bag = _bag_with(tmp_path / "raw", {"/cam": ("sensor_msgs/msg/Image", [raw, raw])})
    pipeline = {"sources": [{"kind": "rosbag", "path": str(bag), "embodiment": "human"}],
                "pairs": {"k_seconds": [0.1, 0.2], "per_episode": 1}, "frames": {"size": 16, "max_pixels": 1999}}
    task = EpisodeTask.from_pipeline(pipeline)
    ref = next(iter(task.sources[0].list_episodes()))
    assert "frame claims 50x40 = 0.0 MP, over frames.max_pixels" in task(0, ref).skip["reason"]


def test_lerobot_video_span_is_checked_against_the_configured_limit(tmp_path):
    from tests.fixtures.formats import lerobot as lerobot_fixture
    from uniskill_data.sources import source_class

    info = lerobot_fixture.write_fixture(tmp_path / "lr", frames=3, episodes=1, version="v2.1")
    src = source_class("lerobot")(source_class("lerobot").Options.model_validate(info["options"]))
    ep = src.open_episode(next(iter(src.list_episodes())))
    pairs = PairsConfig(k_seconds=[0.1, 0.2], per_episode=1)
    assert EncodeEpisode(FramesConfig(size=16, max_pixels=128 * 96), pairs)(ep, "e0").num_frames == 3
    ep = src.open_episode(next(iter(src.list_episodes())))
    with pytest.raises(SourceError, match=r"frame claims 128x96 = 0.0 MP, over frames.max_pixels") as exc:
        EncodeEpisode(FramesConfig(size=16, max_pixels=128 * 96 - 1), pairs)(ep, "e0")
    assert exc.value.path == ep.path and exc.value.path.endswith(".mp4") and exc.value.episode == ep.id


def test_droid_episode_is_checked_against_the_configured_limit_before_decoding(tmp_path):
    # DROID decodes its MP4s itself: the stored frame size must reach the open-time check, or only
    # the 40 MP default would ever apply.
    from tests.fixtures.formats import droid as droid_fixture
    from uniskill_data.sources import source_class

    info = droid_fixture.write_fixture(tmp_path / "droid", frames=6)
    pipeline = {"sources": [info["options"]], "pairs": {"k_seconds": [0.1, 0.2], "per_episode": 1},
                "frames": {"size": 16, "max_pixels": 64 * 36 - 1}}
    task = EpisodeTask.from_pipeline(pipeline)
    refs = list(source_class("droid")(task.sources[0].options).list_episodes())
    results = [task(i, ref) for i, ref in enumerate(refs)]
    assert results and all(r.skip is not None for r in results)
    assert all("over frames.max_pixels" in r.skip["reason"] for r in results), [r.skip for r in results]
