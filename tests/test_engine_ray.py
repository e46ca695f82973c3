"""``--engine ray`` writes the embedded engine's bytes: a mixed-format build, a bad input, a worker
killed mid-task, a driver killed mid-build and resumed, depth on an actor pool (and that actor
killed mid-batch), an object-store output; a local runtime leaves no process behind.

One local Ray runtime (2 CPUs, a small object store, no dashboard) serves the module; the builds
in a subprocess join it by address. Its workers load a ``sitecustomize`` hook (PYTHONPATH, set
before the runtime starts, so never in this process) that makes a unit crash, or stall, on a
named input: the faults are real process deaths, the rest of the run is untouched.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import REPO, pipeline_dict
from tests.fixtures.videos import write_video
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.engines.ray import LOCAL_ENV, start_local
from uniskill_data.shards.layout import MANIFEST

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

# In Ray's workers only. c_poison.mp4: the process dies as a segfaulting decoder would (every
# attempt). *_stall.mp4: the first attempt writes its pid to $STALL_DIR/<key>.pid and sleeps,
# so the test can kill it there; a retry (the pid file exists) runs normally.
SITECUSTOMIZE = """
import os, time
try:
    import uniskill_data.build_task as bt
except Exception:
    bt = None
if bt is not None:
    _call = bt.EpisodeTask.__call__
    def _hooked(self, unit, ref):
        if ref.key == "c_poison.mp4":
            os._exit(139)
        stall = os.environ.get("STALL_DIR")
        if stall and ref.key.endswith("_stall.mp4"):
            mark = os.path.join(stall, ref.key + ".pid")
            if not os.path.exists(mark):
                with open(mark + ".tmp", "w") as f:
                    f.write(str(os.getpid()))
                os.replace(mark + ".tmp", mark)
                time.sleep(120)
        return _call(self, unit, ref)
    bt.EpisodeTask.__call__ = _hooked
try:
    import uniskill_data.engines.ray_depth as rd
except Exception:
    rd = None
if rd is not None:
    _infer = rd._DepthActor.infer
    def _infer_hooked(self, frames):
        # $STALL_DIR/depth.on: the first batch of a depth actor stalls, pid in depth.pid
        stall = os.environ.get("STALL_DIR")
        if stall and os.path.exists(os.path.join(stall, "depth.on")):
            mark = os.path.join(stall, "depth.pid")
            if not os.path.exists(mark):
                with open(mark + ".tmp", "w") as f:
                    f.write(str(os.getpid()))
                os.replace(mark + ".tmp", mark)
                time.sleep(120)
        return _infer(self, frames)
    rd._DepthActor.infer = _infer_hooked
"""


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    hook = tmp_path_factory.mktemp("rayhook")
    (hook / "sitecustomize.py").write_text(textwrap.dedent(SITECUSTOMIZE))
    stall = tmp_path_factory.mktemp("stall")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PYTHONPATH", f"{hook}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
        mp.setenv("STALL_DIR", str(stall))
        for k, v in LOCAL_ENV.items():
            mp.setenv(k, v)
        before = {p.pid for p in psutil.Process().children(recursive=True)}
        ctx = start_local(2, 200 * 2**20)
        started = [p for p in psutil.Process().children(recursive=True) if p.pid not in before]
    try:
        yield {"address": ctx.address_info["address"], "stall": stall, "hook": hook}
    finally:
        ray.shutdown()
        # Nothing the runtime started outlives it (by the PIDs it started, never by name).
        deadline = time.time() + 30
        alive = [p for p in started if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        while alive and time.time() < deadline:
            time.sleep(0.5)
            alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        assert started and not alive, [p.cmdline()[:2] for p in alive]


def tree(out: Path) -> dict[str, bytes]:
    """Every file a reader sees (shards and the manifest), by relative path."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and ".build" not in p.parts}


def videos(root: Path, names, frames=24) -> Path:
    for name in names:
        write_video(root / name, frames, fps=20, size=(32, 48))
    return root


