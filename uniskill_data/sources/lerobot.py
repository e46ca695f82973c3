"""``lerobot``: a LeRobotDataset on disk, codebase v3.0 or v2.1, one episode per (episode, video key).

Layouts, as lerobot 0.6.1 writes (v3.0) and as the hub still holds (v2.1)::

    v3.0  meta/info.json  meta/episodes/chunk-000/file-000.parquet  meta/tasks.parquet
          data/chunk-000/file-000.parquet             many episodes per file
          videos/<video_key>/chunk-000/file-000.mp4   many episodes per file, each at
                                                      [from_timestamp, to_timestamp)
    v2.1  meta/info.json  meta/episodes.jsonl  meta/tasks.jsonl  meta/episodes_stats.jsonl
          data/chunk-000/episode_000029.parquet       one episode per file
          videos/chunk-000/<video_key>/episode_000029.mp4

v3.0 metadata (info, features, fps, tasks, each episode's data/video file indices and video span)
is read directly by default (``metadata: parquet``): ``meta/info.json`` with ``json`` and
``meta/episodes/chunk-*/file-*.parquet`` with pyarrow, the same files and columns lerobot's
``LeRobotDatasetMetadata`` loads (a test checks both give the same answer). Importing lerobot
costs about 16 s here (torch, torchvision, ``datasets``), which made listing a 2-episode dataset
and every no-op rebuild take that long; the direct read takes milliseconds and never imports it.
``metadata: lerobot`` goes through lerobot's own loader instead, from the local root, never from
the hub: the files lerobot would otherwise download when missing are checked first (a missing
one is reported as ``Skipped`` naming it), ``HF_HUB_OFFLINE=1`` is set before lerobot is imported
(lazily, once per process), and the download hook is disabled. lerobot 0.6.1 refuses v2.x, so
v2.0/v2.1 metadata (``info.json`` and the jsonl files) is always read directly.

Path templates: some published v3 datasets keep their videos under ``video/`` while
``info.json``'s ``video_path`` says ``videos/``. A file missing where the template puts it is
reported as skipped with the template used, and, when a sibling folder holds the same relative
path, which folder that is; the reader never switches folders on its own.

Either way each episode's rows come from its data parquet (pyarrow, predicate push-down on
``episode_index``, as lerobot itself reads them), and its frames are decoded by PyAV in one
sequential pass over its span of the video file (seek once, decode forward), not by
``LeRobotDataset.__getitem__``, which seeks and decodes per frame index.

An episode whose parquet or video file is absent (metadata that lists more episodes than the
files hold, as in a partial download) is reported as ``Skipped`` and the rest are read.

Timestamps are the parquet ``timestamp`` column, made relative to the episode's first frame;
while decoding, every video frame's time must match ``from_timestamp + timestamp`` within
``tolerance_s`` (lerobot's own default, 1e-4 s), otherwise SourceError names the episode.
Language is the episode's task(s); ``observation.state`` and ``action`` become state and actions.

Depth: a camera ``observation.images.<cam>`` whose dataset also has an ``image`` feature
``observation.depth.<cam>`` marked ``info.is_depth_map`` (what ``robosuite-demos --depth`` writes)
gets ``Episode.depth``: that column of the episode's parquet rows, in frame order (the rows are
sorted by ``frame_index`` like the video's frames), each 16-bit image decoded with cv2 and
scaled by ``info.depth_unit`` (``mm`` or ``m``) to metres. A stored 0 is "no value".
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.errors import MissingDependencyError, SourceError
from uniskill_data.sources._video_span import decode_span
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions
from uniskill_data.stages.limits import PixelLimited

STATE_KEY = "observation.state"
ACTION_KEY = "action"
DEPTH_PREFIX = "observation.depth."  # + the camera's last name part
_DEPTH_UNITS = {"mm": 1e-3, "m": 1.0}
log = logging.getLogger(__name__)


class LeRobotOptions(SourceOptions):
    kind: str = "lerobot"
    episodes: list[int] | None = Field(default=None, description="Episode indices to read; None = all.")
    tolerance_s: float = Field(
        default=1e-4, gt=0, description="Allowed gap between a video frame's time and the parquet timestamp."
    )
    metadata: Literal["parquet", "lerobot"] = Field(
        default="parquet",
        description="v3.0 metadata reader: parquet (info.json + meta/episodes parquet, no lerobot import) "
        "or lerobot (LeRobotDatasetMetadata).",
    )

    @classmethod
    def embodiment_from_dataset(cls, path: str | None) -> tuple[str | None, str]:
        """``robot_type`` from ``meta/info.json``: LeRobot datasets name their robot there."""
        info = Path(path or ".").expanduser() / "meta" / "info.json"
        try:
            robot = json.loads(info.read_text()).get("robot_type")
        except (OSError, ValueError, AttributeError):
            return None, f"no readable {info} to take robot_type from"
        if isinstance(robot, str) and robot.strip() and robot.strip().lower() not in ("unknown", "none", "null"):
            return robot.strip(), ""
        return None, f"{info} has no robot_type"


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
    video_path: str | None = None  # info.json's templates, quoted when a file is not where they say
    data_path: str | None = None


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


class _NotOnDisk(Exception):
    """Raised instead of lerobot's hub download, with the root that lacked a metadata file."""


