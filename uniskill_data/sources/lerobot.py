"""``lerobot``: a LeRobotDataset on disk, codebase v3.0 or v2.1, one episode per (episode, video key).

Layouts, as lerobot 0.6.1 writes (v3.0) and as the hub still holds (v2.1)::

    v3.0  meta/info.json  meta/episodes/chunk-000/file-000.parquet  meta/tasks.parquet
          data/chunk-000/file-000.parquet             many episodes per file
          videos/<video_key>/chunk-000/file-000.mp4   many episodes per file, each at
                                                      [from_timestamp, to_timestamp)
    v2.1  meta/info.json  meta/episodes.jsonl  meta/tasks.jsonl  meta/episodes_stats.jsonl
          data/chunk-000/episode_000029.parquet       one episode per file
          videos/chunk-000/<video_key>/episode_000029.mp4

Paths always come from info.json's ``data_path``/``video_path`` templates. The metadata is read
with pyarrow and json directly, never downloaded: lerobot 0.6.1's ``lerobot.datasets`` needs its
``dataset`` extra (``datasets``, ``pandas``) and PyAV < 16, neither of which this package's
environment has, and its loader falls back to the hub when a file is missing. The reader is
checked against datasets written by lerobot's own ``LeRobotDataset.create`` / ``save_episode``.

An episode whose parquet or video file is absent (metadata that lists more episodes than the
files hold, as in a partial download) is reported as ``Skipped`` and the rest are read.

Timestamps are the parquet ``timestamp`` column, made relative to the episode's first frame;
while decoding, every video frame's time must match ``from_timestamp + timestamp`` within
``tolerance_s`` (lerobot's own default, 1e-4 s), otherwise SourceError names the episode.
Language is the episode's task(s); ``observation.state`` and ``action`` become state and actions.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.sources._video_span import decode_span
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions

STATE_KEY = "observation.state"
ACTION_KEY = "action"


class LeRobotOptions(SourceOptions):
    kind: str = "lerobot"
    episodes: list[int] | None = Field(default=None, description="Episode indices to read; None = all.")
    tolerance_s: float = Field(
        default=1e-4, gt=0, description="Allowed gap between a video frame's time and the parquet timestamp."
    )


@dataclass(frozen=True)
class _EpisodeMeta:
    index: int
    length: int
    tasks: tuple[str, ...]
    data_file: Path
    videos: dict[str, tuple[Path, float, float]]  # video key -> (file, from_timestamp, to_timestamp)


@dataclass(frozen=True)
class _Dataset:
    version: str
    fps: float
    robot_type: str | None
    video_keys: tuple[str, ...]
    episodes: tuple[_EpisodeMeta, ...]


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SourceError("file not found", path=str(path)) from None
    except json.JSONDecodeError as exc:
        raise SourceError(f"not valid JSON: {exc}", path=str(path)) from None


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise SourceError("file not found", path=str(path))
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise SourceError(f"line {n} is not valid JSON: {exc}", path=str(path)) from None
    return rows


def _require(mapping: dict, keys: tuple[str, ...], where: Path) -> None:
    missing = [k for k in keys if k not in mapping]
    if missing:
        raise SourceError(f"missing key(s) {', '.join(missing)}", path=str(where))


def _load_v3(root: Path, info: dict) -> list[_EpisodeMeta]:
    import pyarrow.parquet as pq

    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise SourceError("no episode metadata (meta/episodes/chunk-*/file-*.parquet)", path=str(root / "meta"))
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    episodes = []
    for f in files:
        try:
            schema = pq.read_schema(f)
            columns = [c for c in schema.names if not c.startswith("stats/")]  # stats are big and unused
            rows = pq.read_table(f, columns=columns).to_pylist()
        except Exception as exc:  # pyarrow raises several types for a corrupt file
            raise SourceError(f"unreadable episode metadata: {exc}", path=str(f)) from None
        needed = ("episode_index", "length", "data/chunk_index", "data/file_index") + tuple(
            f"videos/{k}/{c}" for k in video_keys for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
        )
        _require(dict.fromkeys(columns), needed, f)
        for row in rows:
            data = info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
            videos = {}
            for k in video_keys:
                rel = info["video_path"].format(
                    video_key=k, chunk_index=row[f"videos/{k}/chunk_index"], file_index=row[f"videos/{k}/file_index"]
                )
                videos[k] = (root / rel, float(row[f"videos/{k}/from_timestamp"]), float(row[f"videos/{k}/to_timestamp"]))
            episodes.append(
                _EpisodeMeta(int(row["episode_index"]), int(row["length"]), tuple(row.get("tasks") or ()), root / data, videos)
            )
    return episodes


def _load_v2(root: Path, info: dict) -> list[_EpisodeMeta]:
    path = root / "meta" / "episodes.jsonl"
    chunks_size = int(info.get("chunks_size", 1000))
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    episodes = []
    for row in _read_jsonl(path):
        _require(row, ("episode_index", "length"), path)
        idx = int(row["episode_index"])
        chunk = idx // chunks_size
        data = info["data_path"].format(episode_chunk=chunk, episode_index=idx)
        videos = {
            k: (root / info["video_path"].format(episode_chunk=chunk, video_key=k, episode_index=idx), 0.0, float("inf"))
            for k in video_keys
        }
        episodes.append(_EpisodeMeta(idx, int(row["length"]), tuple(row.get("tasks") or ()), root / data, videos))
    return episodes


def load_dataset(root: Path) -> _Dataset:
    """The dataset's metadata: version, fps, video keys and every episode's files."""
    info_path = root / "meta" / "info.json"
    info = _read_json(info_path)
    _require(info, ("codebase_version", "fps", "features", "data_path"), info_path)
    version = str(info["codebase_version"])
    video_keys = tuple(k for k, ft in info["features"].items() if ft.get("dtype") == "video")
    if video_keys and not info.get("video_path"):
        raise SourceError("features list video keys but info.json has no video_path", path=str(info_path))
    if version.startswith("v3."):
        episodes = _load_v3(root, info)
    elif version in ("v2.0", "v2.1"):
        episodes = _load_v2(root, info)
    else:
        raise SourceError(f"unsupported codebase_version {version!r} (reads v2.0, v2.1 and v3.x)", path=str(info_path))
    return _Dataset(
        version=version,
        fps=float(info["fps"]),
        robot_type=info.get("robot_type"),
        video_keys=video_keys,
        episodes=tuple(sorted(episodes, key=lambda e: e.index)),
    )


def _episode_rows(meta: _EpisodeMeta, version: str, episode_id: str) -> dict[str, np.ndarray]:
    """The episode's rows of its data parquet: timestamp, frame_index and, if present, state and action."""
    import pyarrow.parquet as pq

    path = meta.data_file
    if not path.is_file():
        raise SourceError("data parquet not found", path=str(path), episode=episode_id)
    try:
        names = pq.read_schema(path).names
        _require(dict.fromkeys(names), ("timestamp", "frame_index", "episode_index"), path)
        columns = [c for c in ("timestamp", "frame_index", "episode_index", STATE_KEY, ACTION_KEY) if c in names]
        filters = [("episode_index", "=", meta.index)] if version.startswith("v3.") else None
        table = pq.read_table(path, columns=columns, filters=filters)
    except SourceError as exc:
        raise SourceError(exc.reason, path=str(path), episode=episode_id) from None
    except Exception as exc:  # truncated or corrupt parquet
        raise SourceError(f"unreadable parquet: {exc}", path=str(path), episode=episode_id) from None
    rows = {}
    for name in columns:
        col = table.column(name).combine_chunks()
        if name in (STATE_KEY, ACTION_KEY):
            width = col.type.list_size if hasattr(col.type, "list_size") else None
            flat = col.flatten().to_numpy(zero_copy_only=False)
            rows[name] = flat.reshape(len(col), -1 if width is None else width)
        else:
            rows[name] = col.to_numpy(zero_copy_only=False)
    if (rows["episode_index"] != meta.index).any():
        raise SourceError(
            f"data parquet holds rows of other episodes ({sorted(set(rows['episode_index'].tolist()))[:5]})",
            path=str(path),
            episode=episode_id,
        )
    if len(rows["timestamp"]) != meta.length:
        raise SourceError(
            f"the metadata says {meta.length} frames but the data parquet has {len(rows['timestamp'])} rows",
            path=str(path),
            episode=episode_id,
        )
    order = np.argsort(rows["frame_index"], kind="stable")
    if not np.array_equal(rows["frame_index"][order], np.arange(meta.length)):
        raise SourceError(
            "frame_index is not 0..length-1 (missing or duplicated rows)", path=str(path), episode=episode_id
        )
    return {k: v[order] for k, v in rows.items()}