def small_pipeline(root: Path, **extra) -> dict:
    # Shards of ~1 episode, so there are many boundaries for completion order to disturb.
    return pipeline_dict(root, frames={"size": 32}, pairs={"per_episode": 2, "k_seconds": [0.2, 0.5]},
                         shards={"max_bytes": 20_000}, **extra)


def cli_build(data: dict, out: Path, tmp: Path, *extra: str) -> subprocess.Popen:
    import yaml

    pipe = tmp / f"{out.name}.yaml"
    pipe.write_text(yaml.safe_dump(data))
    cmd = [str(REPO / ".venv" / "bin" / "uniskill-data"), "build", str(pipe), "--out", str(out),
           "--engine", "ray", "--no-progress", *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


@pytest.mark.timeout(240)
def test_a_local_runtime_starts_and_stops_with_the_build(tmp_path):
    """Without --ray-address the build starts its own runtime and leaves none of it behind."""
    root = videos(tmp_path / "in", ["a.mp4", "b.mp4"])
    proc = cli_build(small_pipeline(root), tmp_path / "ds", tmp_path, "--workers", "1")
    seen: dict[int, psutil.Process] = {}
    parent = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            for child in parent.children(recursive=True):
                seen.setdefault(child.pid, child)
        except psutil.NoSuchProcess:
            break
        time.sleep(0.2)
    assert proc.returncode == 0, proc.stdout.read()
    assert (tmp_path / "ds" / MANIFEST).exists() and len(seen) >= 2  # the runtime's processes
    deadline = time.time() + 30
    alive = list(seen.values())
    while alive and time.time() < deadline:
        alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.5)
    assert not alive, [p.cmdline()[:3] for p in alive]


@pytest.mark.timeout(300)
def test_mixed_formats_are_byte_identical_to_embedded(cluster, tmp_path):
    from tests.fixtures.formats import fixture_module

    sources = []
    for kind in ("droid", "lerobot", "rosbag"):
        written = fixture_module(kind).write_fixture(tmp_path / kind, frames=14)
        sources.append(dict(written["options"], name=f"mix_{kind}"))
    videos(tmp_path / "videos", ["a.mp4", "b.mp4", "c.mp4"])
    sources.append({"kind": "video_folder", "name": "v", "path": str(tmp_path / "videos"), "embodiment": "human"})
    data = {"sources": sources, "pairs": {"k_seconds": [0.2, 0.5], "per_episode": 2}, "frames": {"size": 32},
            "shards": {"max_bytes": 30_000}}
    emb = run_build(load_pipeline(data=data), tmp_path / "emb", workers=2, progress=False)
    assert len(emb.shards) > 2 and emb.totals.episodes >= 6
    want = tree(tmp_path / "emb")
    for workers in (1, 2):
        run_build(load_pipeline(data=data), tmp_path / f"ray{workers}", workers=workers, engine="ray", progress=False)
        assert tree(tmp_path / f"ray{workers}") == want, workers


@pytest.mark.timeout(240)
def test_a_crashing_input_is_skipped_with_the_embedded_reason(cluster, tmp_path, monkeypatch):
    root = videos(tmp_path / "in", ["a.mp4", "b.mp4", "c_poison.mp4", "d.mp4"])
    data = small_pipeline(root)
    m = run_build(load_pipeline(data=data), tmp_path / "ray", workers=2, engine="ray", progress=False)
    (skip,) = m.report.skipped
    assert skip.episode == "c_poison.mp4" and skip.path.endswith("c_poison.mp4")
    assert m.totals.episodes == 3 and m.sources[0].skipped == 1
    # The embedded engine, its workers dying on the same input, says the same and writes the same.
    monkeypatch.setenv("PYTHONPATH", str(cluster["hook"]))
    e = run_build(load_pipeline(data=data), tmp_path / "emb", workers=2, progress=False)
    assert [s.model_dump() for s in e.report.skipped] == [s.model_dump() for s in m.report.skipped]
    assert tree(tmp_path / "ray") == tree(tmp_path / "emb")


