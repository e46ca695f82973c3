"""`inspect` sends the pair layout with its recording: read back with rerun's own reader
(`rerun.chunk.RrdReader`), the .rrd holds a blueprint store whose views are the pair row, the
pair facts, the episode strip and the dataset views, pointed at the entities the data has."""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import SHARED_DATA
from uniskill_data.cli import main


def blueprint_views(rrd) -> tuple[dict[str, tuple[str, str]], dict, list]:
    """{view name: (class, origin)}, the time panel's timeline, and the recording's entity paths."""
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    stores = reader.blueprints()
    assert len(stores) == 1 and stores[0].application_id == "uniskill-data"
    rows: dict[str, dict] = {}
    for chunk in reader.stream(store=stores[0]):
        batch = chunk.to_record_batch()
        row = rows.setdefault(chunk.entity_path, {})
        for col in batch.schema.names:
            values = [v for v in batch.column(col).to_pylist() if v]
            if values and ":" in col:
                last = values[-1]  # one row; a list component keeps its whole list under "<name>[]"
                key = col.rsplit(":", 1)[1]
                row[key] = last[0] if isinstance(last, list) else last
                row[key + "[]"] = last
    views, queries = {}, {}
    for path, row in rows.items():
        if path.startswith("/view/") and "display_name" in row:
            views[row["display_name"]] = (row["class_identifier"], row.get("space_origin", ""))
            queries[row["display_name"]] = rows.get(path + "/ViewContents", {}).get("query[]")
    panel = rows.get("/time_panel", {})
    paths = sorted({c.entity_path for c in reader.stream()})
    blueprint_views.queries = queries  # the last read's view contents, for the tests that check them
    return views, panel, paths


@pytest.fixture(scope="module")
def two_sources(video_dir, tmp_path_factory):
    """Two sources: the real UniSkill human prompt clip and the SSv2 clip when ../shared has
    them, else two folders of the generated clips."""
    tmp = tmp_path_factory.mktemp("bp")
    human, ssv2 = SHARED_DATA / "video", SHARED_DATA / "ssv2"
    if (human / "uniskill_prompt_human_pull_tissue.mp4").exists() and ssv2.is_dir():
        a = f"{{kind: video_folder, name: human_prompt, path: {human}, glob: '*human*', embodiment: human}}"
        b = f"{{kind: video_folder, name: ssv2_clip, path: {ssv2}, embodiment: human}}"
    else:
        a = f"{{kind: video_folder, name: human_prompt, path: {video_dir['root']}, glob: 'ntsc*', embodiment: human}}"
        b = f"{{kind: video_folder, name: ssv2_clip, path: {video_dir['root']}, glob: 'robot*', embodiment: franka}}"
    pipe = tmp / "p.yaml"
    pipe.write_text(f"sources:\n  - {a}\n  - {b}\npairs: {{per_episode: 4, seed: 0}}\nframes: {{size: 64}}\n")
    out = tmp / "ds"
    assert main(["build", str(pipe), "--out", str(out), "--workers", "1", "--no-progress", "-q"]) == 0
    return out


def test_recording_carries_the_pair_blueprint(two_sources, tmp_path, capsys):
    rrd = tmp_path / "x.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd)]) == 0
    assert "logged 2 episodes and 8 pairs" in capsys.readouterr().out
    views, panel, paths = blueprint_views(rrd)
    assert panel.get("timeline") == "pair"
    expected = {
        "frame_t": ("2D", "/pairs/human_prompt/0/frame_t"),
        "frame_tk": ("2D", "/pairs/human_prompt/0/frame_tk"),
        "pair facts": ("TextDocument", "/pairs/human_prompt/0/info"),
        "episode strip": ("2D", "/episodes/human_prompt/0/strip"),
        "anchors: k (s) at each t": ("TimeSeries", "/pairs/human_prompt/0/k_seconds"),
        "manifest": ("TextDocument", "/dataset/manifest"),
        "k (s) per source": ("BarChart", "/dataset/hist"),
        "episode length (s) per source": ("BarChart", "/dataset/hist"),
    }
    assert {k: (c, "/" + o.lstrip("/")) for k, (c, o) in views.items()} == expected
    # No depth in this build: no depth panes. Every origin is an entity the recording has.
    for name in ("frame_t", "frame_tk", "pair facts", "episode strip", "anchors: k (s) at each t", "manifest"):
        assert expected[name][1] in paths, name
    for src in ("human_prompt", "ssv2_clip"):
        assert f"/dataset/hist/{src}/k_seconds" in paths and f"/dataset/hist/{src}/episode_seconds" in paths
    # The bar charts list each source's entity: a `*` inside an entity filter matches nothing.
    assert "$origin/ssv2_clip/k_seconds" in str(blueprint_views.queries["k (s) per source"])
    assert "$origin/human_prompt/episode_seconds" in str(blueprint_views.queries["episode length (s) per source"])
    # The documented entity paths are still there.
    for p in ("/episodes/ssv2_clip/0/frame", "/episodes/ssv2_clip/0/info", "/pairs/ssv2_clip/0/frame_tk",
              "/pairs/ssv2_clip/0/k_frames", "/pairs/ssv2_clip/0/info"):
        assert p in paths, p


