"""What the commands print and draw: skips grouped by reason, the pair settings each source was
built with (checked against the pairs in the shards), quiet and verbose logs, third-party noise,
cache sizes against the file system, the codec robosuite-demos reports, and the plots."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import REPO, SHARED_DATA, shared_file
from uniskill_data.cli import main

EXE = REPO / ".venv" / "bin" / "uniskill-data"


def _pipeline(tmp_path, text: str):
    p = tmp_path / "p.yaml"
    p.write_text(text)
    return p


# --- skips: grouped in the terminal, each one in the manifest ------------------------------------


def test_lerobot_sample_skips_are_grouped_by_reason(tmp_path, capsys):
    """The real v2.1 sample lists 100 episodes and holds one: 99 skips, one group of 3 examples."""
    root = shared_file("lerobot/lerobot_v21_unitree_g1_ep29")
    p = _pipeline(tmp_path, f"sources:\n  - {{kind: lerobot, path: {root}, embodiment: g1}}\nframes: {{size: 32}}\n")
    assert main(["build", str(p), "--out", str(tmp_path / "ds"), "--workers", "1", "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "skipping" not in err  # no per-input WARNING line: the summary has them
    assert "lerobot: 99 inputs: data parquet missing: the metadata lists 100 episodes" in out
    examples = [line for line in out.splitlines() if line.startswith("    ") and "episode_0000" in line]
    assert len(examples) == 3 and "... and 96 more" in out
    assert len(out.splitlines()) < 25
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    skipped = manifest["report"]["skipped"]
    assert len(skipped) == 99 and len({s["episode"] for s in skipped}) == 99


def test_skips_differing_only_in_numbers_share_a_group():
    from uniskill_data.shards.manifest import SkipEntry
    from uniskill_data.summary import group_skips

    skips = [SkipEntry(source="s", path=f"f{i}.mp4", reason=f"episode too short: {i} frames over 0.{i}00 s")
             for i in range(1, 6)]
    skips.append(SkipEntry(source="s", path="x.mp4", reason="not a video"))
    groups = group_skips(skips)
    assert [(g[0], len(g[2])) for g in groups] == [("s", 5), ("s", 1)]
    assert groups[0][1] == "episode too short: # frames over # s" and groups[1][1] == "not a video"


# --- info: what each source was built with ------------------------------------------------------


def test_info_prints_each_sources_pair_settings_as_built(video_dir, tmp_path, capsys):
    root = video_dir["root"]
    p = _pipeline(tmp_path, (
        "sources:\n"
        f"  - {{kind: video_folder, name: fixed, path: {root}, embodiment: human, pairs: {{k_frames: 10, per_episode: 3}}}}\n"
        f"  - {{kind: video_folder, name: seconds, path: {root}, embodiment: robot, pairs: {{k_seconds: [0.5, 1.0]}}}}\n"
        "pairs: {k_frames: null, per_episode: 2}\nframes: {size: 32}\n"
    ))
    out_dir = tmp_path / "ds"
    assert main(["build", str(p), "--out", str(out_dir), "--workers", "1", "--no-progress", "-q"]) == 0
    capsys.readouterr()
    assert main(["info", str(out_dir)]) == 0
    out = capsys.readouterr().out
    assert "k_seconds [1.0, 2.0]" not in out
    assert "fixed                3 random pairs per episode, k 10 frames" in out
    assert "seconds              2 random pairs per episode, k 0.5-1 s" in out
    # The independent check: the pairs stored in the shards have exactly those offsets.
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    manifest, base = load_manifest(out_dir)
    offsets = {"fixed": set(), "seconds": []}
    for shard in manifest.shards:
        for ep in iter_shard(base / shard.path, shard.path):
            m = ep.meta
            for t, j in m["pairs"]:
                if m["source"] == "fixed":
                    offsets["fixed"].add(m["source_indices"][j] - m["source_indices"][t])
                else:
                    offsets["seconds"].append(m["timestamps"][j] - m["timestamps"][t])
    assert offsets["fixed"] == {10}
    assert offsets["seconds"] and all(0.5 - 1e-6 <= k <= 1.0 + 1e-6 for k in offsets["seconds"])


# --- logs ---------------------------------------------------------------------------------------


def test_verbose_sets_only_our_logger_to_debug():
    from uniskill_data.cli._logging import setup_logging

    setup_logging(verbose=True)
    assert logging.getLogger("uniskill_data.build").getEffectiveLevel() == logging.DEBUG
    for name in ("filelock", "fsspec", "urllib3", "lerobot"):
        assert logging.getLogger(name).getEffectiveLevel() == logging.WARNING, name
    setup_logging(quiet=True)
    assert logging.getLogger("uniskill_data.build").getEffectiveLevel() == logging.ERROR
    setup_logging()
    assert logging.getLogger("uniskill_data").getEffectiveLevel() == logging.INFO


@pytest.mark.timeout(240)
def test_quiet_prints_only_the_summary_and_verbose_every_skip(video_dir, tmp_path):
    if not EXE.exists():
        pytest.skip(".venv/bin/uniskill-data not set up (run make setup)")
    p = _pipeline(tmp_path, f"sources:\n  - {{kind: video_folder, path: {video_dir['root']}, embodiment: h}}\n"
                            "frames: {size: 32}\npairs: {per_episode: 1}\n")
    def build(*flags):
        out = tmp_path / f"ds{len(flags)}{''.join(flags)}"
        return subprocess.run([str(EXE), *flags, "build", str(p), "--out", str(out), "--workers", "1"],
                              capture_output=True, text=True, timeout=200)

    quiet = build("-q")
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr
    assert "skipped 4 of 8 inputs" in quiet.stdout
    loud = build("-v")
    assert loud.returncode == 0
    skip_lines = [line for line in loud.stderr.splitlines() if "skipping" in line]
    assert len(skip_lines) == 4  # each skipped input as it happens
    debug = [line for line in loud.stderr.splitlines() if line.startswith("DEBUG ")]
    assert all(line.startswith("DEBUG uniskill_data") for line in debug), debug


@pytest.mark.timeout(240)
def test_third_party_noise_is_filtered_in_our_commands():
    """robosuite's import warnings (printed twice: its handler and ours), its SyntaxWarnings, and
    datasets' Map progress bars, as robosuite and datasets really produce them."""
    pytest.importorskip("robosuite")
    pytest.importorskip("datasets")
    code = (
        "import sys; sys.dont_write_bytecode = True\n"
        "from uniskill_data.cli._logging import setup_logging\n"
        "setup_logging()\n"
        "import robosuite\n"
        "import datasets\n"
        "print('bars', datasets.utils.logging.is_progress_bar_enabled())\n"
        "datasets.Dataset.from_dict({'a': list(range(50))}).map(lambda r: r)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "HF_DATASETS_DISABLE_PROGRESS_BARS"}
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=200,
                         env={**env, "MUJOCO_GL": "egl"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert "bars False" in res.stdout
    for noise in ("No private macro file", "robosuite WARNING", "robosuite_logs", "SyntaxWarning", "Map:"):
        assert noise not in res.stderr, (noise, res.stderr[-2000:])


# --- cache info ---------------------------------------------------------------------------------


def test_cache_info_sizes_agree_with_the_file_system(tmp_path, capsys):
    from uniskill_data.depth_cache import CachedDepth, CacheSpace, DepthCache

    rng = np.random.default_rng(0)
    with DepthCache(tmp_path / "c") as cache:
        cache.put_many(CacheSpace("f" * 16, 252, "v"),
                       [(rng.bytes(16), CachedDepth(rng.bytes(2000), 0.0, 1.0, 0.5)) for _ in range(200)])
    assert main(["cache", "info", "--cache", str(tmp_path / "c"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert main(["cache", "info", "--cache", str(tmp_path / "c")]) == 0
    text = capsys.readouterr().out
    on_disk = {p.name: p.stat().st_size for p in (tmp_path / "c").iterdir()}  # what `ls -l` shows now
    assert info["files"] == on_disk and info["file_bytes"] == sum(on_disk.values())
    assert info["bytes"] == 200 * 2000
    assert f"({info['bytes']} B)" in text
    for name, size in on_disk.items():
        assert f"{name} {size} B" in text


# --- robosuite-demos: the codec actually written ------------------------------------------------


def test_written_codec_is_read_from_the_video_file(tmp_path):
    """The real AV1 LeRobot sample, laid out as a v3.0 dataset: the file says av1."""
    from uniskill_data.robosuite.record import written_codecs

    video = shared_file("lerobot/lerobot_v21_unitree_g1_ep29/videos/chunk-000/observation.images.cam_high/episode_000029.mp4")
    dest = tmp_path / "videos" / "observation.images.cam_high" / "chunk-000"
    dest.mkdir(parents=True)
    (dest / "file-000.mp4").symlink_to(video)
    assert written_codecs(tmp_path) == {"observation.images.cam_high": "av1"}


# --- plots --------------------------------------------------------------------------------------


def _stats(name: str, durations, ks):
    from uniskill_data.shards.manifest import SourceStats
    from uniskill_data.stats import DURATION_EDGES, K_EDGES, _add

    return SourceStats(name=name, kind="video_folder", path="/x", embodiment="human", episodes=len(durations),
                       skipped=1, duration_hist=_add(None, DURATION_EDGES, durations), k_seconds_hist=_add(None, K_EDGES, ks))


def _pixels(fig, ax):
    """RGB pixels of ``ax``'s plotting area, the legend masked out."""
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    h = img.shape[0]
    keep = np.zeros(img.shape[:2], bool)
    x0, y0, x1, y1 = ax.get_window_extent().extents
    keep[int(h - y1):int(h - y0), int(x0):int(x1)] = True
    legend = ax.get_legend()
    if legend is not None:
        x0, y0, x1, y1 = legend.get_window_extent().extents
        keep[int(h - y1) - 2:int(h - y0) + 2, int(x0) - 2:int(x1) + 2] = False
    return img[keep]


def _near(pixels, colour, tol=40) -> int:
    return int((np.abs(pixels - np.asarray(colour)).max(axis=1) < tol).sum())


def test_plot_keeps_overlapping_series_visible_ticks_integer_and_names_apart():
    import matplotlib.colors as mcolors

    from uniskill_data.stats import stats_figure

    names = ["a_rather_long_source_name_for_humans", "another_long_source_name_for_robots", "third_long_name_here"]
    same = [_stats(n, [3.0, 5.0], [1.2, 1.5, 1.5]) for n in names]  # identical histograms
    fig = stats_figure(same)
    try:
        ax_dur, ax_k = fig.axes[1], fig.axes[2]
        for ax in (ax_dur, ax_k):
            pixels = _pixels(fig, ax)
            for i in range(len(names)):  # every series shows somewhere in the plot, none hidden
                rgb = [round(255 * c) for c in mcolors.to_rgb(f"C{i}")]
                assert _near(pixels, rgb) > 30, (ax.get_title(), f"C{i}")
        for ax in fig.axes:  # counts: whole-number ticks only
            ticks = [t for t in ax.get_yticks() if ax.get_ylim()[0] <= t <= ax.get_ylim()[1]]
            assert ticks and all(float(t).is_integer() for t in ticks), (ax.get_title(), ticks)
        renderer = fig.canvas.get_renderer()
        boxes = [t.get_window_extent(renderer) for t in fig.axes[0].get_xticklabels() if t.get_text()]
        assert len(boxes) == len(names)
        for a in range(len(boxes)):
            for b in range(a + 1, len(boxes)):
                assert not boxes[a].overlaps(boxes[b]), "source names overlap"
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)


# --- preflight: what is and is not a pipeline mistake -------------------------------------------


def test_preflight_accepts_a_topic_only_some_bags_have_and_names_the_key_otherwise(tmp_path):
    """In the real samples /spot/camera/hand_color/image is in the raw bag only: not a mistake
    (the other bag's listing reports it). A topic of no bag, and a camera key are mistakes."""
    from uniskill_data.config import load_pipeline
    from uniskill_data.preflight import find_problems

    rosbag = shared_file("rosbag")
    lerobot = shared_file("lerobot/lerobot_v21_unitree_g1_ep29")
    p = _pipeline(tmp_path, (
        "sources:\n"
        f"  - {{kind: rosbag, name: ok, path: {rosbag}, embodiment: spot, topics: [/spot/camera/hand_color/image]}}\n"
        f"  - {{kind: rosbag, name: bad, path: {rosbag}, embodiment: spot, cameras: [/nope]}}\n"
        f"  - {{kind: lerobot, name: g1, path: {lerobot}, embodiment: g1, cameras: [cam_high]}}\n"
        f"  - {{kind: lerobot, name: g1_typo, path: {lerobot}, embodiment: g1, cameras: [observation.images.cam_low]}}\n"
    ))
    problems = find_problems(load_pipeline(p))
    assert len(problems) == 2, problems
    assert problems[0].startswith("sources[1].cameras (bad): topic /nope is in none of the bags")
    assert problems[1].startswith("sources[3].cameras (g1_typo): camera 'observation.images.cam_low'")
