from __future__ import annotations

import pytest

from uniskill_data.config import load_pipeline
from uniskill_data.errors import ConfigError


def write(tmp_path, text):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    return p


BASE = "sources:\n  - {kind: video_folder, path: vids, embodiment: human}\n"


def test_relative_paths_resolve_against_the_file(tmp_path):
    cfg = load_pipeline(write(tmp_path, BASE))
    assert cfg.sources[0].path == str(tmp_path / "vids")
    assert cfg.pairs.k_range == (1.0, 2.0) and cfg.frames.aspect == "squash" and cfg.frames.size == 256


@pytest.mark.parametrize(
    "text, needle",
    [
        (BASE + "pairs: {per_episod: 3}\n", "pairs.per_episod: unknown key"),
        (BASE + "frames: {aspect: stretch}\n", "frames.aspect"),
        (BASE + "pairs: {k_seconds: [2.0, 1.0]}\n", "pairs.k_seconds"),
        (BASE + "shards: {max_bytes: -1}\n", "shards.max_bytes"),
        ("sources:\n  - {kind: video_folder, path: v, embodiment: h, fps: 3}\n", "sources[0] (video_folder): fps: unknown key"),
        ("sources:\n  - {kind: betamax, path: v, embodiment: h}\n", "unknown source kind 'betamax'"),
        ("sources:\n  - {kind: video_folder, path: v}\n", "embodiment"),
        (BASE + "colour: red\n", "colour: unknown key"),
        (BASE + "  - {kind: video_folder, path: w, embodiment: robot}\n", "source names must be unique"),
        ("sources:\n  - {kind: video_folder, path: v, embodiment: h, pairs: {k_secs: 1}}\n", "sources[0].pairs.k_secs: unknown key"),
    ],
)
def test_bad_keys_are_named(tmp_path, text, needle):
    with pytest.raises(ConfigError) as exc:
        load_pipeline(write(tmp_path, text))
    assert needle in str(exc.value)


def test_set_overrides(tmp_path):
    cfg = load_pipeline(write(tmp_path, BASE), ["pairs.per_episode=3", "frames.size=128", "sources.0.embodiment=robot"])
    assert cfg.pairs.n_per_episode == 3 and cfg.frames.size == 128 and cfg.sources[0].embodiment == "robot"
    with pytest.raises(ConfigError, match="expected key=value"):
        load_pipeline(write(tmp_path, BASE), ["pairs.per_episode"])


def test_per_source_pair_overrides(tmp_path):
    text = (
        "sources:\n"
        "  - {kind: video_folder, name: a, path: v, embodiment: human, pairs: {k_seconds: [0.5, 1.0], stride: 4}}\n"
        "  - {kind: video_folder, name: b, path: w, embodiment: robot}\n"
        "pairs: {per_episode: 5, seed: 7}\n"
    )
    cfg = load_pipeline(write(tmp_path, text))
    a, b = (cfg.pairs_for(s) for s in cfg.sources)
    assert a.k_range == (0.5, 1.0) and a.mode == "stride" and a.seed == 7
    assert b.k_range == (1.0, 2.0) and b.mode == "per_episode" and b.n_per_episode == 5


def test_every_recipe_in_pipelines_validates():
    from pathlib import Path

    recipes = sorted((Path(__file__).parent.parent / "pipelines").glob("*.yaml"))
    assert recipes
    for recipe in recipes:
        load_pipeline(recipe)


def test_set_paths_resolve_against_the_current_directory(tmp_path, monkeypatch):
    """Paths in the YAML resolve against its folder; paths given with --set against the cwd."""
    conf = tmp_path / "conf"
    conf.mkdir()
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    two = BASE + "  - {kind: video_folder, name: b, path: other, embodiment: robot}\n"
    cfg = load_pipeline(write(conf, two), ["sources.0.path=mine", "depth.model=models/dav2"])
    assert cfg.sources[0].path == str(work / "mine")
    assert cfg.sources[1].path == str(conf / "other")  # untouched by --set: the YAML's folder
    assert str(cfg.depth.model) == str(work / "models" / "dav2")
    assert load_pipeline(write(conf, two), ["sources.0.path=/abs/x"]).sources[0].path == "/abs/x"


@pytest.mark.parametrize(
    "override, needle",
    [
        ("sources.5.path=/x", "--set sources.5.path: sources has 1 entries (indices 0..0), no 5"),
        ("sources.name=x", "--set sources.name: sources is a list; use an index"),
        ("sources.-1.path=x", "sources is a list; use an index"),
        ("sources.0.path.deeper=1", "--set sources.0.path.deeper: sources.0.path is"),
        ("pairs..seed=1", "expected key=value with a dotted key"),
        ("pairs.k_seconds=[1,", "--set pairs.k_seconds: value '[1,' is not valid YAML"),
    ],
)
def test_bad_set_keys_are_config_errors_naming_the_key(tmp_path, override, needle):
    with pytest.raises(ConfigError) as exc:
        load_pipeline(write(tmp_path, BASE), [override])
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_set_into_an_empty_section(tmp_path):
    cfg = load_pipeline(write(tmp_path, BASE + "shards:\n"), ["shards.max_bytes=4096"])
    assert cfg.shards.max_bytes == 4096
