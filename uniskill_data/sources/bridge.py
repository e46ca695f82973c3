"""``bridge``: BridgeData V2 raw release (WidowX 250, 5 Hz).

Layout (the collection folders above ``raw/`` vary; any depth is searched)::

    <root>/.../<YYYY-MM-DD_HH-MM-SS>/raw/traj_group<k>/traj<n>/
        images0/im_0.jpg ... im_<T-1>.jpg      (640x480 JPEG; images1, images2 ... other cameras)
        obs_dict.pkl       dict of per-step arrays: state (T, 7), full_state, qpos, time_stamp (T,) ...
        policy_out.pkl     T-1 dicts, each with `actions` (7,)
        agent_data.pkl     collection bookkeeping (not read)
        lang.txt           language instruction on the first line(s), then `confidence: ...`

``<YYYY-MM-DD_HH-MM-SS>`` is the collection date: data collected before 2021-07-23 has a one-step
camera latency, which the official converter (``bridgedata_raw_to_numpy.py``, ``process_dc``)
corrects by dropping the first observation and the last action. Frames here are kept as recorded
and marked: ``extra.latency_shift`` is 1 for such data, 0 after it, None when the folder above
``raw/`` is not dated; ``extra.notices`` gets ``"latency_shift"`` so the build counts them.

One episode per (trajectory, camera), id ``<path of traj<n> relative to root>/<camera>``; default
camera ``images0``. The pickles come from the internet, so they are loaded with
``uniskill_data.safe_pickle`` (plain data only; a pickle naming any other global is refused and
nothing in it runs). ``agent_data.pkl`` is not needed and is not opened.

Timestamps: ``obs_dict['time_stamp']`` (seconds, wall clock) relative to the first frame, when it
has one strictly increasing entry per image; otherwise frame index / 5 Hz
(``extra.timestamp_source`` says which). A ``time_stamp`` of the wrong length is an error.

Actions: action t is the command sent after image t, so there are T-1 of them; the last frame
gets a row of NaN (no action was taken after it) rather than a repeated or invented command.
State: ``obs_dict[state_key]``. The default ``auto`` reads ``full_state`` when present, as the
official converter does (``process_state``), else the older 5-D ``state``; ``extra.state_key``
says which was used. Language: the first line of ``lang.txt``; every line containing a
``confidence:`` annotation is dropped, wherever in the line it stands.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.image_files import ImageFiles
from uniskill_data.errors import SourceError
from uniskill_data.safe_pickle import load_data_pickle
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions

FPS = 5.0
CAMERA = re.compile(r"^images\d+$")
GROUP = re.compile(r"^traj_group\d+$")
TRAJ = re.compile(r"^traj\d+$")
IMAGE = re.compile(r"^im_(\d+)\.jpg$")
CONFIDENCE = re.compile(r"confidence\s*:", re.IGNORECASE)
LATENCY_FIXED = datetime(2021, 7, 23)  # bridgedata_raw_to_numpy.py: "Data collected prior to 7-23 has a delay of 1"
STATE_KEYS_AUTO = ("full_state", "state")


class BridgeOptions(SourceOptions):
    kind: str = "bridge"
    default_embodiment = "widowx"  # every bridge dataset; `embodiment:` overrides
    camera_pattern = r"images\d+"
    camera_help = "images0, images1, ..."
    state_key: str | None = Field(
        default="auto",
        description="obs_dict.pkl key for Episode.state; auto = full_state if present, else state; None = no state.",
    )


def _natural(rel: str) -> list:
    """Sort key that puts traj2 before traj10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", rel)]


