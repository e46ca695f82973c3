"""``droid``: the raw DROID release (``gs://gresearch/robotics/droid_raw``).

Layout::

    <root>/<LAB>/{success,failure}/<YYYY-MM-DD>/<Day_Mon_DD_HH:MM:SS_YYYY>/
        metadata_<uuid>.json          uuid, lab, current_task, trajectory_length, <cam>_cam_serial, ...
        trajectory.h5                 action/*, observation/robot_state/*, observation/timestamp/*
        recordings/MP4/<serial>.mp4   (+ <serial>-stereo.mp4, side by side; not read)
        recordings/MP4/<serial>_timestamps.json   (some releases) per-frame received times, ms

``<root>`` may also be one lab folder, or the release folder above the version
(``droid_raw/`` holding ``1.0.1/<LAB>/...``): a single version folder is read; several are an
error naming them. A trajectory folder without ``metadata_<uuid>.json`` is
incomplete (DROID's own validity marker) and is skipped. With ``success_only`` (default, as in the
official UniSkill code) only ``success/`` is read.

One episode per (trajectory, camera), id ``<LAB>/success/<date>/<time>/<camera>``. Cameras
``wrist``, ``ext1`` (default) and ``ext2`` map to MP4 files through the metadata's
``<camera>_cam_serial``. MP4 frame i is control step i (DROID's own reader seeks frame i for
step i). A video up to ``SHORT_VIDEO_TOLERANCE`` frames shorter or longer than the trajectory
(droid-dataset/droid#54: "MP4 seems to have one less frame than trajectory.h5") is truncated to
the shorter of the two, as the official loaders do (``trajectory_utils/misc.py``
``load_trajectory`` stops at the first frame it cannot read); ``extra.truncated`` records both
counts and ``extra.notices`` carries ``"truncated"``, which the build counts per source. A larger
mismatch is a SourceError with both counts.

``<serial>.mp4`` may itself be side-by-side stereo (DROID's ``MP4Reader`` splits every frame at
``width // 2`` into ``_left`` / ``_right``; rerun's DROID example splits at 1280 px): a frame
wider than ``STEREO_ASPECT`` x its height is taken as stereo and its left view is emitted
(``extra.stereo = "left"``).

``<serial>_timestamps.json``, where present, is DROID's per-frame received time (``MP4Reader``
compares it with ``observation/timestamp/cameras/<serial>_frame_received`` and stops at the first
disagreement). Here it is checked the same way and disagreements are reported, not dropped:
``extra.timestamps_json`` has the counts, ``extra.notices`` gets ``"timestamps_json_disagree"``.

Timing: 15 Hz control. The MP4s were written with the ZED's nominal 60 fps, so their container
timestamps are not real time; timestamps come from ``trajectory.h5`` instead:
``observation/timestamp/cameras/<serial>_estimated_capture`` (ms), else
``observation/timestamp/control/step_start`` (ms), else step / 15. ``extra.timestamp_source`` says
which.

Actions and state: the columns named by ``action_keys`` / ``state_keys`` (1-D datasets become one
column), by default absolute end-effector pose + gripper: actions
``action/cartesian_position`` (6) + ``action/gripper_position`` (1); state
``observation/robot_state/cartesian_position`` (6) + ``.../gripper_position`` (1).

Language: ``annotations`` (DROID's language-annotation JSON, uuid -> {language_instruction1, 2,
3}; a relative path is taken from the dataset root) gives the first non-empty instruction, all of
them in ``extra.language_instructions``; else the metadata's ``current_task``.
"""

from __future__ import annotations

import json
import itertools
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions, require
from uniskill_data.video import decode_frames

FPS = 15.0
CAMERAS = ("wrist", "ext1", "ext2")
OUTCOMES = ("success", "failure")
# droid#54: videos one frame short of trajectory.h5 are common; allow a little slack either way.
SHORT_VIDEO_TOLERANCE = 2
# A ZED view is 16:9 (1280x720); side by side it is 32:9. Anything wider than 3:1 is stereo.
STEREO_ASPECT = 3.0
VERSION_DIR = re.compile(r"^\d+(\.\d+)+$")  # droid_raw/1.0.1/


