"""Fuzz every source parser with truncated and byte-flipped copies of its real fixture files.

Each format's fixture writer (tests/fixtures/formats/) writes a small real dataset: MP4 (DROID,
LeRobot), WebM (SSv2), HDF5 (LIBERO, DROID's trajectory.h5), pickles (Bridge), JSON (SSv2
labels, DROID metadata, LeRobot info), parquet (LeRobot), ROS1 bags and MCAP (rosbag), PNG and
JPEG (H2O, Bridge). Hypothesis picks one file and a mutation; the source then lists, opens and
decodes every episode in a child process (tests/fuzz_harness.py) with a per-example timeout.
Every outcome must be a clean read or a skip with a reason (SourceError / Skipped) naming a
path: never another exception, a hang, or a dead process.

CI budget: ``UNISKILL_FUZZ_EXAMPLES`` examples per format (default 6, fixed seed through
``derandomize``). The longer run of the README: ``UNISKILL_FUZZ_EXAMPLES=500``.

Fixtures are tiny (2 frames, one camera where the writer allows it) so a mutation lands in a
header or index as often as in pixel data, and so the file stays well under 60 s. LeRobot is
fuzzed in its v2.1 layout in CI, which this package parses itself; the v3.0 layout is read
through lerobot's ``LeRobotDatasetMetadata``, whose import (torch, ``datasets``) alone costs
25 s here, so it joins only the longer run (``UNISKILL_FUZZ_EXAMPLES`` > 6).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from tests.fixtures.formats import fixture_kinds, fixture_module
from tests.fuzz_harness import Child

pytest.importorskip("hypothesis", reason="hypothesis is not installed (dev extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

EXAMPLES = int(os.environ.get("UNISKILL_FUZZ_EXAMPLES", "6"))
TINY = {"bridge": dict(frames=2, cameras=1), "droid": dict(frames=2), "h2o": dict(frames=2, cameras=("cam4",)),
        "lerobot": dict(frames=2, episodes=2, version="v2.1"), "libero": dict(frames=2), "rosbag": dict(frames=2),
        "ssv2": dict(frames=4)}
KINDS = [(k, TINY.get(k, {})) for k in fixture_kinds()]
if EXAMPLES > 6:
    KINDS.append(("lerobot", dict(frames=2, episodes=2, version="v3.0")))
# The parse files: metadata and containers first; for image folders two frames are enough.
_IMAGE = {".jpg", ".png"}


def _targets(root: Path) -> list[Path]:
    files = sorted(p for p in root.rglob("*") if p.is_file())
    other = [p for p in files if p.suffix not in _IMAGE]
    images = [p for p in files if p.suffix in _IMAGE][:2]
    return other + images


@pytest.fixture(scope="module")
def child():
    c = Child(timeout_s=60)
    yield c
    c.close()


_mutation = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True), st.just(0)),
    st.tuples(st.just("flip"), st.floats(0, 1, exclude_max=True), st.integers(1, 255)),
    st.tuples(st.just("zero"), st.floats(0, 1, exclude_max=True), st.integers(1, 4096)),
)


def _mutate(data: bytes, op: str, where: float, value: int) -> bytes:
    i = int(where * len(data))
    if op == "truncate":
        return data[:i]
    buf = bytearray(data)
    if op == "flip" and buf:
        # Flip a run of bytes: one flipped bit deep inside a compressed frame often decodes.
        for j in range(i, min(len(buf), i + 16)):
            buf[j] ^= value
    elif op == "zero":
        buf[i:i + value] = bytes(len(buf[i:i + value]))
    return bytes(buf)


@pytest.mark.timeout(600)
@pytest.mark.parametrize(("kind", "kw"), KINDS, ids=[k + ("-" + kw["version"] if "version" in kw else "") for k, kw in KINDS])
def test_fuzz_source(kind, kw, tmp_path_factory, child):
    root = tmp_path_factory.mktemp(f"fuzz-{kind}")
    info = fixture_module(kind).write_fixture(root / "data", **kw)
    pristine = root / "pristine"
    shutil.copytree(root / "data", pristine)
    targets = _targets(root / "data")
    seen = {"ok": 0, "skipped": 0}

    @settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(targets), _mutation)
    def run(target, mutation):
        original = (pristine / target.relative_to(root / "data")).read_bytes()
        target.write_bytes(_mutate(original, *mutation))
        try:
            result = child.call("parse_source", info["options"])
        finally:
            target.write_bytes(original)
        assert result["outcome"] == "ok", f"{target.name} {mutation}: {result.get('traceback', result)}"
        for ep in result["episodes"]:
            assert ep["outcome"] in ("ok", "skipped"), ep
            if ep["outcome"] == "skipped":
                assert ep["reason"] and ep["path"], ep
            seen[ep["outcome"]] += 1

    # Warm the child on the pristine input first: its imports (lerobot's for v3.0: 25-60 s on a
    # loaded machine) must not count against the first example's timeout.
    assert child.call("parse_source", info["options"])["outcome"] == "ok"
    run()
    assert seen["ok"] + seen["skipped"] > 0