@pytest.mark.timeout(240)
def test_a_worker_killed_mid_task_loses_and_duplicates_nothing(cluster, tmp_path):
    root = videos(tmp_path / "in", ["a.mp4", "b_stall.mp4", "c.mp4", "d.mp4"])
    data = small_pipeline(root)
    clean = tmp_path / "clean"
    run_build(load_pipeline(data=data), clean, workers=2, progress=False)  # embedded: the hook is not in its workers
    mark = cluster["stall"] / "b_stall.mp4.pid"
    mark.unlink(missing_ok=True)
    done: dict = {}
    t = threading.Thread(target=lambda: done.setdefault("m", run_build(
        load_pipeline(data=data), tmp_path / "ray", workers=2, engine="ray", progress=False)))
    t.start()
    deadline = time.time() + 120
    while not mark.exists():
        assert time.time() < deadline and t.is_alive(), "the stalling unit never started"
        time.sleep(0.1)
    os.kill(int(mark.read_text()), signal.SIGKILL)  # mid-task: it is asleep inside the unit
    t.join(180)
    assert not t.is_alive()
    assert done["m"].report.skipped == [] and done["m"].totals.episodes == 4
    assert tree(tmp_path / "ray") == tree(clean)


@pytest.mark.timeout(300)
def test_a_driver_killed_mid_build_resumes_to_the_same_bytes(cluster, tmp_path):
    root = videos(tmp_path / "in", ["a.mp4", "b.mp4", "c.mp4", "d.mp4", "e_stall.mp4", "f.mp4", "g.mp4"])
    data = small_pipeline(root)
    run_build(load_pipeline(data=data), tmp_path / "clean", workers=2, progress=False)
    mark = cluster["stall"] / "e_stall.mp4.pid"
    mark.unlink(missing_ok=True)
    out = tmp_path / "ray"
    proc = cli_build(data, out, tmp_path, "--ray-address", cluster["address"], "--workers", "2")
    journal = out / ".build" / "journal.jsonl"
    deadline = time.time() + 120
    while not (mark.exists() and journal.exists() and len(journal.read_text().splitlines()) >= 2):
        assert proc.poll() is None, proc.stdout.read()
        assert time.time() < deadline, "the build never reached the stalling unit"
        time.sleep(0.1)
    proc.kill()  # SIGKILL: no clean-up of any kind; f.mp4 may be done and not journaled
    proc.wait(30)
    assert not (out / MANIFEST).exists()
    m = run_build(load_pipeline(data=data), out, workers=2, engine="ray", progress=False)
    assert m.totals.episodes == 7 and m.report.skipped == []
    assert tree(out) == tree(tmp_path / "clean")


@pytest.mark.timeout(420)
def test_depth_on_an_actor_pool_is_byte_identical_to_embedded(cluster, tmp_path):
    """Depth batched across episodes on a Ray actor: the same maps, metadata and counters. Two
    copies of one clip make equal frames arrive while their batch may still be in flight."""
    import shutil

    from tests.test_depth_stage import RES, save_tiny_checkpoint

    root = videos(tmp_path / "in", ["a.mp4", "b.mp4", "c.mp4"], frames=16)
    shutil.copy(root / "a.mp4", root / "a_copy.mp4")
    model = save_tiny_checkpoint(tmp_path / "model")
    data = small_pipeline(root, depth={"model": str(model), "resolution": RES, "batch_size": 4, "device": "cpu", "threads": 1})
    emb = run_build(load_pipeline(data=data), tmp_path / "emb", workers=2, progress=False, depth_cache=tmp_path / "c1")
    got = run_build(load_pipeline(data=data), tmp_path / "ray", workers=2, engine="ray", progress=False,
                    depth_cache=tmp_path / "c2")
    assert emb.report.depth["cache_hits"] > 0 and emb.report.depth["computed"] > 0
    assert got.report.depth == emb.report.depth
    assert tree(tmp_path / "ray") == tree(tmp_path / "emb")

    # The depth actor killed in its first batch: Ray restarts it and retries the batch.
    (cluster["stall"] / "depth.on").touch()
    mark = cluster["stall"] / "depth.pid"
    done: dict = {}
    t = threading.Thread(target=lambda: done.setdefault("m", run_build(
        load_pipeline(data=data), tmp_path / "ray_killed", workers=2, engine="ray", progress=False,
        depth_cache=tmp_path / "c3")))
    t.start()
    deadline = time.time() + 150
    while not mark.exists():
        assert time.time() < deadline and t.is_alive(), "the depth actor never stalled"
        time.sleep(0.1)
    os.kill(int(mark.read_text()), signal.SIGKILL)
    t.join(180)
    assert not t.is_alive() and done["m"].report.depth == emb.report.depth
    assert tree(tmp_path / "ray_killed") == tree(tmp_path / "emb")