# Not a PEP 440 version, so lerobot skips its hub lookup of the dataset's version tags (the first
# thing it does when a metadata file is missing); the revision is used for nothing else.
LOCAL_REVISION = "local-disk"


def _metadata_class():
    """lerobot's ``LeRobotDatasetMetadata``, subclassed so that it can never download: with
    ``revision=LOCAL_REVISION`` a missing file goes straight to ``_pull_from_repo``, which raises."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before huggingface_hub reads it, at import
    try:
        from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    except ImportError as exc:
        raise MissingDependencyError(
            f"reading a LeRobotDataset v3.0 needs lerobot's dataset extra ({exc}): pip install 'lerobot[dataset]'"
        ) from None

    class LocalMetadata(LeRobotDatasetMetadata):
        def _pull_from_repo(self, *args, **kwargs):  # lerobot's fallback for a missing file
            raise _NotOnDisk(str(self.root))

    return LocalMetadata


def _check_v3_files(root: Path, info: dict) -> None:
    """The files whose absence would send lerobot's loader to the hub, checked up front."""
    meta = root / "meta"
    if int(info.get("total_episodes", 0)) > 0 and not any((meta / "episodes").glob("*/*.parquet")):
        raise SourceError("no episode metadata (meta/episodes/chunk-*/file-*.parquet)", path=str(meta / "episodes"))
    if int(info.get("total_tasks", 0)) > 0 and not (meta / "tasks.parquet").is_file():
        raise SourceError("file not found", path=str(meta / "tasks.parquet"))


def _v3_needed_columns(video_keys: tuple[str, ...]) -> tuple[str, ...]:
    return ("episode_index", "length", "data/chunk_index", "data/file_index") + tuple(
        f"videos/{k}/{c}" for k in video_keys for c in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
    )


def _v3_episodes(root: Path, rows: list[dict], video_keys, data_path: str, video_path: str | None) -> tuple:
    """``_EpisodeMeta`` per row of the episodes table, sorted by episode index."""
    episodes = []
    for row in rows:
        data = data_path.format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        videos = {}
        for k in video_keys:
            rel = video_path.format(
                video_key=k, chunk_index=row[f"videos/{k}/chunk_index"], file_index=row[f"videos/{k}/file_index"]
            )
            videos[k] = (root / rel, float(row[f"videos/{k}/from_timestamp"]), float(row[f"videos/{k}/to_timestamp"]))
        episodes.append(
            _EpisodeMeta(int(row["episode_index"]), int(row["length"]), tuple(row.get("tasks") or ()), root / data, videos)
        )
    return tuple(sorted(episodes, key=lambda e: e.index))


