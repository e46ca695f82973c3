"""Imports run one way: schema (config, manifests) <- stages <- build.

Checked in a fresh interpreter through ``sys.modules``: importing a schema module or the pair
sampler must not drag in the decoders, the depth stage or its SQLite cache."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ["cv2", "sqlite3", "av", "torch", "h5py", "uniskill_data.stages.depth", "uniskill_data.depth_cache",
         "uniskill_data.build"]


def loaded_after(module: str) -> list[str]:
    code = (
        "import json, sys\n"
        f"import {module}\n"
        f"print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.timeout(180)
@pytest.mark.parametrize("module", ["uniskill_data.stages.pairs", "uniskill_data.config"])
def test_schema_and_pair_sampler_load_no_heavy_module(module):
    assert loaded_after(module) == []


def test_depth_options_live_in_the_schema():
    from uniskill_data.config import DepthConfig, PipelineConfig
    from uniskill_data.stages import depth

    assert depth.DepthConfig is DepthConfig  # re-exported for the stage's callers
    assert PipelineConfig.model_fields["depth"].annotation == DepthConfig | None
