"""``h2o``: H2O (two hands and objects, egocentric + 4 static cameras) as released.

Layout::

    <root>/subject<N>/<scene: h1 h2 k1 k2 o1 o2>/<seq>/cam<0..4>/rgb/000000.png   (1280x720 PNG)
    <root>/label_split/action_{train,val,test}.txt    (or action_labels/, or directly in <root>)

``subject<N>_ego`` folder names (as some archives unpack) are read too and named ``subject<N>``.
A subject archive unpacks with or without its ``subject<N>/`` folder, so ``<root>`` may also be
one ``subject<N>`` folder holding the scenes, or ``subject<N>/subject<N>/``; scene folders directly
under a root that is not named ``subject<N>`` cannot be attributed to a subject, and the listing
says which folder to point at.
One episode per (sequence, camera) by default, id ``subject1/h1/0/cam4``; ``cam4`` is the
egocentric head camera and the default. With ``segments: train|val|test`` the episodes are the
action segments of that split file instead (header ``id path action_label start_act end_act
start_frame end_frame``; ``start_act..end_act`` is an inclusive frame range), id
``subject1/h1/0/cam4/action<id>``, language = the action's name ("grab book"). The released
``action_test.txt`` withholds the label: six columns ``id path start_act end_act start_frame
end_frame``, read with no language (``extra.action_label`` None).

H2O stores no per-frame time: frames were captured at 30 fps, so timestamps are
``(frame index - first frame) / 30``; ``source_indices`` are the frame numbers in the sequence.
PNGs are decoded with OpenCV and converted BGR -> RGB.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from uniskill_data.episode import Episode
from uniskill_data.image_files import ImageFiles
from uniskill_data.errors import SourceError
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions

FPS = 30.0
CAMERAS = ("cam0", "cam1", "cam2", "cam3", "cam4")
SCENES = ("h1", "h2", "k1", "k2", "o1", "o2")
SEGMENT_HEADER = "id path action_label start_act end_act start_frame end_frame".split()
TEST_HEADER = [c for c in SEGMENT_HEADER if c != "action_label"]  # action_test.txt: labels withheld
LABEL_DIRS = ("action_labels",)  # where the release keeps the split files besides `labels_dir`
FRAME_NAME = re.compile(r"^(\d{6})\.png$")
SUBJECT_NAME = re.compile(r"^subject(\d+)(_ego)?$")
# H2O's 36 action classes (label 0 is background), as in the dataset's action_labels.
ACTION_NAMES = {
    0: "background", 1: "grab book", 2: "grab espresso", 3: "grab lotion", 4: "grab spray", 5: "grab milk",
    6: "grab cocoa", 7: "grab chips", 8: "grab cappuccino", 9: "place book", 10: "place espresso",
    11: "place lotion", 12: "place spray", 13: "place milk", 14: "place cocoa", 15: "place chips",
    16: "place cappuccino", 17: "open lotion", 18: "open milk", 19: "open chips", 20: "close lotion",
    21: "close milk", 22: "close chips", 23: "pour milk", 24: "take out espresso", 25: "take out cocoa",
    26: "take out chips", 27: "take out cappuccino", 28: "put in espresso", 29: "put in cocoa",
    30: "put in cappuccino", 31: "apply lotion", 32: "apply spray", 33: "read book", 34: "read espresso",
    35: "spray spray", 36: "squeeze lotion",
}


class H2OOptions(SourceOptions):
    kind: str = "h2o"
    default_embodiment = "human"  # every h2o dataset; `embodiment:` overrides
    camera_pattern = r"cam[0-4]"
    camera_help = "cam0 ... cam4 (cam4 is egocentric)"
    segments: Literal["train", "val", "test"] | None = Field(
        default=None, description="One episode per action segment of action_<split>.txt; None = whole sequences."
    )
    labels_dir: str = Field(default="label_split", description="Folder of action_{train,val,test}.txt under the root.")


def _num(name: str) -> tuple[int, str]:
    digits = re.sub(r"\D", "", name)
    return (int(digits) if digits else -1, name)


class H2OSource(Source):
    kind = "h2o"
    Options = H2OOptions

    @property
    def cameras(self) -> list[str]:
        return self.options.cameras or ["cam4"]

    def _subjects(self) -> list[Path]:
        """The subject folders, whichever way the archives unpacked (see the module docstring)."""
        subjects = [p for p in self.root.iterdir() if p.is_dir() and SUBJECT_NAME.match(p.name)]
        if subjects:
            nested = [p / p.name for p in subjects if (p / p.name).is_dir()]  # subject1/subject1/h1
            return nested if len(nested) == len(subjects) and not any(
                (p / sc).is_dir() for p in subjects for sc in SCENES) else subjects
        if any((self.root / sc).is_dir() for sc in SCENES):
            if SUBJECT_NAME.match(self.root.name):
                return [self.root]  # the root is one subject folder
            raise SourceError(
                "scene folders (h1, k1, ...) lie directly under the root, so their subject is unknown: unpack each "
                "subject archive into its own subject<N>/ folder and point `path` at the folder holding them",
                path=str(self.root),
            )
        return []

    def _sequences(self) -> Iterator[tuple[str, Path]]:
        """(``subjectN/scene/seq``, directory) for every sequence, in numeric order."""
        for subject in sorted(self._subjects(), key=lambda p: _num(p.name)):
            name = f"subject{SUBJECT_NAME.match(subject.name).group(1)}"
            for scene in sorted(p for p in subject.iterdir() if p.is_dir() and p.name in SCENES):
                for seq in sorted((p for p in scene.iterdir() if p.is_dir()), key=lambda p: _num(p.name)):
                    yield f"{name}/{scene.name}/{seq.name}", seq

    def _segment_file(self) -> Path:
        name = f"action_{self.options.segments}.txt"
        candidates = [self.root / d / name for d in (self.options.labels_dir, *LABEL_DIRS)] + [self.root / name]
        return next((p for p in candidates if p.exists()), candidates[0])

    def __init__(self, options: H2OOptions, source_index: int = 0):
        super().__init__(options, source_index)
        self._segments: list[dict] | None = None

    def _read_segments(self) -> list[dict]:
        """Rows of the action split file, parsed once per source instance."""
        if self._segments is None:
            self._segments = self._parse_segments()
        return self._segments

    def _parse_segments(self) -> list[dict]:
        path = self._segment_file()
        try:
            lines = path.read_text().splitlines()
        except FileNotFoundError:
            raise SourceError("action split file missing (set `labels_dir`)", path=str(path)) from None
        header = lines[0].split() if lines else []
        if header not in (SEGMENT_HEADER, TEST_HEADER):
            raise SourceError(
                f"expected the header `{' '.join(SEGMENT_HEADER)}` (or, for test, `{' '.join(TEST_HEADER)}`)",
                path=str(path),
            )
        rows = []
        for n, line in enumerate(lines[1:], start=2):
            if not line.strip():
                continue
            parts = line.split()
            try:
                if len(parts) != len(header):
                    raise ValueError
                row = dict(zip(header, parts))
                rows.append({"id": int(row["id"]), "path": row["path"].strip("/"),
                             "label": int(row["action_label"]) if "action_label" in row else None,
                             "start": int(row["start_act"]), "end": int(row["end_act"])})
            except ValueError:
                raise SourceError(f"line {n} is not `{' '.join(header)}`: {line!r}", path=str(path)) from None
        return rows

    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        if not self.root.is_dir():
            yield Skipped(str(self.root), "H2O root does not exist or is not a directory")
            return
        n = 0
        limit = self.options.max_episodes
        try:
            sequences = list(self._sequences())
        except SourceError as exc:
            yield Skipped(exc.path or str(self.root), exc.reason)
            return
        if self.options.segments is None:
            for rel, seq in sequences:
                for cam in self.cameras:
                    rgb = seq / cam / "rgb"
                    if not rgb.is_dir():
                        yield Skipped(str(rgb), f"camera {cam} has no rgb/ folder", episode=f"{rel}/{cam}")
                        continue
                    if limit and n >= limit:
                        return
                    yield self.ref(f"{rel}/{cam}", rgb)
                    n += 1
            return
        try:
            rows = self._read_segments()
        except SourceError as exc:
            yield Skipped(exc.path or str(self.root), exc.reason)
            return
        local = dict(sequences)
        for row in sorted(rows, key=lambda r: r["id"]):
            for cam in self.cameras:
                key = f"{row['path']}/{cam}/action{row['id']}"
                seq = local.get(row["path"])
                if seq is None:
                    yield Skipped(str(self._segment_file()), f"sequence {row['path']} is not under the root", key)
                    continue
                if limit and n >= limit:
                    return
                yield self.ref(key, seq / cam / "rgb")
                n += 1

    def _segment(self, key: str) -> dict:
        seg_id = int(key.rsplit("/action", 1)[1])
        for row in self._read_segments():
            if row["id"] == seg_id:
                return row
        raise SourceError(f"segment {seg_id} not in {self._segment_file()}", episode=key)

    def open_episode(self, ref: EpisodeRef) -> Episode:
        rgb = Path(ref.path)
        try:
            names = os.listdir(rgb)
        except OSError as exc:
            raise SourceError(f"cannot list frames: {exc}", path=str(rgb), episode=ref.key) from None
        present = sorted(int(m.group(1)) for m in map(FRAME_NAME.match, names) if m)
        if not present:
            raise SourceError("no NNNNNN.png frames", path=str(rgb), episode=ref.key)
        extra: dict = {}
        language = None
        if self.options.segments is None:
            indices = np.arange(present[-1] + 1)
            rel = ref.key.rsplit("/", 1)[0]
        else:
            row = self._segment(ref.key)
            if row["end"] < row["start"]:
                raise SourceError(f"segment ends ({row['end']}) before it starts ({row['start']})",
                                  path=str(self._segment_file()), episode=ref.key)
            indices = np.arange(row["start"], row["end"] + 1)
            rel = row["path"]
            language = ACTION_NAMES.get(row["label"]) if row["label"] is not None else None
            extra = {"action_id": row["id"], "action_label": row["label"], "action_name": language,
                     "start_act": row["start"], "end_act": row["end"]}
        missing = sorted(set(indices.tolist()) - set(present))
        if missing:
            raise SourceError(
                f"{len(missing)} frame(s) missing, first {missing[0]:06d}.png (frames must be contiguous)",
                path=str(rgb), episode=ref.key,
            )
        subject, scene, seq = rel.split("/")
        extra.update({"subject": subject, "scene": scene, "sequence": seq})
        files = [rgb / f"{i:06d}.png" for i in indices]
        key = ref.key
        return Episode(
            id=key,
            source=self.label,
            embodiment=self.options.embodiment,
            camera=ref.key.split("/")[3],
            fps=FPS,
            timestamps=(indices - indices[0]) / FPS,
            frames=ImageFiles(files, key),
            path=str(rgb),
            language=language,
            source_indices=indices,
            extra=extra,
        )


SOURCE = H2OSource
