"""``ssv2``: Something-Something V2 as released.

Layout::

    <root>/20bn-something-something-v2/<id>.webm      (or the .webm files directly in <root>)
    <root>/labels/something-something-v2-labels.json  {template without brackets: "index"}
    <root>/labels/something-something-v2-{train,validation}.json  [{id, label, template, placeholders}]
    <root>/labels/something-something-v2-test.json    [{id}]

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

LABEL_FILE = "something-something-v2-{}.json"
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
    labels_dir: str = Field(default="labels", description="Folder of the something-something-v2-*.json files.")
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

    # -- label files ---------------------------------------------------------------------------
    def _label_path(self, name: str) -> Path:
        return self.root / self.options.labels_dir / LABEL_FILE.format(name)

    def _read_json(self, name: str) -> Any:
        path = self._label_path(name)
        try:
            return json.loads(path.read_text())
        except FileNotFoundError:
            raise SourceError("label file missing (set `labels_dir` if it lives elsewhere)", path=str(path)) from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SourceError(f"not a readable JSON label file: {exc}", path=str(path)) from None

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
            self._entries, self._label_index = by_id, labels
        return self._entries, self._label_index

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
            if self.options.split == "test":
                raise ConfigError("ssv2 `templates` cannot filter split `test`: its label file has no templates")
            allowed = {template_key(t) for t in self.options.templates}
            unknown = sorted(allowed - set(label_index))
            if unknown:
                raise ConfigError(
                    f"ssv2 `templates`: not SSv2 templates (see {self._label_path('labels')}): {unknown}"
                )
        videos = self._video_dir()
        n = 0
        for vid in sorted(entries, key=lambda s: (len(s), s)):  # numeric order for numeric ids
            if allowed is not None and template_key(entries[vid]["template"]) not in allowed:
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
        return video_episode(
            ref.path, id=ref.key, source=self.label, embodiment=self.options.embodiment,
            language=entry.get("label"), extra=extra,
        )


SOURCE = SSv2Source
