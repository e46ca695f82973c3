"""``rosbag``: image topics of ROS1 bags, ROS2 bags (sqlite3 or mcap storage) and bare .mcap files.

``path`` is one ``.bag`` / ``.mcap`` / ``.db3`` file, one ROS2 bag directory (with
``metadata.yaml``), or a directory searched recursively for all of these (sorted; a ROS2 bag
directory counts as one bag). Everything is read with rosbags' ``AnyReader``, which also opens a
bare .mcap (ROS2 ``ros2msg`` schemas, CDR messages) and uses the message definitions the bag
embeds (ROS2 Humble's types when a bag embeds none).

Episodes: one per image topic (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``) per bag,
or, with ``split_gap_s``, one per run of messages without a gap longer than that. ``topics``
selects topics (default: every image topic); the camera name is the topic. The episode id is
``<bag path relative to path>:<topic>`` (plus ``#<segment>`` when splitting).

Time: the messages' ``header.stamp`` (default, ``time: header``) or the time they were logged
(``time: log``), in log order. Header stamps that do not strictly increase in log order are an
error naming the message, not silently re-sorted: re-sorting would reorder frames against what the
recorder saw, and a driver that leaves stamps at zero would collapse the episode; ``time: log``
is the fix. fps is 1 / median stamp interval (1.0 for a single message).

Listing is cheap: message counts come from the bag's index, except with ``split_gap_s``, which
reads each selected topic's stamps (12 header bytes per message; pixels are not decoded). Opening
an episode reads the stamps of its topic the same way; its frames are decoded in one more pass
over that topic's messages, one message at a time. Image encodings and the 16-bit/depth to
8-bit mapping are described in ``uniskill_data/sources/_ros_images.py``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode, fps_from_timestamps
from uniskill_data.errors import MissingDependencyError, SourceError
from uniskill_data.sources._ros_images import (
    COMPRESSED_TYPE,
    IMAGE_TYPES,
    RAW_ENCODINGS,
    UnknownEncoding,
    declared_size,
    decode_image,
    header_stamp_ns,
    parse_format,
)
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions
from uniskill_data.stages.limits import PixelLimited

BAG_SUFFIXES = (".bag", ".mcap", ".db3")


class RosbagOptions(SourceOptions):
    kind: str = "rosbag"
    topics: list[str] | None = Field(default=None, description="Image topics to read; None = every image topic.")
    time: Literal["header", "log"] = Field(default="header", description="header.stamp, or the time logged.")
    split_gap_s: float | None = Field(
        default=None, gt=0, description="Start a new episode where stamps jump by more than this many seconds."
    )
    depth_max_m: float = Field(default=5.0, gt=0, description="Depth (16UC1 mm, 32FC1 m) mapped 0..this to 0..255.")


def find_bags(root: Path) -> list[Path]:
    """Every bag under ``root`` in sorted order; a ROS2 bag directory is one bag (its storage
    files are not listed again)."""
    if root.is_file():
        return [root] if root.suffix in BAG_SUFFIXES else []
    if (root / "metadata.yaml").is_file():
        return [root]
    bags = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        dirnames.sort()
        if here != root and "metadata.yaml" in filenames:
            bags.append(here)
            dirnames.clear()
            continue
        bags.extend(here / f for f in sorted(filenames) if Path(f).suffix in BAG_SUFFIXES)
    return sorted(bags)


@lru_cache(maxsize=1)
def _default_typestore():
    """Types for bags that embed no message definitions (older ROS2 sqlite3 bags)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _open_reader(bag: Path, episode: str | None = None):
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:  # pragma: no cover - rosbags is a hard dependency of the package
        raise MissingDependencyError("the rosbag source needs rosbags: pip install rosbags") from None
    try:
        reader = AnyReader([bag], default_typestore=_default_typestore())
        reader.open()
    except Exception as exc:  # rosbags raises reader-, storage- and type-specific errors
        raise SourceError(f"not a readable bag: {type(exc).__name__}: {exc}", path=str(bag), episode=episode) from None
    return reader