@pytest.mark.timeout(240)
def test_an_object_store_output_holds_the_same_bytes(cluster, tmp_path, monkeypatch):
    """``--out s3://...`` against moto's local S3 server, read back with boto3 (not the pyarrow
    client that wrote it). A publish cut short (a shard and the manifest gone) is completed."""
    boto3 = pytest.importorskip("boto3")
    from moto.server import ThreadedMotoServer

    for k, v in {"AWS_ACCESS_KEY_ID": "test", "AWS_SECRET_ACCESS_KEY": "test", "AWS_DEFAULT_REGION": "us-east-1"}.items():
        monkeypatch.setenv(k, v)
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    try:
        host, port = server.get_host_and_port()
        s3 = boto3.client("s3", endpoint_url=f"http://{host}:{port}", region_name="us-east-1")
        s3.create_bucket(Bucket="uniskill-test")
        root = videos(tmp_path / "in", ["a.mp4", "b.mp4", "c.mp4"])
        data = small_pipeline(root)
        run_build(load_pipeline(data=data), tmp_path / "emb", workers=2, progress=False)
        want = tree(tmp_path / "emb")
        url = f"s3://uniskill-test/run1?endpoint_override={host}:{port}&scheme=http&region=us-east-1"

        def objects() -> dict[str, bytes]:
            listed = s3.list_objects_v2(Bucket="uniskill-test", Prefix="run1/").get("Contents", [])
            # (pyarrow also leaves empty "dir/" marker objects, which no reader takes for a file)
            return {o["Key"][len("run1/"):]: s3.get_object(Bucket="uniskill-test", Key=o["Key"])["Body"].read()
                    for o in listed if not o["Key"].endswith("/")}

        run_build(load_pipeline(data=data), url, workers=2, engine="ray", progress=False, staging=tmp_path / "stage")
        assert objects() == want and len(want) > 2
        s3.delete_object(Bucket="uniskill-test", Key="run1/" + MANIFEST)
        first = sorted(k for k in want if k != MANIFEST)[0]
        s3.delete_object(Bucket="uniskill-test", Key="run1/" + first)
        run_build(load_pipeline(data=data), url, workers=2, engine="ray", progress=False, staging=tmp_path / "stage")
        assert objects() == want
    finally:
        server.stop()


def test_ray_flags_need_the_ray_engine(tmp_path, capsys):
    from uniskill_data.cli import main

    root = videos(tmp_path / "in", ["a.mp4"])
    import yaml

    pipe = tmp_path / "p.yaml"
    pipe.write_text(yaml.safe_dump(small_pipeline(root)))
    assert main(["build", str(pipe), "--out", str(tmp_path / "o"), "--ray-address", "auto"]) == 2
    assert "--ray-address and --ray-gpus-per-depth-actor need --engine ray" in capsys.readouterr().err
    assert main(["build", str(pipe), "--out", str(tmp_path / "o"), "--staging", str(tmp_path / "s")]) == 2
    assert "--staging is for an object-store --out" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