def test_source_and_episode_narrow_the_recording_and_the_views(two_sources, tmp_path, capsys):
    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    m, root = load_manifest(two_sources)
    ids = {ep.meta["source"]: ep.meta["episode_id"] for s in m.shards for ep in iter_shard(root / s.path)}
    rrd = tmp_path / "s.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--source", "ssv2_clip"]) == 0
    assert "logged 1 episodes and 4 pairs" in capsys.readouterr().out
    views, _, paths = blueprint_views(rrd)
    assert views["frame_t"][1].lstrip("/") == "pairs/ssv2_clip/0/frame_t"
    assert not any(p.startswith(("/episodes/human_prompt", "/pairs/human_prompt")) for p in paths)

    rrd = tmp_path / "e.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--episode", ids["ssv2_clip"]]) == 0
    views, _, paths = blueprint_views(rrd)
    assert views["episode strip"][1].lstrip("/") == "episodes/ssv2_clip/0/strip"
    assert {p.split("/")[2] for p in paths if p.startswith("/pairs/")} == {"ssv2_clip"}


def test_unknown_source_or_episode_is_a_usage_error_naming_it(two_sources, tmp_path, capsys):
    rrd = tmp_path / "n.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--source", "nope"]) == 2
    err = capsys.readouterr().err
    assert "--source nope" in err and "human_prompt, ssv2_clip" in err
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--episode", "nope"]) == 2
    assert "--episode nope: no such episode" in capsys.readouterr().err
    assert not rrd.exists()  # refused before anything was written


def test_depth_panes_join_the_pair_row_when_the_dataset_has_depth(video_dir, tmp_path):
    from tests.conftest import pipeline_dict
    from tests.test_depth_stage import save_tiny_checkpoint
    from uniskill_data.build import run_build
    from uniskill_data.config import load_pipeline
    from uniskill_data.viz.rerun_export import export

    model = save_tiny_checkpoint(tmp_path / "model")
    data = pipeline_dict(video_dir["root"], pairs={"per_episode": 2}, frames={"size": 32},
                         depth={"model": str(model), "resolution": 28, "batch_size": 16, "device": "cpu", "threads": 1})
    data["sources"][0]["glob"] = "robot*"
    run_build(load_pipeline(data=data), tmp_path / "ds", workers=1, progress=False, depth_cache=tmp_path / "cache")
    export(tmp_path / "ds", tmp_path / "d.rrd")
    views, _, paths = blueprint_views(tmp_path / "d.rrd")
    for pane in ("depth_t", "depth_tk"):
        cls, origin = views[pane]
        assert cls == "2D" and origin.lstrip("/") == f"pairs/video_folder/0/{pane}"
        assert f"/pairs/video_folder/0/{pane}" in paths


def _native_threads() -> list[str]:
    """The names of this process's threads as the kernel sees them: rerun's are native (Rust),
    invisible to threading.enumerate()."""
    import os

    names = []
    for tid in os.listdir("/proc/self/task"):
        try:
            names.append(open(f"/proc/self/task/{tid}/comm").read().strip())
        except FileNotFoundError:  # a thread that ended while we listed them
            pass
    return sorted(names)


