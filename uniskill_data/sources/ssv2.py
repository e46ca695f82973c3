"""``ssv2``: Something-Something V2 as released.

Layout::

    <root>/20bn-something-something-v2/<id>.webm      (or the .webm files directly in <root>)
    <root>/labels/labels.json                 {template without brackets: "index"}
    <root>/labels/{train,validation}.json     [{id, label, template, placeholders}]
    <root>/labels/test.json                   [{id}]
    <root>/labels/test-answers.csv            <id>;<template without brackets>   (one per line)

That is the current (Qualcomm) download. The original 20BN package named the same files
``something-something-v2-{labels,train,validation,test}.json``; both namings are read, the
current one first. Where ``test-answers.csv`` exists, the test split gets its labels from it: the
template text (no placeholders are published for test), its index in ``labels.json``, and
``extra.label_source = "test-answers.csv"``; without it the test split has no language.

One episode per video of the chosen ``split``, id = the video id. Videos are VP9 (some VP8, odd
widths such as 427x240 occur), about 12 fps; timestamps are the container's presentation
timestamps. Language is the filled-in ``label`` ("Pushing a pen from left to right"); the
bracketed template, its index and the placeholders go to ``extra``.

``templates`` keeps only videos whose template is in the list (with or without brackets); an
entry that is not an SSv2 template is a config error, so a typo cannot silently empty the set.

``skip_front`` (default 0.4): the official UniSkill code never anchors a pair in the first 40% of
an SSv2 clip, whose opening seconds are mostly setup. It is applied through this source's pair
overrides: the option is merged into ``pairs`` as ``pairs.skip_front`` unless ``pairs`` sets
``skip_front`` itself, so ``PipelineConfig.pairs_for`` hands it to the pair sampler.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from uniskill_data.episode import Episode
from uniskill_data.errors import ConfigError, SourceError
from uniskill_data.sources.base import EpisodeRef, Skipped, Source, SourceOptions
from uniskill_data.video import video_episode

# Current Qualcomm download first, then the original 20BN names.
LABEL_FILES = ("{}.json", "something-something-v2-{}.json")
TEST_ANSWERS = ("test-answers.csv", "something-something-v2-test-answers.csv")
DEFAULT_SKIP_FRONT = 0.4


def template_key(template: str) -> str:
    """The labels.json key of a template: the text without the [brackets]."""
    return template.replace("[", "").replace("]", "").strip()


class SSv2Options(SourceOptions):
    kind: str = "ssv2"
    default_embodiment = "human"  # every ssv2 dataset; `embodiment:` overrides
    split: Literal["train", "validation", "test"] = Field(default="train", description="Which label file to read.")
    videos_dir: str = Field(
        default="20bn-something-something-v2",
        description="Folder of <id>.webm under the root; if it does not exist the videos are read from the root.",
    )
    labels_dir: str = Field(
        default="labels",
        description="Folder of labels.json, train/validation/test.json, test-answers.csv (or the "
        "something-something-v2-*.json names).",
    )
    templates: list[str] | None = Field(
        default=None, description="Keep only these templates (text as in labels.json; brackets optional)."
    )
    skip_front: float = Field(
        default=DEFAULT_SKIP_FRONT, ge=0.0, lt=1.0, description="Never anchor a pair in this leading fraction."
    )

    @field_validator("cameras")
    @classmethod
    def _one_camera(cls, v: list[str] | None) -> list[str] | None:
        if v is not None and v != ["default"]:
            raise ValueError(f"SSv2 videos have one camera, `default`; got {v}")
        return v

    @model_validator(mode="before")
    @classmethod
    def _skip_front_into_pairs(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        pairs = dict(data.get("pairs") or {})
        if "skip_front" in data and "skip_front" in pairs and pairs["skip_front"] != data["skip_front"]:
            raise ValueError(
                f"skip_front is {data['skip_front']} but pairs.skip_front is {pairs['skip_front']}; set only one"
            )
        pairs.setdefault("skip_front", data.get("skip_front", DEFAULT_SKIP_FRONT))
        return {**data, "pairs": pairs}


class SSv2Source(Source):
    kind = "ssv2"
    Options = SSv2Options

    def __init__(self, options: SSv2Options, source_index: int = 0):
        super().__init__(options, source_index)
        self._entries: dict[str, dict] | None = None
        self._label_index: dict[str, str] | None = None
        self._answered = False  # the test split got its labels from test-answers.csv

    # -- label files ---------------------------------------------------------------------------
    def _label_path(self, name: str) -> Path:
        """The first of the known names that exists (else the current name, for the message)."""
        folder = self.root / self.options.labels_dir
        candidates = [folder / pattern.format(name) for pattern in LABEL_FILES]
        return next((p for p in candidates if p.is_file()), candidates[0])

    def _read_json(self, name: str) -> Any:
        path = self._label_path(name)
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            names = " or ".join(pattern.format(name) for pattern in LABEL_FILES)
            raise SourceError(
                f"label file missing: neither {names} in {path.parent} (set `labels_dir` if it lives elsewhere)",
                path=str(path),
            ) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SourceError(f"not a readable JSON label file: {exc}", path=str(path)) from None

    def _test_answers(self) -> tuple[Path, dict[str, str]] | None:
        """``test-answers.csv``: ``<id>;<template without brackets>`` per line, if present."""
        folder = self.root / self.options.labels_dir
        path = next((folder / n for n in TEST_ANSWERS if (folder / n).is_file()), None)
        if path is None:
            return None
        answers = {}
        try:
            lines = path.read_text().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise SourceError(f"not a readable test answers file: {exc}", path=str(path)) from None
        for n, line in enumerate(lines, 1):
            if not line.strip():
                continue
            vid, sep, template = line.partition(";")
            if not sep or not vid.strip().isdigit() or not template.strip():
                raise SourceError(f"line {n} is not `<id>;<template>`: {line!r}", path=str(path))
            answers[vid.strip()] = template.strip()
        return path, answers

    def _load(self) -> tuple[dict[str, dict], dict[str, str]]:
        """Entries of the split by id, and template -> index; read once per source instance."""
        if self._entries is None:
            labels = self._read_json("labels")
            entries = self._read_json(self.options.split)
            path = str(self._label_path(self.options.split))
            if not isinstance(labels, dict) or not isinstance(entries, list):
                raise SourceError("expected labels.json to be a mapping and the split file a list", path=path)
            by_id: dict[str, dict] = {}
            for n, entry in enumerate(entries):
                if not isinstance(entry, dict) or "id" not in entry:
                    raise SourceError(f"entry {n} has no `id`", path=path)
                if self.options.split != "test" and not {"label", "template"} <= entry.keys():
                    raise SourceError(f"entry {n} (id {entry['id']}) lacks `label` or `template`", path=path)
                by_id[str(entry["id"])] = entry
            if self.options.split == "test":
                self._answered = self._add_test_answers(by_id, labels)
            self._entries, self._label_index = by_id, labels
        return self._entries, self._label_index

    def _add_test_answers(self, by_id: dict[str, dict], labels: dict[str, str]) -> bool:
        found = self._test_answers()
        if found is None:
            return False
        path, answers = found
        unknown = sorted({t for t in answers.values() if template_key(t) not in labels})
        if unknown:
            raise SourceError(f"test answers that are not labels.json templates: {unknown[:3]}", path=str(path))
        for vid, entry in by_id.items():
            if vid in answers and "template" not in entry:
                by_id[vid] = {**entry, "template": answers[vid], "label": answers[vid], "label_source": path.name}
        return True

    def _video_dir(self) -> Path:
        videos = self.root / self.options.videos_dir
        return videos if videos.is_dir() else self.root

    # -- Source interface ----------------------------------------------------------------------
    def list_episodes(self) -> Iterator[EpisodeRef | Skipped]:
        if not self.root.is_dir():
            yield Skipped(str(self.root), "SSv2 root does not exist or is not a directory")
            return
        try:
            entries, label_index = self._load()
        except SourceError as exc:
            yield Skipped(exc.path or str(self.root), exc.reason)
            return
        allowed = None
        if self.options.templates is not None:
            if self.options.split == "test" and not self._answered:
                raise ConfigError(
                    "ssv2 `templates` cannot filter split `test` without test-answers.csv: test.json has no templates"
                )
            allowed = {template_key(t) for t in self.options.templates}
            unknown = sorted(allowed - set(label_index))
            if unknown:
                raise ConfigError(
                    f"ssv2 `templates`: not SSv2 templates (see {self._label_path('labels')}): {unknown}"
                )
        videos = self._video_dir()
        n = 0
        for vid in sorted(entries, key=lambda s: (len(s), s)):  # numeric order for numeric ids
            if allowed is not None and template_key(entries[vid].get("template") or "") not in allowed:
                continue
            if self.options.max_episodes and n >= self.options.max_episodes:
                break
            yield self.ref(vid, videos / f"{vid}.webm")
            n += 1

    def open_episode(self, ref: EpisodeRef) -> Episode:
        entries, label_index = self._load()
        entry = entries.get(ref.key)
        if entry is None:
            raise SourceError(f"id not in split {self.options.split}", path=ref.path, episode=ref.key)
        template = entry.get("template")
        index = label_index.get(template_key(template)) if template else None
        extra = {
            "split": self.options.split,
            "template": template,
            "label_index": int(index) if index is not None else None,
            "placeholders": list(entry.get("placeholders", [])),
        }
        if "label_source" in entry:
            extra["label_source"] = entry["label_source"]
        return video_episode(
            ref.path, id=ref.key, source=self.label, embodiment=self.options.embodiment,
            language=entry.get("label"), extra=extra,
        )


SOURCE = SSv2Source