class DroidOptions(SourceOptions):
    kind: str = "droid"
    default_embodiment = "franka"  # every droid dataset; `embodiment:` overrides
    camera_pattern = r"wrist|ext1|ext2"
    camera_help = "wrist, ext1, ext2"
    success_only: bool = Field(default=True, description="Read only <LAB>/success/ (as the official code does).")
    annotations: str | None = Field(
        default=None, description="DROID language annotations JSON (uuid -> language_instruction1..3)."
    )
    action_keys: list[str] = Field(
        default=["action/cartesian_position", "action/gripper_position"],
        min_length=1,
        description="trajectory.h5 datasets concatenated (in order) into Episode.actions.",
    )
    state_keys: list[str] = Field(
        default=["observation/robot_state/cartesian_position", "observation/robot_state/gripper_position"],
        min_length=1,
        description="trajectory.h5 datasets concatenated (in order) into Episode.state.",
    )


class DroidSource(Source):
    kind = "droid"
    Options = DroidOptions

    def __init__(self, options: DroidOptions, source_index: int = 0):
        super().__init__(options, source_index)
        self._annotations: dict | None = None

    @property
    def cameras(self) -> list[str]:
        return self.options.cameras or ["ext1"]

    # -- listing -------------------------------------------------------------------------------
    @staticmethod
    def _labs_in(root: Path) -> list[Path]:
        if any((root / o).is_dir() for o in OUTCOMES):
            return [root]  # the root is one lab
        return sorted(p for p in root.iterdir() if p.is_dir() and any((p / o).is_dir() for o in OUTCOMES))

    def _data_root(self) -> Path:
        """The folder holding the labs: the root, or its one release-version folder (``1.0.1``)."""
        if self._labs_in(self.root):
            return self.root
        versions = sorted(p for p in self.root.iterdir() if p.is_dir() and VERSION_DIR.match(p.name) and self._labs_in(p))
        if len(versions) > 1:
            names = ", ".join(p.name for p in versions)
            raise SourceError(f"several DROID release versions ({names}): point `path` at one of them", path=str(self.root))
        return versions[0] if versions else self.root

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        if not self.root.is_dir():
            yield Skipped(str(self.root), "DROID root does not exist or is not a directory")
            return
        try:
            root = self._data_root()
        except SourceError as exc:
            yield Skipped(exc.path or str(self.root), exc.reason)
            return
        labs = self._labs_in(root)
        if not labs:
            yield Skipped(
                str(self.root),
                "no <LAB>/success or <LAB>/failure folders under the root (point `path` at droid_raw/<version>/, "
                "e.g. droid_raw/1.0.1, or at one lab folder)",
            )
            return
        outcomes = OUTCOMES[:1] if self.options.success_only else OUTCOMES
        base = root.parent if labs == [root] else root
        n = 0
        for lab in labs:
            for outcome in outcomes:
                top = lab / outcome
                if not top.is_dir():
                    continue
                for date in sorted(p for p in top.iterdir() if p.is_dir()):
                    for traj in sorted(p for p in date.iterdir() if p.is_dir()):
                        rel = traj.relative_to(base).as_posix()
                        if not any(traj.glob("metadata_*.json")):
                            yield Skipped(str(traj), "no metadata_<uuid>.json: an incomplete trajectory", rel)
                            continue
                        for cam in self.cameras:
                            if self.options.max_episodes and n >= self.options.max_episodes:
                                return
                            yield self.ref(f"{rel}/{cam}", traj)
                            n += 1

    # -- opening -------------------------------------------------------------------------------
    def _metadata(self, traj: Path, episode: str) -> tuple[Path, dict]:
        found = sorted(traj.glob("metadata_*.json"))
        if len(found) != 1:
            raise SourceError(f"expected one metadata_<uuid>.json, found {len(found)}", path=str(traj), episode=episode)
        try:
            meta = json.loads(found[0].read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SourceError(f"unreadable metadata JSON: {exc}", path=str(found[0]), episode=episode) from None
        if not isinstance(meta, dict):
            raise SourceError("metadata is not a JSON object", path=str(found[0]), episode=episode)
        return found[0], meta

    def _language(self, uuid: str | None, meta: dict) -> tuple[str | None, list[str]]:
        if self.options.annotations:
            if self._annotations is None:
                path = Path(self.options.annotations).expanduser()
                path = path if path.is_absolute() else self.root / path
                try:
                    self._annotations = json.loads(path.read_text())
                except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise SourceError(f"unreadable annotations JSON (`annotations`): {exc}", path=str(path)) from None
            entry = self._annotations.get(uuid) or {}
            instructions = [entry[k] for k in sorted(entry) if k.startswith("language_instruction") and entry[k]]
            if instructions:
                return instructions[0], instructions
        task = meta.get("current_task")
        return (task or None), []

    def open_episode(self, ref: EpisodeRef) -> Episode:
        traj = Path(ref.path)
        camera = ref.key.rsplit("/", 1)[1]
        meta_path, meta = self._metadata(traj, ref.key)
        serial_key = f"{camera}_cam_serial"
        serial = meta.get(serial_key)
        if not serial:
            raise SourceError(f"metadata has no `{serial_key}`", path=str(meta_path), episode=ref.key)
        serial = str(serial)
        mp4 = traj / "recordings" / "MP4" / f"{serial}.mp4"
        if not mp4.is_file():
            raise SourceError(f"{camera} video (serial {serial}) missing", path=str(mp4), episode=ref.key)

        steps, timestamps, ts_source, actions, state = self._read_trajectory(traj / "trajectory.h5", serial, ref.key)
        declared = meta.get("trajectory_length")
        if declared is not None and int(declared) != steps:
            raise SourceError(
                f"metadata trajectory_length is {declared} but trajectory.h5 has {steps} steps",
                path=str(meta_path), episode=ref.key,
            )
        frames_in_video, container_fps, (width, height) = _mp4_frame_count(mp4, ref.key)
        notices: list[str] = []
        extra_checks: dict = {}
        n = min(frames_in_video, steps)
        if frames_in_video != steps:
            if abs(frames_in_video - steps) > SHORT_VIDEO_TOLERANCE:
                raise SourceError(
                    f"video has {frames_in_video} frames but trajectory.h5 has {steps} steps (one frame per step "
                    f"expected; up to {SHORT_VIDEO_TOLERANCE} apart is truncated to the shorter)",
                    path=str(mp4), episode=ref.key,
                )
            notices.append("truncated")
            extra_checks["truncated"] = {"video_frames": frames_in_video, "trajectory_steps": steps, "kept": n}
            timestamps, actions, state = timestamps[:n], actions[:n], state[:n]
        stereo = width > STEREO_ASPECT * height
        if stereo:
            extra_checks["stereo"] = "left"
        stamps_json = mp4.with_name(f"{serial}_timestamps.json")
        check = None
        if stamps_json.is_file():  # the HDF5 is opened again only for releases that have the json
            received = self._frame_received(traj / "trajectory.h5", serial, n, ref.key)
            check = _check_timestamps_json(stamps_json, received, n, ref.key)
        if check is not None:
            extra_checks["timestamps_json"] = check
            if check["disagree"]:
                notices.append("timestamps_json_disagree")
        uuid = meta.get("uuid")
        language, instructions = self._language(uuid, meta)
        parts = ref.key.split("/")
        extra = {
            "uuid": uuid,
            "lab": meta.get("lab"),
            "outcome": parts[-4] if len(parts) >= 4 else None,
            "success": meta.get("success"),
            "current_task": meta.get("current_task"),
            "serial": serial,
            "scene_id": meta.get("scene_id"),
            "building": meta.get("building"),
            "timestamp_source": ts_source,
            "container_fps": container_fps,
            # The stored frame size, so frames.max_pixels is checked before any decoding.
            "width": width,
            "height": height,
            "action_keys": list(self.options.action_keys),
            "state_keys": list(self.options.state_keys),
        }
        if instructions:
            extra["language_instructions"] = instructions
        extra.update(extra_checks)
        if notices:
            extra["notices"] = notices
        return Episode(
            id=ref.key,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=camera,
            fps=FPS,
            timestamps=timestamps,
            frames=lambda: _frames(decode_frames(mp4, episode=ref.key, left_half=stereo), n),
            # A stereo file's left view is scaled in the decoder too: the whole frame to twice the
            # planned width, then cut on the seam (video.RGBFrames).
            scaled_frames=lambda plan: _frames(decode_frames(mp4, episode=ref.key, resize_to=plan, left_half=stereo), n),
            path=str(mp4),
            language=language,
            actions=actions,
            state=state,
            extra=extra,
        )

    def _read_trajectory(self, path: Path, serial: str, episode: str):
        h5py = require("h5py", "droid")
        if not path.is_file():
            raise SourceError("trajectory.h5 missing", path=str(path), episode=episode)
        try:
            f = h5py.File(path, "r")
        except OSError as exc:
            raise SourceError(f"not a readable HDF5 file (truncated?): {exc}", path=str(path), episode=episode) from None
        try:
            with f:
                actions = _columns(f, self.options.action_keys, path, episode)
                state = _columns(f, self.options.state_keys, path, episode)
                steps = len(actions)
                if len(state) != steps:
                    raise SourceError(f"state has {len(state)} rows but actions {steps}", path=str(path), episode=episode)
                timestamps, source = None, "nominal"
                for key, name in (
                    (f"observation/timestamp/cameras/{serial}_estimated_capture", "camera_estimated_capture"),
                    ("observation/timestamp/control/step_start", "control_step_start"),
                ):
                    if key in f:
                        ms = np.asarray(_read(f, key, path, episode), dtype=np.float64).reshape(-1)
                        if len(ms) != steps:
                            raise SourceError(
                                f"{key} has {len(ms)} entries but the trajectory has {steps} steps",
                                path=str(path), episode=episode,
                            )
                        if np.all(np.isfinite(ms)) and np.all(np.diff(ms) > 0):  # else the next clock
                            timestamps, source = (ms - ms[0]) / 1000.0, name
                            break
                if timestamps is None:
                    timestamps = np.arange(steps) / FPS
                return steps, timestamps, source, actions, state
        except (OSError, RuntimeError) as exc:  # chunks past a truncation point; a corrupt B-tree (RuntimeError)
            raise SourceError(f"HDF5 read failed (truncated?): {exc}", path=str(path), episode=episode) from None


    def _frame_received(self, path: Path, serial: str, n: int, episode: str) -> np.ndarray | None:
        """``<serial>_frame_received`` (ms), what DROID's MP4Reader compares its json with."""
        h5py = require("h5py", "droid")
        try:
            with h5py.File(path, "r") as f:
                key = f"observation/timestamp/cameras/{serial}_frame_received"
                return np.asarray(f[key][()]).reshape(-1)[:n] if key in f else None
        except OSError as exc:
            raise SourceError(f"HDF5 read failed (truncated?): {exc}", path=str(path), episode=episode) from None


def _frames(frames: Iterator[np.ndarray], n: int) -> Iterator[np.ndarray]:
    """The first ``n`` frames (a truncated episode stops early)."""
    return itertools.islice(frames, n)


def _check_timestamps_json(path: Path, received: np.ndarray | None, n: int, episode: str) -> dict | None:
    """Compare ``<serial>_timestamps.json`` with the trajectory's frame_received, frame by frame."""
    if not path.is_file():
        return None
    try:
        stamps = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SourceError(f"unreadable timestamps JSON: {exc}", path=str(path), episode=episode) from None
    if not isinstance(stamps, list) or not all(isinstance(t, int | float) for t in stamps):
        raise SourceError("timestamps JSON is not a list of numbers", path=str(path), episode=episode)
    out = {"file": path.name, "entries": len(stamps), "compared": 0, "disagree": 0, "first_disagreement": None}
    if received is None:
        return out
    m = min(len(stamps), len(received), n)
    bad = np.flatnonzero(np.asarray(stamps[:m], dtype=np.float64) != received[:m].astype(np.float64))
    out.update(compared=int(m), disagree=int(len(bad)), first_disagreement=int(bad[0]) if len(bad) else None)
    return out


def _read(f, key: str, path: Path, episode: str) -> np.ndarray:
    if key not in f:
        raise SourceError(f"trajectory.h5 has no `{key}`", path=str(path), episode=episode)
    return f[key][()]


def _columns(f, keys: list[str], path: Path, episode: str) -> np.ndarray:
    cols = []
    for key in keys:
        arr = np.asarray(_read(f, key, path, episode))
        cols.append(arr.reshape(len(arr), -1))
    lengths = {len(c) for c in cols}
    if len(lengths) != 1:
        sizes = ", ".join(f"{k}: {len(c)}" for k, c in zip(keys, cols))
        raise SourceError(f"datasets disagree on the number of steps ({sizes})", path=str(path), episode=episode)
    return np.concatenate(cols, axis=1).astype(np.float64, copy=False)


def _mp4_frame_count(path: Path, episode: str) -> tuple[int, float | None, tuple[int, int]]:
    """Frames in the video from the MP4 index (no decoding; a demux pass if the index lacks it),
    the container's rate and the frame size (width, height)."""
    import av

    from uniskill_data.video import probe_timestamps

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise SourceError("container has no video stream", path=str(path), episode=episode)
            stream = container.streams.video[0]
            rate = stream.average_rate or stream.guessed_rate
            n = stream.frames
            size = (stream.codec_context.width, stream.codec_context.height)
    except av.error.FFmpegError as exc:
        raise SourceError(f"not a readable video: {exc}", path=str(path), episode=episode) from None
    if not n:
        n = len(probe_timestamps(path, episode=episode).timestamps)
    return n, (float(rate) if rate else None), size


SOURCE = DroidSource