def test_inspect_in_process_leaves_no_threads_behind(two_sources, tmp_path, capsys):
    """Each in-process `inspect` used to leave 4 rerun threads running (its recording's and its
    blueprint stream's `RecordingStream` and `ChunkBatcher::c`): the suite piled them up, and the
    browser test hung behind them. After N calls the process has no more threads than after one."""
    import threading

    # The first call may start rerun's process-wide runtime (tokio workers, allocator), once.
    assert main(["inspect", str(two_sources), "--save", str(tmp_path / "0.rrd")]) == 0
    before, py_before = _native_threads(), len(threading.enumerate())
    for i in range(1, 4):
        assert main(["inspect", str(two_sources), "--save", str(tmp_path / f"{i}.rrd"), "--limit", "1"]) == 0
    after = _native_threads()
    assert len(after) <= len(before), f"threads before {before}, after 3 more calls {after}"
    assert len(threading.enumerate()) <= py_before
    assert not [n for n in after if n.startswith(("RecordingStream", "ChunkBatcher"))], after
    # And each closed recording is complete: rerun's reader reads the last one whole.
    views, _, paths = blueprint_views(tmp_path / "3.rrd")
    assert "frame_t" in views and "/pairs/human_prompt/0/frame_t" in paths
    capsys.readouterr()


def _entity_rows(rrd, path: str) -> list[dict]:
    """Every row logged to one entity, as {column: value}, static rows marked by "static": True."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(rrd).stream():
        if chunk.entity_path == path:
            for row in chunk.to_record_batch().to_pylist():
                rows.append({**row, "static": chunk.is_static})
    return rows


def test_episode_strip_shows_on_the_pair_timeline_with_the_pair_span(two_sources, tmp_path, capsys):
    """The strip view used to show the episode's `frame`, which exists only on `time`: on the
    default `pair` timeline it was blank. The strip is now a static image (so every timeline
    shows it) whose shares are the episode's own frames in order, with each pair's span boxed on
    `pair` at the frames it spans."""
    import cv2

    from uniskill_data.shards.manifest import load_manifest
    from uniskill_data.shards.reader import iter_shard

    rrd = tmp_path / "strip.rrd"
    assert main(["inspect", str(two_sources), "--save", str(rrd), "--source", "human_prompt"]) == 0
    capsys.readouterr()
    m, root = load_manifest(two_sources)
    ep = next(e for s in m.shards for e in iter_shard(root / s.path) if e.meta["source"] == "human_prompt")
    frames = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_GRAYSCALE).astype(np.float32) for b in ep.frames]
    n = len(frames)

    views, panel, _ = blueprint_views(rrd)
    assert views["episode strip"][1].lstrip("/") == "episodes/human_prompt/0/strip" and panel["timeline"] == "pair"
    (image,) = _entity_rows(rrd, "/episodes/human_prompt/0/strip")
    assert image["static"], "the strip must be static, or the `pair` timeline shows nothing"
    strip = cv2.imdecode(np.frombuffer(bytes(image["EncodedImage:blob"][0]), np.uint8), cv2.IMREAD_GRAYSCALE)
    h, width = strip.shape
    shares = 8
    assert width % shares == 0 and h == frames[0].shape[0]
    w = width // shares
    # Each share shows a frame from its own stretch of the episode: the stored frame it matches
    # best (of all n) lies in that stretch. The independent reference: the shard's own frames.
    for s in range(shares):
        cell = strip[:, s * w:(s + 1) * w].astype(np.float32)
        cell = cv2.resize(cell, frames[0].shape[::-1])
        best = int(np.argmin([np.abs(f - cell).mean() for f in frames]))
        assert s * n / shares - 2 <= best < (s + 1) * n / shares + 2, (s, best, n)

    def x(i: int) -> float:
        return (i + 0.5) / n * width

    boxes = sorted(_entity_rows(rrd, "/episodes/human_prompt/0/strip/pair"), key=lambda r: r["pair"])
    assert [b["pair"] for b in boxes] == list(range(len(ep.meta["pairs"]))) and not boxes[0]["static"]
    for b, (t, j) in zip(boxes, ep.meta["pairs"]):
        (cx, _), (hx, _) = b["Boxes2D:centers"][0], b["Boxes2D:half_sizes"][0]
        assert abs((cx - hx) - x(t)) < 0.5 and abs((cx + hx) - x(j)) < 0.5, (t, j, cx, hx)
    (anchors,) = _entity_rows(rrd, "/episodes/human_prompt/0/strip/anchors")
    assert sorted(round(p[0], 2) for p in anchors["Points2D:positions"]) == sorted(round(x(t), 2) for t, _ in ep.meta["pairs"])
