"""Reading a pipeline file, applying ``--set`` overrides and resolving relative paths, on plain
YAML data. Kept apart from the schema (``config.py``, which imports every source format and with
them numpy and OpenCV) so that the CLI can reject a bad ``--set`` key before those imports."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from uniskill_data.errors import ConfigError


def read_pipeline_file(path: str | Path) -> Any:
    """The YAML data of a pipeline file; ConfigError (one line) if missing or not YAML."""
    p = Path(path)
    try:
        return yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"pipeline file not found: {p}") from None
    except IsADirectoryError:
        raise ConfigError(f"{p} is a directory; give the pipeline YAML file") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a text file; give the pipeline YAML file") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {' '.join(str(exc).split())}") from None


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``--set key.path=value`` overrides (value parsed as YAML; list indices allowed).
    A key that cannot be followed (an index out of range, a name where a list needs an index, a
    key under a plain value) is a ConfigError naming the key, never a traceback."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {key}: value {raw!r} is not valid YAML: {' '.join(str(exc).split())}") from None
        parts = key.split(".")
        if not key or "" in parts:
            raise ConfigError(f"--set {item!r}: expected key=value with a dotted key such as pairs.per_episode")
        node: Any = data
        for depth, part in enumerate(parts):
            here = ".".join(parts[:depth]) or "the pipeline"
            last = depth == len(parts) - 1
            if isinstance(node, list):
                if not part.isdigit():
                    raise ConfigError(f"--set {key}: {here} is a list; use an index (0..{len(node) - 1}) where {part!r} is")
                i = int(part)
                if i >= len(node):
                    raise ConfigError(f"--set {key}: {here} has {len(node)} entries (indices 0..{len(node) - 1}), no {i}")
                if last:
                    node[i] = value
                else:
                    node = node[i]
            elif isinstance(node, dict):
                if last:
                    node[part] = value
                else:
                    if node.get(part) is None:  # absent, or left empty in the YAML (`depth:`)
                        node[part] = {}
                    node = node[part]
            else:
                raise ConfigError(f"--set {key}: {here} is {node!r}, not a mapping or list, so it has no {part!r}")
    return data


def resolve_paths(data: dict[str, Any], base: Path) -> None:
    """Make relative source paths and the depth model path absolute against ``base`` (a path
    already absolute is left alone)."""

    def resolve(p: str) -> str:
        q = Path(p).expanduser()
        return str(q if q.is_absolute() else (base / q).resolve())

    sources = data.get("sources")
    for entry in sources if isinstance(sources, list) else []:  # a non-list is the schema's error to report
        if isinstance(entry, dict) and isinstance(entry.get("path"), str):
            entry["path"] = resolve(entry["path"])
    for key in ("depth", "latents"):  # the frozen models' checkpoint folders
        if isinstance(data.get(key), dict) and isinstance(data[key].get("model"), str):
            data[key]["model"] = resolve(data[key]["model"])


def check_overrides(path: str | Path, overrides: list[str]) -> None:
    """Raise the ConfigError that ``overrides`` would raise on the file, touching nothing."""
    data = read_pipeline_file(path)
    if isinstance(data, dict):
        apply_overrides(data, overrides)