class BridgeSource(Source):
    kind = "bridge"
    Options = BridgeOptions

    @property
    def cameras(self) -> list[str]:
        return self.options.cameras or ["images0"]

    def _trajectories(self) -> list[Path]:
        """Every raw/traj_group*/traj* folder, without walking into image folders."""
        found = []
        if TRAJ.match(self.root.name) and GROUP.match(self.root.parent.name):
            return [self.root]
        for dirpath, dirnames, _ in os.walk(self.root):
            if GROUP.match(os.path.basename(dirpath)):
                found += [Path(dirpath) / d for d in dirnames if TRAJ.match(d)]
                dirnames[:] = []
            else:
                dirnames[:] = [d for d in dirnames if not CAMERA.match(d) and not d.startswith("depth_images")]
        return sorted(found, key=lambda p: _natural(p.relative_to(self.root).as_posix()))

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        if not self.root.is_dir():
            yield Skipped(str(self.root), "BridgeData root does not exist or is not a directory")
            return
        trajs = self._trajectories()
        if not trajs:
            yield Skipped(str(self.root), "no raw/traj_group*/traj* folders under the root")
            return
        n = 0
        for traj in trajs:
            rel = traj.relative_to(self.root).as_posix() if traj != self.root else traj.name
            for cam in self.cameras:
                if self.options.max_episodes and n >= self.options.max_episodes:
                    return
                yield self.ref(f"{rel}/{cam}", traj)
                n += 1

    def open_episode(self, ref: EpisodeRef) -> Episode:
        traj = Path(ref.path)
        camera = ref.key.rsplit("/", 1)[1]
        images = traj / camera
        try:
            names = os.listdir(images)
        except OSError:
            raise SourceError(f"camera folder {camera}/ missing", path=str(images), episode=ref.key) from None
        indices = sorted(int(m.group(1)) for m in map(IMAGE.match, names) if m)
        if not indices:
            raise SourceError("no im_<t>.jpg frames", path=str(images), episode=ref.key)
        steps = len(indices)
        if indices != list(range(steps)):
            gap = next(i for i, v in enumerate(indices) if v != i)
            raise SourceError(f"frames are not contiguous: im_{gap}.jpg missing", path=str(images), episode=ref.key)

        obs_path = traj / "obs_dict.pkl"
        obs = load_data_pickle(obs_path, episode=ref.key)
        if not isinstance(obs, dict):
            raise SourceError(f"expected a dict, got {type(obs).__name__}", path=str(obs_path), episode=ref.key)
        timestamps, ts_source = np.arange(steps) / FPS, "nominal"
        if "time_stamp" in obs:
            ts = np.asarray(obs["time_stamp"], dtype=np.float64).reshape(-1)
            if len(ts) != steps:
                raise SourceError(f"time_stamp has {len(ts)} entries but {camera}/ has {steps} frames",
                                  path=str(obs_path), episode=ref.key)
            if np.all(np.isfinite(ts)) and np.all(np.diff(ts) > 0):  # else nominal, as documented
                timestamps, ts_source = ts - ts[0], "obs_dict.time_stamp"
        state = None
        state_key = self.options.state_key
        if state_key == "auto":
            state_key = next((k for k in STATE_KEYS_AUTO if k in obs), None)
        if state_key is not None and state_key in obs:
            state = np.asarray(obs[state_key], dtype=np.float64)
            state = state.reshape(len(state), -1)
            if len(state) != steps:
                raise SourceError(f"{state_key} has {len(state)} rows but {camera}/ has {steps} frames",
                                  path=str(obs_path), episode=ref.key)
        latency_shift = _latency_shift(traj)

        actions = _actions(traj / "policy_out.pkl", steps, ref.key)
        language, lang_lines = _language(traj / "lang.txt")
        files = [images / f"im_{i}.jpg" for i in range(steps)]
        key = ref.key
        return Episode(
            id=key,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=camera,
            fps=FPS,
            timestamps=timestamps,
            frames=ImageFiles(files, key),
            path=str(images),
            language=language,
            actions=actions,
            state=state,
            extra={"timestamp_source": ts_source, "language_lines": lang_lines,
                   "state_key": state_key if state is not None else None,
                   "last_action": "nan", "latency_shift": latency_shift,
                   **({"notices": ["latency_shift"]} if latency_shift else {})},
        )


def _latency_shift(traj: Path) -> int | None:
    """1 if the dated collection folder above ``raw/`` is before 2021-07-23, 0 after, None if undated."""
    dated = traj.parent.parent.parent  # <date>/raw/traj_group<k>/traj<n>
    try:
        when = datetime.strptime(dated.name, "%Y-%m-%d_%H-%M-%S")
    except ValueError:
        return None
    return int(when < LATENCY_FIXED)


def _actions(path: Path, steps: int, episode: str) -> np.ndarray:
    out = load_data_pickle(path, episode=episode)
    if not isinstance(out, list | tuple):
        raise SourceError(f"expected a list of per-step dicts, got {type(out).__name__}", path=str(path), episode=episode)
    if len(out) != steps - 1:
        raise SourceError(f"{len(out)} actions for {steps} frames (expected {steps - 1}: one per transition)",
                          path=str(path), episode=episode)
    rows = []
    for t, step in enumerate(out):
        act = step.get("actions") if isinstance(step, dict) else step
        if act is None:
            raise SourceError(f"step {t} has no `actions`", path=str(path), episode=episode)
        rows.append(np.asarray(act, dtype=np.float64).reshape(-1))
    if len({len(r) for r in rows}) > 1:
        raise SourceError("actions change dimension between steps", path=str(path), episode=episode)
    dim = len(rows[0]) if rows else 7
    acts = np.full((steps, dim), np.nan)
    if rows:
        acts[:-1] = np.stack(rows)
    return acts


def _language(path: Path) -> tuple[str | None, list[str]]:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines()]
    except FileNotFoundError:
        return None, []
    lines = [ln for ln in lines if ln and not CONFIDENCE.search(ln)]
    return (lines[0] if lines else None), lines


SOURCE = BridgeSource
