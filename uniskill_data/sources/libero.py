"""``libero``: LIBERO demonstration files as released (one HDF5 per task).

Layout::

    <root>/**/<TASK_NAME>_demo.hdf5
        data.attrs: problem_info (JSON with language_instruction), env_args (JSON), bddl_file_name,
                    macros_image_convention ("opengl"), ...
        data/demo_<i>/actions (T, 7), rewards (T,), dones (T,), states, robot_states
        data/demo_<i>/obs/agentview_rgb, eye_in_hand_rgb  (T, 128, 128, 3) uint8
        data/demo_<i>/obs/joint_states (T, 7), ee_states (T, 6), gripper_states (T, 2), ...

One episode per (demo, camera), id ``<file relative to root>/demo_<i>/<camera>``, demos in numeric
order (demo_2 before demo_10). Cameras ``agentview`` (default) and ``eye_in_hand``. 20 Hz;
timestamps are step / 20 (LIBERO stores no time).

Images: a MuJoCo offscreen render read with glReadPixels has its rows bottom-up, and that is its
only flip (robosuite's own opengl -> opencv conversion is ``im[::-1]``). LIBERO stores frames that
way (``macros_image_convention: opengl``), so they are emitted with their rows flipped, nothing
else; a file that says ``opencv`` is emitted as stored. ``orientation: rot180`` instead emits the
upright frame mirrored left-right, i.e. the stored OpenGL frame rotated 180 degrees: OpenVLA's
(and lerobot's LIBERO port's) convention, for users who must match data already made that way.
A 180-degree rotation is *not* upright: it puts the robot on the wrong side of the scene.

Frames are read straight from HDF5 in chunks of ``chunk_frames``, never a whole demo or file at a
time. Actions are ``actions``; state is the ``obs/<key>`` datasets of ``state_keys`` concatenated
(default end-effector pose + gripper: ``ee_states`` (6) + ``gripper_states`` (2)). Language is
``problem_info.language_instruction``.
"""

from __future__ import annotations

import json
import re
from collections import OrderedDict
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.errors import SourceError
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions, require

FPS = 20.0
CAMERAS = {"agentview": "obs/agentview_rgb", "eye_in_hand": "obs/eye_in_hand_rgb"}
DEMO = re.compile(r"^demo_(\d+)$")
SUFFIXES = (".hdf5", ".h5")


class LiberoOptions(SourceOptions):
    kind: str = "libero"
    default_embodiment = "franka"  # every libero dataset; `embodiment:` overrides
    camera_pattern = r"agentview|eye_in_hand"
    camera_help = "agentview, eye_in_hand"
    state_keys: list[str] = Field(
        default=["ee_states", "gripper_states"], min_length=1,
        description="obs/<key> datasets concatenated (in order) into Episode.state.",
    )
    chunk_frames: int = Field(default=64, ge=1, description="Frames read from HDF5 per read call.")
    orientation: Literal["upright", "rot180"] = Field(
        default="upright",
        description="upright: as the camera saw it (OpenGL rows flipped). rot180: upright mirrored "
        "left-right, OpenVLA's convention (the stored OpenGL frame rotated 180 degrees).",
    )


OPEN_FILES = 4


def _open(path: Path, episode: str | None = None):
    h5py = require("h5py", "libero")
    try:
        return h5py.File(path, "r")
    except OSError as exc:
        raise SourceError(f"not a readable HDF5 file (truncated?): {exc}", path=str(path), episode=episode) from None


def _attr_text(attrs: dict, key: str):
    value = attrs.get(key)
    return value.decode() if isinstance(value, bytes) else value


