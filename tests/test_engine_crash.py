"""A worker process that dies on one input (a decoder segfault, the OOM killer) costs that input
only: it is skipped with a reason and the build finishes, identical otherwise. With one worker
too: episodes never run in the build's own process."""

from __future__ import annotations

import textwrap

import pytest

from tests.conftest import pipeline_dict
from tests.fixtures.videos import write_video
from uniskill_data.build import run_build
from uniskill_data.config import load_pipeline
from uniskill_data.shards.reader import iter_shard

# Loaded by every spawned worker through PYTHONPATH (never by the test process itself): the
# worker hard-exits, as a segfaulting decoder would, when it reaches the poisoned clip.
SITECUSTOMIZE = """
import os
import uniskill_data.build_task as bt
_call = bt.EpisodeTask.__call__
def _dies_on_poison(self, unit, ref):
    if ref.key == "c_poison.mp4":
        os._exit(139)
    return _call(self, unit, ref)
bt.EpisodeTask.__call__ = _dies_on_poison
"""


@pytest.mark.timeout(240)
@pytest.mark.parametrize("workers", [1, 2])
def test_a_dying_worker_skips_only_its_input(tmp_path, monkeypatch, workers):
    for name in ("a.mp4", "b.mp4", "c_poison.mp4", "d.mp4", "e.mp4"):
        write_video(tmp_path / "in" / name, 30, fps=20, size=(32, 48))
    data = pipeline_dict(tmp_path / "in", frames={"size": 32}, pairs={"per_episode": 2})
    clean = run_build(load_pipeline(data=data), tmp_path / "clean", workers=1, progress=False)

    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(textwrap.dedent(SITECUSTOMIZE))
    monkeypatch.setenv("PYTHONPATH", str(hook))
    m = run_build(load_pipeline(data=data), tmp_path / "crashy", workers=workers, progress=False)

    assert m.totals.episodes == 4 and clean.totals.episodes == 5
    # The survivors are stored exactly as in the clean build (keys follow the unit index).
    got = {ep.meta["episode_id"]: ep.frames for s in m.shards for ep in iter_shard(tmp_path / "crashy" / s.path)}
    want = {ep.meta["episode_id"]: ep.frames for s in clean.shards for ep in iter_shard(tmp_path / "clean" / s.path)}
    assert got == {k: v for k, v in want.items() if k != "c_poison.mp4"}
    (skip,) = m.report.skipped
    assert skip.episode == "c_poison.mp4" and "worker process died" in skip.reason
    assert m.sources[0].skipped == 1