@dataclass(frozen=True)
class _TopicTimes:
    log_ns: np.ndarray  # per message, in log order
    key_ns: np.ndarray  # the episode's clock (header stamp or log time), per message
    first_msg: object  # the first message, deserialised: to check its encoding up front


class RosbagSource(Source):
    kind = "rosbag"
    Options = RosbagOptions

    # Opening a bag parses its index, metadata.yaml and message definitions, which costs more than
    # reading a short topic; so idle readers are kept (one per bag, a few bags) and reused. A reader
    # is checked out by one pass at a time, so interleaved episodes never share a file position.
    _MAX_IDLE = 4

    def __init__(self, options: SourceOptions, source_index: int = 0):
        super().__init__(options, source_index)
        self._idle: dict[Path, object] = {}

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_idle": {}}  # open files do not travel

    def _checkout(self, bag: Path, episode: str | None = None):
        reader = self._idle.pop(bag, None)
        return reader if reader is not None else _open_reader(bag, episode)

    def _checkin(self, bag: Path, reader) -> None:
        if bag in self._idle:
            reader.close()
            return
        self._idle[bag] = reader
        while len(self._idle) > self._MAX_IDLE:
            self._idle.pop(next(iter(self._idle))).close()

    def _rel(self, bag: Path) -> str:
        root = self.root
        if bag == root:
            return bag.name
        return bag.relative_to(root).as_posix()

    def _selected(self) -> list[str] | None:
        return self.options.topics or self.options.cameras

    def _times(self, reader, conns, bag: Path, topic: str, episode: str) -> _TopicTimes:
        """Every message's log time and clock time, from one pass that reads headers only."""
        log, key, first = [], [], None
        use_header = self.options.time == "header"
        try:
            for conn, log_ns, raw in reader.messages(connections=conns):
                if first is None:
                    first = reader.deserialize(raw, conn.msgtype)
                log.append(log_ns)
                key.append(header_stamp_ns(raw, ros2=reader.is2) if use_header else log_ns)
        except UnknownEncoding as exc:
            raise SourceError(f"topic {topic}, message {len(log)}: {exc}", path=str(bag), episode=episode) from None
        except Exception as exc:  # truncated chunks, bad CDR, ...
            raise SourceError(
                f"topic {topic}: reading message {len(log)} failed: {type(exc).__name__}: {exc}",
                path=str(bag),
                episode=episode,
            ) from None
        if not log:
            raise SourceError(f"topic {topic} has no messages", path=str(bag), episode=episode)
        key_arr = np.asarray(key, dtype=np.int64)
        bad = np.flatnonzero(np.diff(key_arr) <= 0)
        if len(bad):
            i = int(bad[0])
            what = "header stamps" if use_header else "log times"
            hint = "; set `time: log` to use the time each message was logged" if use_header else ""
            raise SourceError(
                f"topic {topic}: {what} do not strictly increase at message {i + 1} "
                f"({key_arr[i]} ns then {key_arr[i + 1]} ns){hint}",
                path=str(bag),
                episode=episode,
            )
        return _TopicTimes(np.asarray(log, dtype=np.int64), key_arr, first)

    def _segments(self, key_ns: np.ndarray) -> list[tuple[int, int]]:
        if self.options.split_gap_s is None:
            return [(0, len(key_ns))]
        cuts = np.flatnonzero(np.diff(key_ns) > self.options.split_gap_s * 1e9) + 1
        edges = [0, *cuts.tolist(), len(key_ns)]
        return list(zip(edges[:-1], edges[1:], strict=True))

    def check(self) -> Iterator[tuple[str, str]]:
        """A selected topic that no bag has as an image topic is a pipeline mistake (a topic
        missing from some bags only is reported per bag by the listing). Only bags' indexes are
        read; bags that cannot be opened are left to the listing to report."""
        yield from super().check()
        selected = self._selected()
        if not selected or not self.root.exists():
            return
        key = "topics" if self.options.topics else "cameras"
        images: set[str] = set()
        types: dict[str, str] = {}
        opened = False
        for bag in find_bags(self.root):
            try:
                reader = _open_reader(bag)
            except SourceError:
                continue
            opened = True
            try:
                for conn in reader.connections:
                    types.setdefault(conn.topic, conn.msgtype)
                    if conn.msgtype in IMAGE_TYPES:
                        images.add(conn.topic)
            finally:
                reader.close()
            if images.issuperset(selected):
                return
        if not opened:
            return
        for topic in selected:
            if topic in images:
                continue
            what = f"is {types[topic]}, not an image type" if topic in types else "is in none of the bags"
            yield key, f"topic {topic} {what} (image topics: {', '.join(sorted(images)) or 'none'})"

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        root = self.root
        if not root.exists():
            yield Skipped(str(root), "path does not exist")
            return
        bags = find_bags(root)
        if not bags:
            yield Skipped(str(root), f"no bags here ({', '.join(BAG_SUFFIXES)} files or ROS2 bag directories)")
            return
        n = 0
        for bag in bags:
            rel = self._rel(bag)
            try:
                reader = self._checkout(bag)
            except SourceError as exc:
                yield Skipped(str(bag), exc.reason)
                continue
            try:
                by_topic: dict[str, list] = {}
                types: dict[str, str] = {}
                for conn in reader.connections:
                    types[conn.topic] = conn.msgtype
                    if conn.msgtype in IMAGE_TYPES:
                        by_topic.setdefault(conn.topic, []).append(conn)
                if not by_topic:
                    listing = ", ".join(f"{t} ({m})" for t, m in sorted(types.items())) or "none"
                    yield Skipped(str(bag), f"no image topics (sensor_msgs/Image or CompressedImage); topics: {listing}")
                    continue
                selected = self._selected()
                topics = sorted(by_topic) if selected is None else list(selected)
                for topic in topics:
                    eid = f"{rel}:{topic}"
                    if topic not in by_topic:
                        reason = (
                            f"topic {topic} is {types[topic]}, not an image type"
                            if topic in types
                            else f"topic {topic} is not in this bag (image topics: {', '.join(sorted(by_topic))})"
                        )
                        yield Skipped(str(bag), reason, episode=eid)
                        continue
                    conns = by_topic[topic]
                    if sum(c.msgcount for c in conns) == 0:
                        yield Skipped(str(bag), f"topic {topic} has no messages", episode=eid)
                        continue
                    if self.options.split_gap_s is None:
                        keys = [eid]
                    else:
                        try:
                            times = self._times(reader, conns, bag, topic, eid)
                        except SourceError as exc:
                            yield Skipped(str(bag), exc.reason, episode=eid)
                            continue
                        keys = [f"{eid}#{k:03d}" for k in range(len(self._segments(times.key_ns)))]
                    for key in keys:
                        if self.options.max_episodes and n >= self.options.max_episodes:
                            return
                        yield self.ref(key, bag)
                        n += 1
            finally:
                self._checkin(bag, reader)

    def open_episode(self, ref: EpisodeRef) -> Episode:
        bag = Path(ref.path)
        rel = self._rel(bag)
        topic, _, seg = ref.key[len(rel) + 1 :].partition("#")
        reader = self._checkout(bag, ref.key)
        try:
            conns = [c for c in reader.connections if c.topic == topic and c.msgtype in IMAGE_TYPES]
            if not conns:
                raise SourceError(f"no image topic {topic} in this bag", path=str(bag), episode=ref.key)
            msgtype = conns[0].msgtype
            times = self._times(reader, conns, bag, topic, ref.key)
        finally:
            self._checkin(bag, reader)
        self._check_encoding(times.first_msg, msgtype, bag, topic, ref.key)
        segments = self._segments(times.key_ns)
        k = int(seg) if seg else 0
        if k >= len(segments):
            raise SourceError(
                f"segment {k} does not exist (topic {topic} splits into {len(segments)} at split_gap_s="
                f"{self.options.split_gap_s})",
                path=str(bag),
                episode=ref.key,
            )
        i0, i1 = segments[k]
        key_ns = times.key_ns[i0:i1]
        window = (int(times.log_ns[i0]), int(times.log_ns[i1 - 1]) + 1)
        ts = (key_ns - key_ns[0]).astype(np.float64) / 1e9
        first = times.first_msg
        try:  # the first message's size, so frames.max_pixels refuses a bomb before any decoding
            width, height = declared_size(first, msgtype)
        except UnknownEncoding as exc:
            raise SourceError(f"topic {topic}, message 0: {exc}", path=str(bag), episode=ref.key) from None
        extra = {
            "topic": topic,
            "msgtype": msgtype,
            "time": self.options.time,
            "start_ns": int(key_ns[0]),
            "encoding": str(first.format if msgtype == COMPRESSED_TYPE else first.encoding),
            "width": width,
            "height": height,
        }
        return Episode(
            id=ref.key,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=topic,
            fps=fps_from_timestamps(ts),
            timestamps=ts,
            # Every message's own size is checked too, against the limit the build sets.
            frames=PixelLimited(lambda max_pixels: self._frames(bag, topic, key_ns, window, ref.key, max_pixels)),
            path=str(bag),
            source_indices=np.arange(i0, i1, dtype=np.int64),
            extra=extra,
        )

    @staticmethod
    def _check_encoding(msg, msgtype: str, bag: Path, topic: str, episode: str) -> None:
        """Reject an encoding we cannot turn into RGB before any frame is decoded."""
        if msgtype == COMPRESSED_TYPE:
            _, codec, _ = parse_format(msg.format)
            if not set(codec.split()) - {"compresseddepth"} <= {"jpeg", "jpg", "png"}:
                raise SourceError(
                    f"topic {topic}: unsupported CompressedImage format {msg.format!r} (reads jpeg and png)",
                    path=str(bag),
                    episode=episode,
                )
        elif str(msg.encoding).lower() not in RAW_ENCODINGS:
            raise SourceError(
                f"topic {topic}: unsupported Image encoding {msg.encoding!r} (supported: {', '.join(RAW_ENCODINGS)})",
                path=str(bag),
                episode=episode,
            )

    def _frames(self, bag: Path, topic: str, key_ns: np.ndarray, window: tuple[int, int], episode: str,
                max_pixels: int):
        """One pass over the topic's messages in the episode's log-time window, decoding each."""
        reader = self._checkout(bag, episode)
        use_header = self.options.time == "header"
        lo, hi = int(key_ns[0]), int(key_ns[-1])
        n = 0
        finished = False
        try:
            conns = [c for c in reader.connections if c.topic == topic and c.msgtype in IMAGE_TYPES]
            for conn, log_ns, raw in reader.messages(connections=conns, start=window[0], stop=window[1]):
                try:
                    key = header_stamp_ns(raw, ros2=reader.is2) if use_header else log_ns
                    if key < lo or key > hi:
                        continue  # a neighbouring segment's message in the same log window
                    if n >= len(key_ns) or key != key_ns[n]:
                        raise SourceError(
                            f"topic {topic}: message {n} has stamp {key} ns where {int(key_ns[min(n, len(key_ns) - 1)])} "
                            "ns was listed (the bag changed while reading?)",
                            path=str(bag),
                            episode=episode,
                        )
                    frame = decode_image(reader.deserialize(raw, conn.msgtype), conn.msgtype,
                                         depth_max_m=self.options.depth_max_m, max_pixels=max_pixels)
                except UnknownEncoding as exc:
                    raise SourceError(f"topic {topic}, message {n}: {exc}", path=str(bag), episode=episode) from None
                yield frame
                n += 1
            finished = True
        except SourceError:
            raise
        except Exception as exc:  # truncated chunk, bad CDR mid-bag
            raise SourceError(
                f"topic {topic}: reading message {n} failed: {type(exc).__name__}: {exc}", path=str(bag), episode=episode
            ) from None
        finally:
            if finished:
                self._checkin(bag, reader)
            else:  # abandoned or failed mid-pass: do not hand this reader out again
                reader.close()


SOURCE = RosbagSource