class LiberoSource(Source):
    kind = "libero"
    Options = LiberoOptions

    def __init__(self, options: LiberoOptions, source_index: int = 0):
        super().__init__(options, source_index)
        self._tasks: dict[str, dict] = {}
        # A task file holds ~50 demos read one after another: keep the last few files open
        # rather than reopening the HDF5 for every demo and again for its frames.
        self._handles: OrderedDict[str, object] = OrderedDict()

    def _file(self, path: Path, episode: str | None = None):
        key = str(path)
        f = self._handles.get(key)
        if f is None or not f.id.valid:
            f = _open(path, episode)
            self._handles[key] = f
            while len(self._handles) > OPEN_FILES:
                self._handles.popitem(last=False)[1].close()
        self._handles.move_to_end(key)
        return f

    @property
    def cameras(self) -> list[str]:
        return self.options.cameras or ["agentview"]

    def _files(self) -> list[Path]:
        if self.root.is_file():
            return [self.root]
        return sorted(p for p in self.root.rglob("*") if p.suffix in SUFFIXES and p.is_file())

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        if not self.root.exists():
            yield Skipped(str(self.root), "LIBERO path does not exist")
            return
        files = self._files()
        if not files:
            yield Skipped(str(self.root), "no .hdf5 files under this directory")
            return
        n = 0
        for path in files:
            rel = path.name if path == self.root else path.relative_to(self.root).as_posix()
            try:
                with _open(path) as f:
                    if "data" not in f:
                        yield Skipped(str(path), "no `data` group: not a LIBERO/robomimic demo file")
                        continue
                    demos = sorted((k for k in f["data"] if DEMO.match(k)), key=lambda k: int(DEMO.match(k).group(1)))
            except SourceError as exc:
                yield Skipped(str(path), exc.reason)
                continue
            if not demos:
                yield Skipped(str(path), "`data` holds no demo_<i> groups")
            for demo in demos:
                for cam in self.cameras:
                    if self.options.max_episodes and n >= self.options.max_episodes:
                        return
                    yield self.ref(f"{rel}/{demo}/{cam}", path)
                    n += 1

    def open_episode(self, ref: EpisodeRef) -> Episode:
        path = Path(ref.path)
        _, demo, camera = ref.key.rsplit("/", 2)
        image_key = CAMERAS[camera]
        f = self._file(path, ref.key)
        try:
            return self._episode(f, path, ref.key, demo, camera, image_key)
        except OSError as exc:
            raise SourceError(f"HDF5 read failed (truncated?): {exc}", path=str(path), episode=ref.key) from None

    def _task_info(self, f, path: Path, key: str) -> dict:
        """The task-level attrs of ``data`` (language, bddl, convention), parsed once per file."""
        cached = self._tasks.get(str(path))
        if cached is not None:
            return cached
        attrs = dict(f["data"].attrs)  # one read of every attr; .get on h5py attrs is slow when absent
        problem = {}
        raw = _attr_text(attrs, "problem_info")
        if raw is not None:
            try:
                problem = json.loads(raw)
            except json.JSONDecodeError as exc:
                raise SourceError(f"data.attrs.problem_info is not JSON: {exc}", path=str(path), episode=key) from None
        try:
            env_args = json.loads(_attr_text(attrs, "env_args") or "{}")
        except json.JSONDecodeError:
            env_args = {}
        convention = _attr_text(attrs, "macros_image_convention") or "opengl"
        if convention not in ("opengl", "opencv"):
            raise SourceError(f"unknown macros_image_convention {convention!r} (expected opengl or opencv)",
                              path=str(path), episode=key)
        info = {
            "language": problem.get("language_instruction") or None,
            "problem_name": problem.get("problem_name"),
            "bddl_file_name": _attr_text(attrs, "bddl_file_name"),
            "env_name": env_args.get("env_name") or _attr_text(attrs, "env_name"),
            "image_convention": convention,
        }
        self._tasks[str(path)] = info
        return info

    def _episode(self, f, path: Path, key: str, demo: str, camera: str, image_key: str) -> Episode:
        group = f"data/{demo}"
        node = f.get(group)  # one lookup of the demo group; each path lookup from the root costs

        def need(name: str):
            found = node.get(name) if node is not None else None
            if found is None:
                raise SourceError(f"missing `{group}/{name}`", path=str(path), episode=key)
            return found

        images = need(image_key)
        if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
            raise SourceError(
                f"`{group}/{image_key}` is {images.dtype} {images.shape}; expected uint8 (T, H, W, 3) RGB",
                path=str(path), episode=key,
            )
        steps = images.shape[0]
        if not steps:  # before the reshapes below, which fail on empty arrays
            raise SourceError(f"`{group}/{image_key}` has no frames", path=str(path), episode=key)
        actions = np.asarray(need("actions")[()], dtype=np.float64)
        actions = actions.reshape(len(actions), -1)
        cols = []
        for name in self.options.state_keys:
            arr = np.asarray(need(f"obs/{name}")[()], dtype=np.float64)
            cols.append(arr.reshape(len(arr), -1))
        for name, arr in [("actions", actions)] + list(zip(self.options.state_keys, cols)):
            if len(arr) != steps:
                raise SourceError(f"`{name}` has {len(arr)} rows but `{image_key}` has {steps} frames",
                                  path=str(path), episode=key)
        state = np.concatenate(cols, axis=1)

        task = self._task_info(f, path, key)
        convention = task["image_convention"]
        dones = node.get("dones")
        dones = np.asarray(dones[()]) if dones is not None else None
        language = task["language"]
        extra = {
            "demo": demo,
            **{k: v for k, v in task.items() if k != "language"},
            "stored_rows_flipped": convention == "opengl",
            "orientation": self.options.orientation,
            "first_done": int(np.argmax(dones > 0)) if dones is not None and (dones > 0).any() else None,
        }
        dataset = f"{group}/{image_key}"
        chunk, flip = self.options.chunk_frames, _FLIPS[(convention, self.options.orientation)]
        return Episode(
            id=key,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=camera,
            fps=FPS,
            timestamps=np.arange(steps) / FPS,
            frames=lambda: _read_frames(self._file(path, key), path, dataset, steps, chunk, flip, key),
            path=str(path),
            language=language,
            actions=actions,
            state=state,
            extra=extra,
        )


# cv2.flip code per (stored convention, wanted orientation); None = emit as stored.
# OpenGL rows are bottom-up: flip rows (0) for upright, both axes (-1) for OpenVLA's rot180.
_FLIPS = {("opengl", "upright"): 0, ("opengl", "rot180"): -1, ("opencv", "upright"): None, ("opencv", "rot180"): 1}


def _read_frames(f, path: Path, dataset: str, steps: int, chunk: int, flip: int | None,
                 episode: str) -> Iterator[np.ndarray]:
    import cv2

    ds = f[dataset]
    shape = ds.shape[1:]
    for start in range(0, steps, chunk):
        try:
            block = ds[start : start + chunk]
            n = len(block)
        except OSError as exc:
            raise SourceError(f"reading frames {start}.. failed (truncated?): {exc}", path=str(path),
                              episode=episode) from None
        if flip is not None:
            # One in-place cv2 call over the stacked (n*H, W) image. Flipping its rows flips every
            # frame's rows and also reverses the frames' order, which the [::-1] view undoes;
            # flipping only columns (code 1) keeps the order.
            stacked = block.reshape(n * shape[0], *shape[1:])
            cv2.flip(stacked, flip, dst=stacked)
            if flip != 1:
                block = block[::-1]
        yield from block


SOURCE = LiberoSource