def _load_v3_parquet(root: Path, info: dict) -> _Dataset:
    """v3.x from the files themselves: ``info.json`` (already read) and the episodes parquet files,
    the same sources ``LeRobotDatasetMetadata`` reads (``info.json``; ``meta/episodes/*/*.parquet``
    through ``datasets``), without importing lerobot."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    _check_v3_files(root, info)
    info_path = root / "meta" / "info.json"
    video_keys = tuple(k for k, ft in info["features"].items() if ft.get("dtype") == "video")
    video_path = info.get("video_path")
    if video_keys and not video_path:
        raise SourceError("features list video keys but info.json has no video_path", path=str(info_path))
    dataset = _Dataset(str(info["codebase_version"]), float(info["fps"]), info.get("robot_type"), video_keys, (),
                       video_path, info["data_path"])
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not files:
        return dataset
    needed = _v3_needed_columns(video_keys)
    tables = []
    for path in files:
        try:
            # ParquetFile, not pq.read_table: read_table goes through pyarrow.dataset, which imports
            # pandas (seconds), for a file this small.
            with pq.ParquetFile(path) as f:
                names = f.schema_arrow.names
                _require(dict.fromkeys(names), needed, path)
                tables.append(f.read(columns=[*needed, "tasks"] if "tasks" in names else list(needed)))
        except SourceError:
            raise
        except Exception as exc:  # truncated or foreign parquet
            raise SourceError(f"unreadable episodes parquet: {exc}", path=str(path)) from None
    try:
        rows = pa.concat_tables(tables, promote_options="default").to_pylist()
    except Exception as exc:
        raise SourceError(f"episode metadata files disagree on their columns: {exc}", path=str(root / "meta/episodes")) from None
    return replace(dataset, episodes=_v3_episodes(root, rows, video_keys, info["data_path"], video_path))


def _load_v3_lerobot(root: Path, info: dict) -> _Dataset:
    """Everything from lerobot's ``LeRobotDatasetMetadata``; ``info`` (read directly, for the
    version) only decides which files must exist first."""
    _check_v3_files(root, info)
    t0 = time.perf_counter()
    log.info("lerobot: importing lerobot to read %s (metadata: lerobot; takes seconds on first use)", root)
    cls = _metadata_class()
    try:
        meta = cls(repo_id=f"local/{root.name}", root=root, revision=LOCAL_REVISION)
    except _NotOnDisk:
        raise SourceError(
            "lerobot's loader found a metadata file missing (it would download it from the hub; this reader "
            "never does): check meta/info.json, meta/tasks.parquet and meta/episodes/",
            path=str(root / "meta"),
        ) from None
    except Exception as exc:  # lerobot, datasets and pyarrow raise many types for bad metadata
        raise SourceError(f"lerobot could not load the metadata: {type(exc).__name__}: {exc}", path=str(root / "meta")) from None
    log.info("lerobot: metadata of %s loaded in %.1f s", root, time.perf_counter() - t0)
    video_keys = tuple(meta.video_keys)
    if video_keys and not meta.video_path:
        raise SourceError("features list video keys but info.json has no video_path", path=str(root / "meta/info.json"))
    dataset = _Dataset(str(meta.info.codebase_version), float(meta.fps), meta.robot_type, video_keys, (),
                       meta.video_path, meta.data_path)
    if meta.episodes is None:  # total_episodes == 0
        return dataset
    where = root / "meta" / "episodes"
    needed = _v3_needed_columns(video_keys)
    _require(dict.fromkeys(meta.episodes.column_names), needed, where)
    columns = [*needed, "tasks"] if "tasks" in meta.episodes.column_names else list(needed)
    rows = meta.episodes.select_columns(columns).to_list()
    return replace(dataset, episodes=_v3_episodes(root, rows, video_keys, meta.data_path, meta.video_path))


def _load_v2(root: Path, info: dict) -> _Dataset:
    """v2.0/v2.1, which lerobot 0.6.1 refuses: ``info.json`` and ``meta/episodes.jsonl``."""
    info_path = root / "meta" / "info.json"
    video_keys = tuple(k for k, ft in info["features"].items() if ft.get("dtype") == "video")
    if video_keys and not info.get("video_path"):
        raise SourceError("features list video keys but info.json has no video_path", path=str(info_path))
    path = root / "meta" / "episodes.jsonl"
    chunks_size = int(info.get("chunks_size", 1000))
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
    return _Dataset(
        version=str(info["codebase_version"]),
        fps=float(info["fps"]),
        robot_type=info.get("robot_type"),
        video_keys=video_keys,
        episodes=tuple(sorted(episodes, key=lambda e: e.index)),
        video_path=info.get("video_path"),
        data_path=info["data_path"],
    )


def _read_metadata(root: Path, reader: str = "parquet") -> _Dataset:
    info_path = root / "meta" / "info.json"
    info = _read_json(info_path)
    _require(info, ("codebase_version", "fps", "features", "data_path"), info_path)
    version = str(info["codebase_version"])
    if version.startswith("v3."):
        return _load_v3_lerobot(root, info) if reader == "lerobot" else _load_v3_parquet(root, info)
    if version in ("v2.0", "v2.1"):
        return _load_v2(root, info)
    raise SourceError(f"unsupported codebase_version {version!r} (reads v2.0, v2.1 and v3.x)", path=str(info_path))


# Loaded metadata, per process, keyed on the root and the size and mtime of every file under meta/:
# a pipeline that lists one dataset twice (two cameras, two embodiment names) or rebuilds its
# sources loads it once, and any change to the metadata on disk is a new key.
_LOADED: OrderedDict[tuple, _Dataset] = OrderedDict()
_LOADED_MAX = 8


def _metadata_signature(root: Path) -> tuple:
    files = sorted(p for p in (root / "meta").rglob("*") if p.is_file())
    stats = [(p.relative_to(root).as_posix(), p.stat()) for p in files]
    return (str(root.resolve()), *((name, st.st_size, st.st_mtime_ns) for name, st in stats))


def load_dataset(root: Path, reader: str = "parquet") -> _Dataset:
    """The dataset's metadata: version, fps, video keys and every episode's files.

    ``info.json`` is read first, directly, for its codebase version: v3.x goes to the parquet
    reader (or lerobot's loader, ``reader="lerobot"``), v2.x to the jsonl reader."""
    key = (reader, *_metadata_signature(root))
    dataset = _LOADED.pop(key, None)
    if dataset is None:
        t0 = time.perf_counter()
        dataset = _read_metadata(root, reader)
        log.info("lerobot: %s: %s, %d episodes listed in the metadata (%.2f s)",
                 root, dataset.version, len(dataset.episodes), time.perf_counter() - t0)
    _LOADED[key] = dataset
    while len(_LOADED) > _LOADED_MAX:
        _LOADED.popitem(last=False)
    return dataset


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
    out = {k: v[order] for k, v in rows.items()}
    for arr in out.values():  # shared by the episode's cameras: an in-place edit would leak across them
        arr.setflags(write=False)
    return out


class LeRobotSource(Source):
    """Every episode of a LeRobotDataset (v3.0 or v2.1), once per selected video key.

    ``cameras`` names video keys, in full (``observation.images.cam_high``) or by their last part
    (``cam_high``); the default is every video key. ``episodes`` picks episode indices.
    """

    kind = "lerobot"
    Options = LeRobotOptions

    # Each camera of an episode is its own Episode, opened one after the other in listing order:
    # the episode's parquet rows are kept for the next camera instead of being read again.
    _ROWS_KEPT = 2

    def __init__(self, options: SourceOptions, source_index: int = 0):
        super().__init__(options, source_index)
        self._rows: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()

    @cached_property
    def dataset(self) -> _Dataset:
        return load_dataset(self.root, self.options.metadata)

    @cached_property
    def _by_index(self) -> dict[int, _EpisodeMeta]:
        return {e.index: e for e in self.dataset.episodes}

    def _episode_rows(self, meta: _EpisodeMeta, episode_id: str) -> dict[str, np.ndarray]:
        rows = self._rows.pop(meta.index, None)
        if rows is None:
            rows = _episode_rows(meta, self.dataset.version, episode_id)
        self._rows[meta.index] = rows
        while len(self._rows) > self._ROWS_KEPT:
            self._rows.popitem(last=False)
        return rows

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

    def check(self) -> Iterator[tuple[str, str]]:
        """``cameras`` against the video keys of ``meta/info.json``, read directly (no lerobot
        import): a camera the dataset lacks is a pipeline mistake, not a skipped input. Metadata
        that cannot be read is left to the listing to report."""
        yield from super().check()
        if self.options.cameras is None:
            return
        try:
            info = _read_json(self.root / "meta" / "info.json")
            keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
        except (SourceError, KeyError, AttributeError, TypeError):
            return
        for cam in self.options.cameras:
            if sum(k == cam or k.rsplit(".", 1)[-1] == cam for k in keys) != 1:
                yield "cameras", f"camera {cam!r} is not one video key of this dataset (video keys: {', '.join(keys) or 'none'})"

    @cached_property
    def _features(self) -> dict:
        try:
            return dict(_read_json(self.root / "meta" / "info.json").get("features") or {})
        except (SourceError, AttributeError):
            return {}

    def depth_key(self, video_key: str) -> str | None:
        """The depth feature recorded with a camera (``observation.depth.<cam>``), if any."""
        key = DEPTH_PREFIX + video_key.rsplit(".", 1)[-1]
        ft = self._features.get(key) or {}
        return key if ft.get("dtype") == "image" and (ft.get("info") or {}).get("is_depth_map") else None

    def has_depth(self) -> tuple[bool, str]:
        """Whether every selected camera has a recorded depth feature; else what is missing."""
        keys = [k for k, ft in self._features.items() if ft.get("dtype") == "video"]
        wanted = [k for k in keys if self.options.cameras is None
                  or any(k == c or k.rsplit(".", 1)[-1] == c for c in self.options.cameras)]
        lacking = [k for k in wanted if self.depth_key(k) is None]
        if not wanted or lacking:
            return False, (f"{self.root / 'meta' / 'info.json'} has no depth feature "
                           f"({', '.join(DEPTH_PREFIX + k.rsplit('.', 1)[-1] for k in lacking or ['<camera>'])}, "
                           "an image feature with info.is_depth_map) for camera(s) "
                           f"{', '.join(lacking) or 'none'}; record it with `robosuite-demos --depth`")
        return True, ""

    def _depth_maps(self, meta: _EpisodeMeta, key: str, eid: str) -> Iterator[np.ndarray]:
        """The episode's depth images, in frame order, as float32 metres."""
        import cv2
        import pyarrow.parquet as pq

        unit = (self._features[key].get("info") or {}).get("depth_unit", "mm")
        if unit not in _DEPTH_UNITS:
            raise SourceError(f"{key}: depth_unit {unit!r} is not one of {sorted(_DEPTH_UNITS)}",
                              path=str(self.root / "meta" / "info.json"), episode=eid)
        filters = [("episode_index", "=", meta.index)] if self.dataset.version.startswith("v3.") else None
        try:
            table = pq.read_table(meta.data_file, columns=["frame_index", key], filters=filters)
        except Exception as exc:
            raise SourceError(f"cannot read {key}: {exc}", path=str(meta.data_file), episode=eid) from None
        order = np.argsort(table.column("frame_index").to_numpy(), kind="stable")
        cells = table.column(key).to_pylist()
        scale = np.float32(_DEPTH_UNITS[unit])
        for n, i in enumerate(order):
            blob = (cells[i] or {}).get("bytes")
            arr = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED) if blob else None
            if arr is None or arr.dtype not in (np.uint16, np.float32) or arr.squeeze().ndim != 2:
                got = "no image" if arr is None else f"{arr.dtype} {arr.shape}"
                raise SourceError(f"{key} of frame {n} is not a single-channel 16-bit or float depth image ({got})",
                                  path=str(meta.data_file), episode=eid)
            yield arr.squeeze().astype(np.float32) * scale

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
        hints: dict[str, str] = {}  # per template: where the files are instead (computed once)
        for ep in ds.episodes:
            if wanted is not None and ep.index not in wanted:
                continue
            if not ep.data_file.is_file():
                hint = self._template_hint(hints, "data_path", ds.data_path, ep.data_file)
                yield Skipped(
                    str(ep.data_file),
                    f"data parquet missing: the metadata lists {len(ds.episodes)} episodes, this one's file is not on "
                    f"disk{hint}",
                    episode=f"episode_{ep.index:06d}",
                )
                continue
            for cam in cameras:
                eid = self.episode_id(ep.index, cam)
                video = ep.videos[cam][0]
                if not video.is_file():
                    hint = self._template_hint(hints, "video_path", ds.video_path, video)
                    yield Skipped(str(video), f"video file missing{hint}", episode=eid)
                    continue
                if self.options.max_episodes and n >= self.options.max_episodes:
                    return
                yield self.ref(f"{ep.index}:{cam}", video)
                n += 1

    def _template_hint(self, hints: dict[str, str], name: str, template: str | None, missing: Path) -> str:
        """Which info.json template put the file there, and a sibling folder that has it instead.
        Said, never followed: a wrong template is the dataset's to fix."""
        if name in hints:
            return hints[name]
        rel = missing.relative_to(self.root)
        hint = f" (info.json {name} is {template!r})" if template else ""
        if len(rel.parts) > 1:
            top, rest = rel.parts[0], Path(*rel.parts[1:])
            siblings = sorted(p.name for p in self.root.iterdir()
                              if p.is_dir() and p.name != top and (p / rest).is_file())
            if siblings:
                hint = (f" (info.json {name} is {template!r}, which puts it under {top}/; the sibling folder "
                        f"{siblings[0]}/ has {Path(siblings[0], rest).as_posix()}: fix {name} in meta/info.json "
                        "or rename the folder)")
        hints[name] = hint
        return hint

    def open_episode(self, ref: EpisodeRef) -> Episode:
        index_str, cam = ref.key.split(":", 1)
        ds = self.dataset
        eid = self.episode_id(int(index_str), cam)
        meta = self._by_index.get(int(index_str))
        if meta is None or cam not in ds.video_keys:
            raise SourceError("no such episode or video key in the metadata", path=str(self.root), episode=eid)
        rows = self._episode_rows(meta, eid)
        ts = rows["timestamp"].astype(np.float64)
        if not len(ts):  # a zero-frame episode: refused before ts[-1] below
            raise SourceError("the episode has no frames (no rows in its data parquet)", path=str(meta.data_file), episode=eid)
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
        frames = PixelLimited(lambda max_pixels: decode_span(video, expected, span_end_s=to_s, tolerance_s=tol,
                                                             episode=eid, max_pixels=max_pixels))
        depth_key = self.depth_key(cam)
        return Episode(
            id=eid,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=cam,
            fps=ds.fps,
            timestamps=ts - ts[0],
            frames=frames,
            scaled_frames=lambda plan: decode_span(video, expected, span_end_s=to_s, tolerance_s=tol, episode=eid,
                                                   max_pixels=frames.max_pixels, resize_to=plan),
            path=str(video),
            language="; ".join(tasks) if tasks else None,
            actions=rows.get(ACTION_KEY),
            state=rows.get(STATE_KEY),
            source_indices=rows["frame_index"],
            depth=(lambda: self._depth_maps(meta, depth_key, eid)) if depth_key else None,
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