class LeRobotSource(Source):
    """Every episode of a LeRobotDataset (v3.0 or v2.1), once per selected video key.

    ``cameras`` names video keys, in full (``observation.images.cam_high``) or by their last part
    (``cam_high``); the default is every video key. ``episodes`` picks episode indices.
    """

    kind = "lerobot"
    Options = LeRobotOptions

    @cached_property
    def dataset(self) -> _Dataset:
        return load_dataset(self.root)

    def _cameras(self) -> list[str]:
        keys = self.dataset.video_keys
        if self.options.cameras is None:
            return list(keys)
        chosen = []
        for cam in self.options.cameras:
            match = [k for k in keys if k == cam or k.rsplit(".", 1)[-1] == cam]
            if len(match) != 1:
                raise SourceError(
                    f"camera {cam!r} is not one video key of this dataset (video keys: {', '.join(keys) or 'none'}); "
                    "set `cameras:` to some of them",
                    path=str(self.root / "meta" / "info.json"),
                )
            chosen.append(match[0])
        return chosen

    @staticmethod
    def episode_id(index: int, video_key: str) -> str:
        return f"episode_{index:06d}/{video_key}"

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        try:
            ds = self.dataset
            cameras = self._cameras()
        except SourceError as exc:
            yield Skipped(exc.path or str(self.root), exc.reason)
            return
        if not cameras:
            yield Skipped(str(self.root), "the dataset has no video features (dtype 'video') to read")
            return
        wanted = set(self.options.episodes) if self.options.episodes is not None else None
        n = 0
        for ep in ds.episodes:
            if wanted is not None and ep.index not in wanted:
                continue
            if not ep.data_file.is_file():
                yield Skipped(
                    str(ep.data_file),
                    f"data parquet missing: the metadata lists {len(ds.episodes)} episodes, this one's file is not on disk",
                    episode=f"episode_{ep.index:06d}",
                )
                continue
            for cam in cameras:
                eid = self.episode_id(ep.index, cam)
                video = ep.videos[cam][0]
                if not video.is_file():
                    yield Skipped(str(video), "video file missing", episode=eid)
                    continue
                if self.options.max_episodes and n >= self.options.max_episodes:
                    return
                yield self.ref(f"{ep.index}:{cam}", video)
                n += 1

    def open_episode(self, ref: EpisodeRef) -> Episode:
        index_str, cam = ref.key.split(":", 1)
        ds = self.dataset
        eid = self.episode_id(int(index_str), cam)
        matches = [e for e in ds.episodes if e.index == int(index_str)]
        if not matches or cam not in ds.video_keys:
            raise SourceError("no such episode or video key in the metadata", path=str(self.root), episode=eid)
        meta = matches[0]
        rows = _episode_rows(meta, ds.version, eid)
        ts = rows["timestamp"].astype(np.float64)
        video, from_s, to_s = meta.videos[cam]
        if np.isfinite(to_s) and ts[-1] + from_s >= to_s + self.options.tolerance_s:
            raise SourceError(
                f"the last timestamp {ts[-1]:.6f} s lies past the episode's video span "
                f"[{from_s:.6f}, {to_s:.6f}) s",
                path=str(meta.data_file),
                episode=eid,
            )
        expected = from_s + ts
        tol = self.options.tolerance_s
        tasks = list(meta.tasks)
        return Episode(
            id=eid,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=cam,
            fps=ds.fps,
            timestamps=ts - ts[0],
            frames=lambda: decode_span(video, expected, span_end_s=to_s, tolerance_s=tol, episode=eid),
            path=str(video),
            language="; ".join(tasks) if tasks else None,
            actions=rows.get(ACTION_KEY),
            state=rows.get(STATE_KEY),
            source_indices=rows["frame_index"],
            extra={
                "episode_index": meta.index,
                "codebase_version": ds.version,
                "robot_type": ds.robot_type,
                "tasks": tasks,
                "from_timestamp": from_s,
                "data_file": str(meta.data_file),
            },
        )


SOURCE = LeRobotSource
