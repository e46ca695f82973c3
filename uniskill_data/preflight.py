"""Checks of a pipeline against the disk, run before a build starts: a source root that does not
exist, or a camera or topic its dataset does not have, is a mistake in the pipeline, not a bad
input, so it stops the build with a ConfigError naming the key instead of becoming an empty
source in an otherwise successful build. Each source says what it can check cheaply
(``Source.check``); bad inputs inside a dataset are still skipped and reported by the build."""

from __future__ import annotations

from uniskill_data.config import PipelineConfig
from uniskill_data.errors import ConfigError
from uniskill_data.sources import source_class


def find_problems(cfg: PipelineConfig) -> list[str]:
    """Every problem, as ``sources[i].key (name): message``, in pipeline order."""
    problems = []
    for i, options in enumerate(cfg.sources):
        source = source_class(options.kind)(options, i)
        for key, message in source.check():
            problems.append(f"sources[{i}].{key} ({options.label}): {message}")
        if cfg.depth is not None and cfg.depth.from_ == "source":
            has, why = source.has_depth()
            if not has:
                problems.append(f"sources[{i}] ({options.label}): depth.from is source, but {why}")
    return problems


def check_pipeline(cfg: PipelineConfig, where: str = "pipeline") -> None:
    """Raise ConfigError listing every problem ``find_problems`` finds."""
    problems = find_problems(cfg)
    if problems:
        raise ConfigError(
            f"{where}: " + "; ".join(problems)
            + " (fix the key, or pass --allow-empty-sources to build the other sources anyway)"
        )
